#!/usr/bin/env python3
"""Recompute `khfarm eval`'s segmentation mAP at IoU 0.5 from its dumped predictions and the
dataset's shards, with the public MCAP libraries and numpy only (no khfarm code).

    python3 tests/oracle/seg_map.py DATA_DIR PREDICTIONS.jsonl REPORT.json

Per end-to-end line of the dump: the ground-truth parts are the labels of the stored cloud's
points at `seg_point_indices` (the points the network saw); the predicted parts are point
lists into those. PartNet's AP: every prediction of a category, highest score first, is
matched to the ground-truth part it overlaps most; a hit when that IoU exceeds 0.5 and the
part is not already taken in its sample; AP is the area under the precision envelope over
recall; a prediction's rank is its `score`, the confidence times the maskness (checked
here). Checks the per-category and overall values against the report's `map_50` and prints
them, with the hit counts, as JSON.
"""
import collections
import glob
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "examples"))
from read_shards import iter_samples  # noqa: E402  (the public-library reader we ship)


def voc_ap(hits, n_truth):
    """All-point interpolated AP (PASCAL VOC 2010+, PartNet's `compute_ap`)."""
    if n_truth == 0:
        return 0.0
    hits = np.asarray(hits, dtype=float)
    tp = np.cumsum(hits)
    fp = np.cumsum(1.0 - hits)
    recall = np.concatenate([[0.0], tp / n_truth, [1.0]])
    precision = np.concatenate([[0.0], tp / np.maximum(tp + fp, 1e-12), [0.0]])
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    changes = np.where(recall[1:] != recall[:-1])[0]
    return float(np.sum((recall[changes + 1] - recall[changes]) * precision[changes + 1]))


def main():
    data, dump, report_path = sys.argv[1:4]
    labels = {}
    for shard in sorted(glob.glob(os.path.join(data, "test", "*.mcap"))):
        for _, cloud, kin, _ in iter_samples(shard):
            key = (kin["object_id"], kin["pose_index"])
            assert key not in labels, f"two test samples are {key}"
            labels[key] = np.asarray(cloud["instance"], dtype=np.int64)

    # Per category: (score, sample number, prediction number, iou per truth part).
    predictions = collections.defaultdict(list)
    n_truth = collections.Counter()
    sample_no = 0
    for line in open(dump):
        d = json.loads(line)
        if d["segmentation"] != "predicted":
            continue
        idx = np.asarray(d["seg_point_indices"], dtype=np.int64)
        assert len(idx) == d["seg_points"], "one index per point the network saw"
        truth = labels[(d["object_id"], d["pose_index"])][idx]
        parts = np.unique(truth)
        assert sorted(d["truth"]["parts"]) == parts.tolist(), f"{d['object_id']} pose {d['pose_index']}: truth parts {d['truth']['parts']} vs the cloud's {parts.tolist()}"
        truth_masks = truth[None, :] == parts[:, None]
        for cat in (d["category"], "Overall"):
            n_truth[cat] += len(parts)
        for k, p in enumerate(d["predicted"]["parts"]):
            mask = np.zeros(len(idx), dtype=bool)
            mask[np.asarray(p["points"], dtype=np.int64)] = True
            # The rank: the confidence head's output times the mask's mean probability.
            score = p["confidence"] * p["maskness"]
            assert abs(score - p["score"]) <= 1e-6 * max(1.0, abs(score)), f"score {p['score']} vs confidence x maskness {score}"
            score = p["score"]
            inter = (truth_masks & mask).sum(axis=1)
            union = (truth_masks | mask).sum(axis=1)
            iou = inter / np.maximum(union, 1)
            for cat in (d["category"], "Overall"):
                predictions[cat].append((score, sample_no, k, iou))
        sample_no += 1

    report = json.load(open(report_path))["segmentation"]
    out = {}
    for cat in sorted(n_truth):
        ranked = sorted(predictions[cat], key=lambda r: (-r[0], r[1], r[2]))
        taken = set()
        hits = []
        for _, s, _, iou in ranked:
            # The best-overlapping part; on equal IoU the first part.
            t = int(np.argmax(iou)) if len(iou) else -1
            hit = t >= 0 and iou[t] > 0.5 and (s, t) not in taken
            if hit:
                taken.add((s, t))
            hits.append(hit)
        ap = voc_ap(hits, n_truth[cat])
        reported = report[cat]["map_50"]
        assert abs(ap - reported) < 1e-9, f"{cat}: mAP recomputed {ap} vs reported {reported}"
        out[cat] = {"map_50": ap, "hits": int(sum(hits)), "predictions": len(hits), "truth_parts": n_truth[cat]}
    assert set(out) == set(report), f"categories {sorted(out)} vs the report's {sorted(report)}"
    print(json.dumps(out, indent=1, sort_keys=True))


if __name__ == "__main__":
    main()
