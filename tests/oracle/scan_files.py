#!/usr/bin/env python3
"""Oracle: `khfarm scan` files read back with PyPI OpenEXR, Pillow and numpy.

usage: scan_files.py check SCAN_DIR DEPTH_M       one --eye view of a unit cube's face DEPTH_M away
       scan_files.py compare DIR_A DIR_B          clean depth of two renderers, view by view

check: view_00_depth.exr holds one float channel Z (640x480); the centre pixel reads DEPTH_M; the
16-bit part PNG says 0 (the cube) there, 65534 for the floor, 65535 where depth is 0; every
fused.ply point lies on the cube's front face (y = -0.5) with part 0.
compare: depth within 1 mm on at least 99% of the pixels both renderers see, and the same part
ids there; prints one line per view.
"""
import glob
import os
import sys

import numpy as np
import OpenEXR
from PIL import Image


def read_depth(path):
    f = OpenEXR.File(path)
    channels = f.channels()
    assert list(channels.keys()) == ["Z"], f"{path}: channels {list(channels.keys())}"
    z = channels["Z"].pixels
    assert z.dtype == np.float32, z.dtype
    return z


def read_parts(path):
    img = Image.open(path)
    a = np.array(img)
    assert a.dtype in (np.uint16, np.int32), f"{path}: {a.dtype} ({img.mode})"
    return a.astype(np.int64)


def read_ply(path):
    data = open(path, "rb").read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode()
    n = int([l for l in header.splitlines() if l.startswith("element vertex")][0].split()[-1])
    dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("part", "<u2"), ("motion", "u1")])
    return np.frombuffer(data[end:], dtype=dt, count=n)


def check(scan_dir, depth_m):
    z = read_depth(os.path.join(scan_dir, "view_00_depth.exr"))
    parts = read_parts(os.path.join(scan_dir, "view_00_part.png"))
    assert z.shape == (480, 640) and parts.shape == (480, 640), (z.shape, parts.shape)
    centre = z[240, 320]
    assert abs(centre - depth_m) < 1e-5, f"centre depth {centre}, expected {depth_m}"
    assert parts[240, 320] == 0
    assert np.all((z > 0) == (parts != 65535)), "depth and part images disagree on validity"
    assert np.any(parts == 65534), "the floor should be visible"
    cube = parts == 0
    assert np.all(z[cube] >= depth_m - 1e-5)
    cloud = read_ply(os.path.join(scan_dir, "fused.ply"))
    assert len(cloud) > 0
    assert np.all(cloud["part"] == 0)
    assert np.abs(cloud["y"] + 0.5).max() < 1e-4, np.abs(cloud["y"] + 0.5).max()
    print(f"ok: centre {centre:.6f} m, {int(cube.sum())} cube pixels, {len(cloud)} fused points on the face")


def compare(a, b):
    worst = 1.0
    for path in sorted(glob.glob(os.path.join(a, "view_*_depth.exr"))):
        name = os.path.basename(path)
        za, zb = read_depth(path), read_depth(os.path.join(b, name))
        pa = read_parts(path.replace("_depth.exr", "_part.png"))
        pb = read_parts(os.path.join(b, name.replace("_depth.exr", "_part.png")))
        both = (za > 0) & (zb > 0)
        close = np.abs(za - zb)[both] < 1e-3
        same = (pa == pb)[both]
        frac, frac_part = close.mean(), same.mean()
        worst = min(worst, frac, frac_part)
        print(f"{name}: {int(both.sum())} pixels seen by both, {100 * frac:.3f}% within 1 mm, {100 * frac_part:.3f}% same part")
    if worst < 0.99:
        sys.exit("MISMATCH")


if __name__ == "__main__":
    if sys.argv[1] == "check":
        check(sys.argv[2], float(sys.argv[3]))
    else:
        compare(sys.argv[2], sys.argv[3])
