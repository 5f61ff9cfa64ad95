#!/usr/bin/env python3
"""Oracle: khfarm's forward kinematics against yourdfpy's, on real URDFs, at random joint values.

usage: fk_yourdfpy.py KHFARM_BINARY URDF_OR_FOLDER... [--trials N] [--seed S]

For each object: yourdfpy loads the URDF (no meshes), random values are drawn for its actuated
joints within their limits, `khfarm inspect --json --joint ...` is run with the same values, and
every link's world_from_link (world = root link frame) must agree within 1e-5. Prints one line
per object and exits non-zero on any disagreement.
"""
import argparse
import json
import os
import subprocess
import sys

import numpy as np
import yourdfpy


def urdf_path(p):
    return os.path.join(p, "mobility.urdf") if os.path.isdir(p) else p


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("khfarm")
    ap.add_argument("paths", nargs="+")
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    worst_overall = 0.0
    checked = 0
    for path in args.paths:
        robot = yourdfpy.URDF.load(urdf_path(path), load_meshes=False, build_collision_scene_graph=False, load_collision_meshes=False)
        # khfarm normalises joint axes (as KDL and SAPIEN do); give the oracle the same convention.
        for j in robot.robot.joints:
            if j.axis is not None and np.linalg.norm(j.axis) > 0:
                j.axis = np.asarray(j.axis, dtype=float) / np.linalg.norm(j.axis)
        root = robot.base_link
        worst = 0.0
        for _ in range(args.trials):
            cfg = {}
            for name in robot.actuated_joint_names:
                j = robot.joint_map[name]
                if j.type == "continuous":
                    lo, hi = -np.pi, np.pi
                else:
                    lo, hi = j.limit.lower, j.limit.upper
                cfg[name] = float(rng.uniform(lo, hi)) if hi > lo else float(lo)
            robot.update_cfg(cfg)
            cmd = [args.khfarm, "inspect", path, "--json"] + [f"--joint={k}={v!r}" for k, v in cfg.items()]
            out = subprocess.run(cmd, capture_output=True, text=True)
            if out.returncode != 0:
                sys.exit(f"{path}: khfarm inspect failed: {out.stderr.strip()}")
            model = json.loads(out.stdout)
            for link, rows in model["links"].items():
                ours = np.array(rows)
                theirs = robot.get_transform(frame_to=link, frame_from=root)
                worst = max(worst, float(np.abs(ours - theirs).max()))
            checked += 1
        status = "ok" if worst <= 1e-5 else "MISMATCH"
        print(f"{status} {path}: {len(robot.robot.links)} links, {len(robot.actuated_joint_names)} actuated joints, max |diff| {worst:.2e}")
        worst_overall = max(worst_overall, worst)
    print(f"{checked} configurations, max |diff| {worst_overall:.2e}")
    sys.exit(0 if worst_overall <= 1e-5 else 1)


if __name__ == "__main__":
    main()
