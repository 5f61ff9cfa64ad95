#!/usr/bin/env python3
"""Depth frames per second at 640x480 on real objects, khfarm's two renderers beside Open3D's
RaycastingScene (PyPI open3d-cpu) rendering the same posed meshes from the same cameras, in one
run; then noisy samples per second end to end.

usage: bench/render_throughput.py [--data ../shared/data/partnet-mobility] [--views 8] [--khfarm BIN]
needs: pip install open3d-cpu yourdfpy trimesh (and Debian's libusb-1.0-0 for open3d)

Per object: `khfarm scan --views V --distance 3 --sensor none` with --renderer wgpu and raycast
(frames = the V views; projector views only for a sensor that reads them; scene upload or BVH build included, from khfarm's own
"rendered N frames in X ms" line); Open3D: the same URDF posed by yourdfpy at scan.json's joint
values, plus the same floor quad, scene build + cast_rays for the same 2V cameras.
"""
import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time

import numpy as np
import open3d as o3d
import trimesh
import yourdfpy


def khfarm_scan(binary, obj, views, renderer, out):
    run = subprocess.run([binary, "scan", obj, "--out", out, "--views", str(views), "--distance", "3", "--sensor", "none", "--renderer", renderer], capture_output=True, text=True)
    if run.returncode not in (0, 3):
        sys.exit(run.stderr)
    m = re.search(r"rendered (\d+) frames .* in ([0-9.]+) ms", run.stderr)
    used = json.load(open(os.path.join(out, "scan.json")))["renderer"]
    return int(m.group(1)), float(m.group(2)) / 1e3, used


def open3d_frames(obj, scan_dir, with_projectors):
    scan = json.load(open(os.path.join(scan_dir, "scan.json")))
    urdf = os.path.join(obj, "mobility.urdf")
    robot = yourdfpy.URDF.load(urdf, load_meshes=True, build_collision_scene_graph=False, load_collision_meshes=False)
    for j in robot.robot.joints:
        if j.axis is not None and np.linalg.norm(j.axis) > 0:
            j.axis = np.asarray(j.axis, dtype=float) / np.linalg.norm(j.axis)
    robot.update_cfg({k: v for k, v in scan["joint_values"].items() if k in robot.actuated_joint_names})
    mesh = robot.scene.to_geometry()
    z = mesh.vertices[:, 2].min()
    h = 50.0
    floor = trimesh.Trimesh(vertices=[[-h, -h, z], [h, -h, z], [h, h, z], [-h, h, z]], faces=[[0, 1, 2], [0, 2, 3]])
    mesh = trimesh.util.concatenate([mesh, floor])
    k = scan["sensor"]["intrinsics"]
    intrinsic = o3d.core.Tensor([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1]], dtype=o3d.core.Dtype.Float64)
    baseline = scan["sensor"]["baseline_m"]
    extrinsics = []
    for v in scan["views"]:
        world_from_camera = np.array(v["world_from_camera"])
        for shift in (0.0, baseline) if with_projectors else (0.0,):
            w = world_from_camera.copy()
            w[:3, 3] += w[:3, 0] * shift
            extrinsics.append(np.linalg.inv(w))
    start = time.perf_counter()
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    hits = 0
    for e in extrinsics:
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(intrinsic, o3d.core.Tensor(e), k["width"], k["height"])
        ans = rs.cast_rays(rays)
        hits += int(np.isfinite(ans["t_hit"].numpy()).sum())
    return len(extrinsics), time.perf_counter() - start, len(mesh.faces), hits


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=os.path.join(here, "..", "..", "shared", "data", "partnet-mobility"))
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--khfarm", default=os.path.join(os.environ.get("CARGO_TARGET_DIR", os.path.join(here, "..", "target")), "release", "khfarm"))
    ap.add_argument("--objects", default="10101,148,179,40147,45213,46108,7128,12085")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores; 640x480 depth, the frames khfarm scan renders for {args.views} views (--sensor none: no projector views), all cores for every renderer")
    print("| object | triangles | khfarm wgpu (ms/frame) | khfarm raycast (ms/frame) | Open3D RaycastingScene (ms/frame) | wgpu / Open3D speed-up |")
    print("|---|---|---|---|---|---|")
    tot = {"wgpu": [0, 0.0], "raycast": [0, 0.0], "o3d": [0, 0.0]}
    adapter = ""
    for name in args.objects.split(","):
        obj = os.path.join(args.data, name)
        with tempfile.TemporaryDirectory() as tmp:
            row = {}
            for r in ("wgpu", "raycast"):
                n, secs, used = khfarm_scan(args.khfarm, obj, args.views, r, os.path.join(tmp, r))
                if r == "wgpu":
                    adapter = used
                row[r] = secs / n
                tot[r][0] += n
                tot[r][1] += secs
            # The same frames khfarm rendered: --sensor none renders no projector views.
            n, secs, tris, _ = open3d_frames(obj, os.path.join(tmp, "wgpu"), with_projectors=n == 2 * args.views)
            row["o3d"] = secs / n
            tot["o3d"][0] += n
            tot["o3d"][1] += secs
            print(f"| {name} | {tris} | {1e3 * row['wgpu']:.1f} | {1e3 * row['raycast']:.1f} | {1e3 * row['o3d']:.1f} | {row['o3d'] / row['wgpu']:.2f}x |")
    mean = {k: v[1] / v[0] for k, v in tot.items()}
    print(f"| all | | {1e3 * mean['wgpu']:.1f} | {1e3 * mean['raycast']:.1f} | {1e3 * mean['o3d']:.1f} | {mean['o3d'] / mean['wgpu']:.2f}x |")
    print(f"wgpu adapter: {adapter}")
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        run = subprocess.run([args.khfarm, "generate", "--input", args.data, "--out", tmp, "--noisy", "--poses", "2", "--views", str(args.views)], capture_output=True, text=True)
        secs = time.perf_counter() - start
        m = json.load(open(os.path.join(tmp, "manifest.json")))
        n = m["totals"]["train_samples"] + m["totals"]["test_samples"]
    print(f"noisy samples end to end (generate --noisy, {args.views} views, 10,000 points, real objects, all cores): {n} in {secs:.1f} s = {n / secs:.2f} samples/s")


if __name__ == "__main__":
    main()
