#!/usr/bin/env python3
"""Object frames of two datasets side by side, per category: where prismatic and revolute
axes point, how large objects are, which axis is up. The diagnosis behind the real-objects
issue (catalog-trained models get real motion types wrong with ground-truth parts).

    python3 scripts/frames_table.py catalog=DATA_DIR corpus=DATA_DIR [--poses 3]

Reads each dataset's shards with the public MCAP packages (examples/read_shards.py); for every
sample with pose_index < --poses: every moving part's last joint axis (object frame, at that
pose) by its dominant signed axis, the object's scale_m and its cloud's extent per axis.
"""
import argparse
import collections
import glob
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "examples"))
from read_shards import iter_samples  # noqa: E402

AXES = ["+x", "-x", "+y", "-y", "+z", "-z"]


def dominant(axis):
    a = np.asarray(axis, dtype=float)
    i = int(np.argmax(np.abs(a)))
    return "+-"[int(a[i] < 0)] + "xyz"[i]


def collect(root, poses):
    stats = collections.defaultdict(lambda: {"prismatic": collections.Counter(), "revolute": collections.Counter(),
                                             "scale": [], "extent": [], "objects": set()})
    for shard in sorted(glob.glob(os.path.join(root, "*", "shard-*.mcap"))):
        for _, cloud, kin, _ in iter_samples(shard):
            if kin["pose_index"] >= poses:
                continue
            s = stats[kin["category"]]
            s["objects"].add(kin["object_id"])
            s["scale"].append(kin["scale_m"])
            pts = np.stack([cloud["x"], cloud["y"], cloud["z"]], axis=1)
            s["extent"].append(pts.max(0) - pts.min(0))
            for part in kin["parts"]:
                for j in part["joints"][-1:]:
                    kind = "prismatic" if j["type"] == "prismatic" else "revolute" if j["type"] in ("revolute", "continuous") else None
                    if kind:
                        s[kind][dominant(j["axis"])] += 1
    return stats


def fmt_counter(c):
    n = sum(c.values())
    if n == 0:
        return "-"
    return " ".join(f"{a} {100 * c[a] / n:.0f}%" for a in AXES if c[a]) + f" (n={n})"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("datasets", nargs="+", help="NAME=DIR")
    ap.add_argument("--poses", type=int, default=3)
    args = ap.parse_args()
    print("| data | category | objects | prismatic axes | revolute axes | scale_m | extent x / y / z (m) |")
    print("|---|---|---|---|---|---|---|")
    for spec in args.datasets:
        name, root = spec.split("=", 1)
        for cat, s in sorted(collect(root, args.poses).items()):
            ext = np.mean(s["extent"], axis=0)
            print(f"| {name} | {cat} | {len(s['objects'])} | {fmt_counter(s['prismatic'])} | {fmt_counter(s['revolute'])} "
                  f"| {np.mean(s['scale']):.2f} | {ext[0]:.2f} / {ext[1]:.2f} / {ext[2]:.2f} |")


if __name__ == "__main__":
    main()
