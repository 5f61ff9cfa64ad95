#!/usr/bin/env python3
"""`khfarm scan` whole process against an Open3D whole process doing the same work, in one run.

usage: bench/scan_whole_process.py [--data ../shared/data/partnet-mobility] [--views 32]
                                   [--objects 40147,45213,7128] [--khfarm BIN] [--repeat 3]
needs: pip install open3d-cpu yourdfpy trimesh (and Debian's libusb-1.0-0 for open3d)

khfarm: `scan OBJ --views V --sensor none --out DIR` as a process (start, URDF and meshes,
posing, V 640x480 depth + part frames on wgpu/lavapipe, every view's EXR depth, 16-bit part PNG
and preview PNG, the fused PLY and scan.json). Reference: a Python process (start and imports
included) that loads the same URDF with yourdfpy, poses it at scan.json's joint values, builds
Open3D's RaycastingScene with the same floor, casts the same V cameras and saves each view's
depth as .npy (lighter than khfarm's files, so the ratio is conservative). Best of --repeat,
peak RSS from wait4. Prints a table.
"""
import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

REFERENCE = r'''
import json, os, sys
import numpy as np, open3d as o3d, trimesh, yourdfpy
obj, scan_dir, out = sys.argv[1:4]
scan = json.load(open(os.path.join(scan_dir, "scan.json")))
robot = yourdfpy.URDF.load(os.path.join(obj, "mobility.urdf"), load_meshes=True,
                           build_collision_scene_graph=False, load_collision_meshes=False)
for j in robot.robot.joints:
    if j.axis is not None and np.linalg.norm(j.axis) > 0:
        j.axis = np.asarray(j.axis, dtype=float) / np.linalg.norm(j.axis)
robot.update_cfg({k: v for k, v in scan["joint_values"].items() if k in robot.actuated_joint_names})
mesh = robot.scene.to_geometry()
z = mesh.vertices[:, 2].min(); h = 50.0
floor = trimesh.Trimesh(vertices=[[-h, -h, z], [h, -h, z], [h, h, z], [-h, h, z]], faces=[[0, 1, 2], [0, 2, 3]])
mesh = trimesh.util.concatenate([mesh, floor])
k = scan["sensor"]["intrinsics"]
intrinsic = o3d.core.Tensor([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1]], dtype=o3d.core.Dtype.Float64)
rs = o3d.t.geometry.RaycastingScene()
rs.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
os.makedirs(out, exist_ok=True)
for v in scan["views"]:
    e = np.linalg.inv(np.array(v["world_from_camera"]))
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(intrinsic, o3d.core.Tensor(e), k["width"], k["height"])
    t = rs.cast_rays(rays)["t_hit"].numpy()
    np.save(os.path.join(out, f"view_{v['view']:02d}_depth.npy"), np.where(np.isfinite(t), t, 0).astype(np.float32))
'''


def timed(cmd):
    start = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - start
    err = p.stderr.read().decode()
    if os.waitstatus_to_exitcode(status) not in (0, 3):
        sys.exit(f"{cmd[:3]} failed: {err}")
    return wall, usage.ru_maxrss / 1024


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=os.path.join(here, "..", "..", "shared", "data", "partnet-mobility"))
    ap.add_argument("--views", type=int, default=32)
    ap.add_argument("--objects", default="40147,45213,7128")
    ap.add_argument("--khfarm", default=os.path.join(os.environ.get("CARGO_TARGET_DIR", os.path.join(here, "..", "target")), "release", "khfarm"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--depth-compression", default="zip", help="khfarm scan's --depth-compression")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores; {args.views} views 640x480, --sensor none, whole process, best of {args.repeat}")
    print("| object | khfarm scan s | khfarm peak MB | Open3D process s | Open3D peak MB | speed-up |")
    print("|---|---|---|---|---|---|")
    tk = to = 0.0
    for name in args.objects.split(","):
        obj = os.path.join(args.data, name)
        with tempfile.TemporaryDirectory() as tmp:
            k = min(timed([args.khfarm, "scan", obj, "--views", str(args.views), "--sensor", "none", "--depth-compression", args.depth_compression, "--out", os.path.join(tmp, f"k{i}")]) for i in range(args.repeat))
            o = min(timed([sys.executable, "-c", REFERENCE, obj, os.path.join(tmp, "k0"), os.path.join(tmp, f"o{i}")]) for i in range(args.repeat))
        tk += k[0]
        to += o[0]
        print(f"| {name} | {k[0]:.2f} | {k[1]:.0f} | {o[0]:.2f} | {o[1]:.0f} | {o[0] / k[0]:.2f}x |")
    print(f"| all | {tk:.2f} | | {to:.2f} | | {to / tk:.2f}x |")


if __name__ == "__main__":
    main()
