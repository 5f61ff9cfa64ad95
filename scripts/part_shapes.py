#!/usr/bin/env python3
"""Shapes of the moving parts of datasets side by side, per motion type: what the part encoder
sees of a door or a drawer. The second diagnosis behind the real-objects issue: with frames
fixed, a catalog-trained graph network still calls real drawers rotating.

    python3 scripts/part_shapes.py catalog=DATA_DIR real=DATA_DIR [--category StorageFurniture]
        [--split train] [--poses 1]

Reads each dataset's shards with the public MCAP packages (examples/read_shards.py); for every
sample with pose_index < --poses of the category, every moving part with at least 5 points
(medians over the parts of each motion type):
its share of the cloud's points, its bounding box's shortest and middle side over its longest,
its longest side over the object's diagonal, and its thinness (smallest over largest standard
deviation along its principal axes: about 0 for a flat panel, 1 for a cube).
"""
import argparse
import collections
import glob
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "examples"))
from read_shards import iter_samples  # noqa: E402

MOTION = {1: "rotating", 2: "translating", 3: "both"}


def collect(root, category, split, poses):
    rows = collections.defaultdict(list)
    objects = set()
    for shard in sorted(glob.glob(os.path.join(root, split, "shard-*.mcap"))):
        for _, cloud, kin, _ in iter_samples(shard):
            if kin["pose_index"] >= poses or kin["category"] != category:
                continue
            objects.add(kin["object_id"])
            pts = np.stack([cloud["x"], cloud["y"], cloud["z"]], axis=1)
            label = np.asarray(cloud["instance"])
            diagonal = np.linalg.norm(pts.max(0) - pts.min(0))
            for part in kin["parts"]:
                mask = label == part["id"]
                if part["motion"] == 0 or mask.sum() < 5:
                    continue
                q = pts[mask]
                sides = np.sort(q.max(0) - q.min(0))
                sd = np.sqrt(np.maximum(np.linalg.eigvalsh(np.cov((q - q.mean(0)).T)), 0.0))
                rows[part["motion"]].append(
                    (mask.mean(), sides[0] / sides[2], sides[1] / sides[2], sides[2] / diagonal, sd[0] / sd[2])
                )
    return rows, objects


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("datasets", nargs="+", help="NAME=DATA_DIR")
    ap.add_argument("--category", default="StorageFurniture")
    ap.add_argument("--split", default="train")
    ap.add_argument("--poses", type=int, default=1)
    args = ap.parse_args()
    print("| data | motion | parts | objects | share of points | short / long side | middle / long | long side / diagonal | thinness |")
    print("|---|---|---|---|---|---|---|---|---|")
    for spec in args.datasets:
        name, _, root = spec.partition("=")
        if not os.path.isdir(root):
            sys.exit(f"part_shapes.py: {root}: not a dataset folder")
        rows, objects = collect(root, args.category, args.split, args.poses)
        for motion, values in sorted(rows.items()):
            v = np.asarray(values)
            m = np.median(v, axis=0)
            print(f"| {name} | {MOTION.get(motion, motion)} | {len(v)} | {len(objects)} | {m[0]:.3f} | {m[1]:.2f} | {m[2]:.2f} | {m[3]:.2f} | {m[4]:.2f} |")


if __name__ == "__main__":
    main()
