#!/usr/bin/env python3
"""Oracle: --save-depth frames agree with the fused cloud, using only what the shard says.

usage: saved_depth.py DATASET VIEWS

Each sample has VIEWS /depth images (foxglove.RawImage 32FC1) with /camera_info
(foxglove.CameraCalibration) and camera_NN frames in /tf. Back-projecting every valid pixel with
K and the /tf pose must reproduce the fused cloud, which was made from those very pixels: 99.9%
of the cloud's points have a back-projected pixel within 1 mm.
"""
import os
import sys

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "examples"))
from read_shards import iter_samples  # noqa: E402
import json  # noqa: E402


def quat(q):
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def main():
    dataset, views = sys.argv[1], int(sys.argv[2])
    manifest = json.load(open(os.path.join(dataset, "manifest.json")))
    checked = 0
    for shard in manifest["shards"]:
        for _, cloud, kin, tf, saved in iter_samples(os.path.join(dataset, shard["path"]), with_views=True):
            assert len(saved) == views, len(saved)
            cams = {t.child_frame_id: t for t in tf.transforms if t.child_frame_id.startswith("camera_")}
            xyz = np.stack([cloud["x"], cloud["y"], cloud["z"]], axis=1).astype(np.float64)
            pts = []
            for v, (depth, cal) in enumerate(saved):
                assert cal.frame_id == f"camera_{v:02}" and cal.frame_id in cams
                K = np.array(cal.K).reshape(3, 3)
                t = cams[cal.frame_id]
                R, T = quat(t.rotation), np.array([t.translation.x, t.translation.y, t.translation.z])
                j, i = np.nonzero(depth > 0)
                z = depth[j, i].astype(np.float64)
                cam = np.stack([(i + 0.5 - K[0, 2]) / K[0, 0] * z, (j + 0.5 - K[1, 2]) / K[1, 1] * z, z], axis=1)
                pts.append(cam @ R.T + T)
            pts = np.concatenate(pts)
            d, _ = cKDTree(pts).query(xyz)
            frac = float((d < 0.001).mean())
            assert frac > 0.999, f"{kin['object_id']}: only {frac:.4f} of the cloud lies on the saved depth"
            checked += 1
    print(f"{checked} samples: saved depth, calibration and camera poses agree with the fused clouds")


if __name__ == "__main__":
    main()
