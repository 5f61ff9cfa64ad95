#!/usr/bin/env python3
"""Checks examples/torch_dataset.py's splitting without torch (numpy and the MCAP packages).

    python3 tests/oracle/torch_split.py DATASET_DIR_OR_S3_URL

For 1 x 1, 2 x 3 and 3 x 2 (ranks x workers): over all (rank, worker) pairs each sample of
the train split is yielded exactly once per epoch; the same seed gives the same order, another
epoch another order; the samples are the manifest's (object, pose) pairs."""
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "examples"))
import torch_dataset  # noqa: E402




def epoch_keys(root, seed, epoch, ranks, workers):
    keys = []
    for rank in range(ranks):
        for worker in range(workers):
            ds = torch_dataset.KhfarmDataset(root, seed=seed, rank=rank, world_size=ranks,
                                             worker_id=worker, num_workers=workers, verify=True)
            ds.set_epoch(epoch)
            keys.extend((s["kinematics"]["object_id"], s["kinematics"]["pose_index"]) for s in ds)
    return keys


def main():
    root = sys.argv[1]
    manifest = json.loads(torch_dataset.read_bytes(root, "manifest.json"))
    expected = sorted(
        (o["id"], p) for o in manifest["objects"] if o["split"] == "train" for p in range(o["samples"])
    )
    train_shards = [s for s in manifest["shards"] if s["split"] == "train"]
    assert len(train_shards) >= 3, "the check needs several shards"
    orders = {}
    for ranks, workers in [(1, 1), (2, 3), (3, 2)]:
        for epoch in (0, 1):
            keys = epoch_keys(root, 7, epoch, ranks, workers)
            assert len(keys) == len(set(keys)), f"{ranks}x{workers} epoch {epoch}: a sample twice"
            assert sorted(keys) == expected, f"{ranks}x{workers} epoch {epoch}: not every sample once"
            orders[(ranks, workers, epoch)] = keys
        assert epoch_keys(root, 7, 0, ranks, workers) == orders[(ranks, workers, 0)], "seeded"
        assert orders[(ranks, workers, 0)] != orders[(ranks, workers, 1)], "epochs reshuffle"
    try:
        torch_dataset.assign_shards(train_shards, 0, 0, 2, 2, 0, 1)
        raise AssertionError("rank 2 of 2 accepted")
    except ValueError:
        pass
    print(json.dumps({"samples": len(expected), "shards": len(train_shards)}))


if __name__ == "__main__":
    main()
