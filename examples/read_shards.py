#!/usr/bin/env python3
"""Read a khfarm dataset with the public MCAP libraries only (no khfarm code).

    pip install mcap mcap-protobuf-support numpy
    python3 examples/read_shards.py data/ [--split train] [--summary-json OUT]

Each sample is three messages with the same log time: /cloud (foxglove.PointCloud, protobuf),
/kinematics (JSON) and /tf (foxglove.FrameTransforms, protobuf). See docs/FORMAT.md.
"""
import argparse
import hashlib
import json
import os
import sys

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

# foxglove.PackedElementField.NumericType -> numpy dtype (little-endian)
NUMERIC = {1: "u1", 2: "i1", 3: "<u2", 4: "<i2", 5: "<u4", 6: "<i4", 7: "<f4", 8: "<f8"}


def cloud_to_arrays(msg):
    """A foxglove.PointCloud as a dict of numpy arrays, one per field."""
    dtype = np.dtype({
        "names": [f.name for f in msg.fields],
        "formats": [NUMERIC[f.type] for f in msg.fields],
        "offsets": [f.offset for f in msg.fields],
        "itemsize": msg.point_stride,
    })
    records = np.frombuffer(msg.data, dtype=dtype)
    return {name: records[name] for name in dtype.names}


def iter_samples(path, with_views=False):
    """Yields (log_time, cloud arrays, kinematics dict, transforms) per sample of one shard, or
    with `with_views` also a list of (depth image HxW float32 metres, camera calibration) per
    view (present when the dataset was generated with --save-depth).

    A sample's messages share one log time and are stored one after another, so the shard is
    read in file order and a sample ends where the log time changes."""
    factory = DecoderFactory()
    decoders = {}

    def finish(entry):
        if not {"/cloud", "kinematics", "/tf"} <= entry.keys():
            raise ValueError(f"{path}: incomplete sample at log time {entry.get('t')}")
        out = (entry["t"], cloud_to_arrays(entry["/cloud"]), entry["kinematics"], entry["/tf"])
        if with_views:
            views = [(np.frombuffer(img.data, dtype="<f4").reshape(img.height, img.width), cal) for img, cal in zip(entry.get("/depth", []), entry.get("/camera_info", []))]
            out = out + (views,)
        return out

    entry = None
    # A path, or an open binary file (e.g. io.BytesIO of an object fetched from a bucket).
    with (open(path, "rb") if isinstance(path, (str, bytes, os.PathLike)) else path) as f:
        reader = make_reader(f, decoder_factories=[factory])
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if entry is not None and message.log_time != entry["t"]:
                yield finish(entry)
                entry = None
            if entry is None:
                entry = {"t": message.log_time}
            if channel.topic == "/kinematics":
                entry["kinematics"] = json.loads(message.data)
                continue
            if channel.id not in decoders:
                decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
            decoded = decoders[channel.id](message.data)
            if channel.topic in ("/depth", "/camera_info"):
                entry.setdefault(channel.topic, []).append(decoded)
            else:
                entry[channel.topic] = decoded
    if entry is not None:
        yield finish(entry)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--split", choices=["train", "test"])
    ap.add_argument("--summary-json", help="write a per-sample summary here (used by khfarm's tests)")
    args = ap.parse_args()

    manifest = json.load(open(os.path.join(args.dataset, "manifest.json")))
    summary = []
    for shard in manifest["shards"]:
        if args.split and shard["split"] != args.split:
            continue
        path = os.path.join(args.dataset, shard["path"])
        digest = hashlib.sha256(open(path, "rb").read()).hexdigest()
        if digest != shard["sha256"]:
            sys.exit(f"{path}: sha256 {digest} does not match the manifest")
        count = 0
        for log_time, cloud, kin, tf, views in iter_samples(path, with_views=True):
            xyz = np.stack([cloud["x"], cloud["y"], cloud["z"]], axis=1)
            instance, motion = cloud["instance"], cloud["motion"]
            parts = {p["id"]: p for p in kin["parts"]}
            # Every point's motion label agrees with its part's motion in /kinematics.
            expected = np.array([parts[int(i)]["motion"] for i in instance], dtype=np.uint8)
            if not np.array_equal(expected, motion):
                sys.exit(f"{path}: motion labels disagree with /kinematics for {kin['object_id']}")
            summary.append({
                "shard": shard["path"], "log_time": log_time, "object_id": kin["object_id"],
                "pose_index": kin["pose_index"], "split": kin["split"], "data_type": kin["data_type"],
                "joint_values": kin["joint_values"], "points": int(len(xyz)),
                "bbox_min": xyz.min(axis=0).tolist(), "bbox_max": xyz.max(axis=0).tolist(),
                "part_counts": {str(k): int(v) for k, v in zip(*np.unique(instance, return_counts=True))},
                "motion_counts": {str(k): int(v) for k, v in zip(*np.unique(motion, return_counts=True))},
                "tree_edges": kin["tree_edges"], "graph_edges": len(kin["graph_edges"]),
                "transforms": len(tf.transforms), "depth_views": len(views),
                "depth_valid": [int((d > 0).sum()) for d, _ in views],
                "camera_k": [list(c.K) for _, c in views][:1],
            })
            count += 1
        if count != shard["samples"]:
            sys.exit(f"{path}: {count} samples, manifest says {shard['samples']}")
        print(f"{shard['path']}: {count} samples, sha256 ok")
    if args.summary_json:
        json.dump(summary, open(args.summary_json, "w"), indent=1)
    print(f"{len(summary)} samples read")


if __name__ == "__main__":
    main()
