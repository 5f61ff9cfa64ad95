#!/usr/bin/env python3
"""Draws one clean sample per category of a dataset: its cloud coloured by part, seen from the
front-left and above. Reads the shards with the public MCAP packages (examples/read_shards.py);
needs matplotlib.

    python3 scripts/draw_samples.py DATA_DIR PNG [--per-category 1] [--categories A,B] [--pose 0]
"""
import argparse
import glob
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "examples"))
from read_shards import iter_samples  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("data")
    ap.add_argument("png")
    ap.add_argument("--per-category", type=int, default=1)
    ap.add_argument("--categories", default=None)
    ap.add_argument("--pose", type=int, default=0)
    args = ap.parse_args()
    wanted = args.categories.split(",") if args.categories else None
    picked = {}
    for shard in sorted(glob.glob(os.path.join(args.data, "*", "shard-*.mcap"))):
        for _, cloud, kin, _ in iter_samples(shard):
            cat = kin["category"]
            if kin["pose_index"] != args.pose or (wanted and cat not in wanted):
                continue
            if len(picked.setdefault(cat, [])) < args.per_category:
                picked[cat].append((kin["object_id"], cloud))
    cats = wanted or sorted(picked)
    cells = [(c, o, cl) for c in cats for o, cl in picked.get(c, [])]
    cols = min(5, len(cells))
    rows = (len(cells) + cols - 1) // cols
    fig = plt.figure(figsize=(3.2 * cols, 3.2 * rows))
    cmap = plt.get_cmap("tab10")
    for i, (cat, obj, cloud) in enumerate(cells):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        xyz = np.stack([cloud["x"], cloud["y"], cloud["z"]], axis=1)
        part = cloud["instance"].astype(int)
        ax.scatter(xyz[:, 0], xyz[:, 1], xyz[:, 2], s=0.4, c=cmap(part % 10), depthshade=False)
        lo, hi = xyz.min(0), xyz.max(0)
        c, r = (lo + hi) / 2, (hi - lo).max() / 2
        ax.set_xlim(c[0] - r, c[0] + r)
        ax.set_ylim(c[1] - r, c[1] + r)
        ax.set_zlim(c[2] - r, c[2] + r)
        ax.view_init(elev=25, azim=-120)
        ax.set_axis_off()
        ax.set_title(f"{cat}\n{obj}", fontsize=8)
    fig.tight_layout()
    fig.savefig(args.png, dpi=80)
    print(f"wrote {args.png}: {len(cells)} samples")


if __name__ == "__main__":
    main()
