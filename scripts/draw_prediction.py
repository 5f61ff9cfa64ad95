#!/usr/bin/env python3
"""Draws an `khfarm infer` output folder: the cloud coloured by predicted part and every joint's
axis through its pivot, read from OUT/prediction.mcap with the public MCAP packages alone
(PyPI mcap, mcap-protobuf-support) and OUT/prediction.json; needs matplotlib.

usage: draw_prediction.py OUT_DIR PNG [--title TEXT]
"""
import argparse
import json
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap_protobuf.decoder import DecoderFactory  # noqa: E402


def read_cloud(path):
    with open(path, "rb") as f:
        for _, channel, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            if channel.topic != "/prediction/cloud":
                continue
            fields = {fl.name: fl.offset for fl in msg.fields}
            raw = np.frombuffer(msg.data, dtype=np.uint8).reshape(-1, msg.point_stride)
            xyz = np.stack([raw[:, fields[c]:fields[c] + 4].copy().view(np.float32)[:, 0] for c in "xyz"], axis=1)
            rgb = raw[:, [fields["red"], fields["green"], fields["blue"]]] / 255.0
            return xyz, rgb
    raise SystemExit(f"{path}: no /prediction/cloud message")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("png")
    ap.add_argument("--title", default="")
    args = ap.parse_args()
    xyz, rgb = read_cloud(os.path.join(args.out, "prediction.mcap"))
    pred = json.load(open(os.path.join(args.out, "prediction.json")))["prediction"]
    fig = plt.figure(figsize=(6, 6), dpi=110)
    ax = fig.add_subplot(projection="3d")
    ax.scatter(xyz[:, 0], xyz[:, 1], xyz[:, 2], c=rgb, s=1.5, depthshade=False)
    span = float(np.linalg.norm(xyz.max(0) - xyz.min(0)))
    for j in pred["joints"]:
        e = j["estimate"]
        if not e:
            continue
        p, a = np.asarray(e["pivot_m"]), np.asarray(e["axis"]) * 0.35 * span
        ax.quiver(p[0], p[1], p[2], a[0], a[1], a[2], color="black", linewidth=2.5, arrow_length_ratio=0.15)
        ax.text(*(p + a * 1.05), f"{e['kind']}\n{j['parent']}→{j['child']}", fontsize=8)
    lo, hi = xyz.min(0), xyz.max(0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.view_init(elev=20, azim=-150)
    ax.set_title(args.title, fontsize=9)
    fig.tight_layout()
    fig.savefig(args.png)


if __name__ == "__main__":
    main()
