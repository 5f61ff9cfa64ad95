#!/usr/bin/env python3
"""A PyTorch IterableDataset over a khfarm dataset folder, with the public MCAP packages only.

    pip install mcap mcap-protobuf-support numpy torch   # + boto3 or fsspec/s3fs for buckets
    from torch_dataset import KhfarmDataset
    ds = KhfarmDataset("data/", split="train", seed=0)   # or "s3://bucket/prefix"
    for epoch in range(E):
        ds.set_epoch(epoch)
        for sample in torch.utils.data.DataLoader(ds, batch_size=None, num_workers=4): ...

Shards are split across DataLoader workers and distributed ranks (torch.distributed, when
initialised): each epoch the manifest's shards are shuffled with (seed, epoch), and worker w of
rank r of R ranks x W workers takes every (R * W)-th shard from position r * W + w, so every
sample is yielded exactly once per epoch over all of them; samples within a shard are shuffled
with (seed, epoch, shard). Only the manifest's shards are read (verified against its sha256
when `verify=True`), so a dataset that is still being written is never read half-way.

A root that is a URL (`s3://bucket/prefix`, or any fsspec URL: gs://, az://, ...) is read
through fsspec when it is installed, else (s3:// only) through boto3, which takes its endpoint
and credentials from the environment (AWS_ENDPOINT_URL for an S3-compatible server). Each shard
is fetched whole, once per epoch, into memory; the manifest is what a finished `khfarm generate
--out s3://...` uploads last, so a dataset still being written is never read.

A root that is a `khfarm serve` job (`http://HOST:PORT/jobs/ID`) is followed while the job
runs: each iteration polls the job's live manifest, yields every shard of the split once as
soon as it is listed (shard k of the split to worker slot k mod slots, in listing order), and
ends when the job is done (an error if it failed or was cancelled); later epochs read the
finished manifest like a folder. KHFARM_TOKEN is sent as the bearer token when set.

Without torch the same class is a plain iterable (the splitting is `assign_shards`, tested
with numpy alone); `rank`, `world_size`, `worker_id` and `num_workers` may be given explicitly.
"""
import hashlib
import io
import json
import os
import sys
import time
import urllib.request

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from read_shards import iter_samples  # noqa: E402

try:
    import torch
    from torch.utils.data import IterableDataset as _Base
except ImportError:  # the splitting works (and is tested) without torch
    torch = None
    _Base = object


def is_service(root):
    return root.startswith(("http://", "https://"))


def http_get(url):
    request = urllib.request.Request(url)
    if os.environ.get("KHFARM_TOKEN"):
        request.add_header("Authorization", "Bearer " + os.environ["KHFARM_TOKEN"])
    with urllib.request.urlopen(request, timeout=60) as response:
        return response.read()


def read_bytes(root, rel):
    """The bytes of `rel` under `root`: a folder, a bucket URL or a `khfarm serve` job."""
    if is_service(root):
        base = root.rstrip("/")
        return http_get(base + "/manifest.json" if rel == "manifest.json" else base + "/files/" + rel)
    if "://" not in root or root.startswith("file://"):
        base = root[len("file://"):] if root.startswith("file://") else root
        with open(os.path.join(base, rel), "rb") as f:
            return f.read()
    url = root.rstrip("/") + "/" + rel
    try:
        import fsspec

        # ImportError when the scheme's filesystem package is missing (s3fs for s3://: fsspec
        # alone comes with torch), ValueError when fsspec knows no such scheme.
        fsspec.get_filesystem_class(url.split("://", 1)[0])
    except (ImportError, ValueError):
        fsspec = None
    if fsspec is not None:
        with fsspec.open(url, "rb") as f:
            return f.read()
    if not url.startswith("s3://"):
        raise ValueError(f"{url}: install fsspec (with its filesystem for this scheme) to read it")
    import boto3
    bucket, _, key = url[len("s3://"):].partition("/")
    return boto3.client("s3").get_object(Bucket=bucket, Key=key)["Body"].read()


def assign_shards(shards, seed, epoch, rank, world_size, worker_id, num_workers, shuffle=True):
    """The shards (manifest entries) one worker of one rank reads in this epoch, in order.

    Every shard goes to exactly one (rank, worker) pair; the same arguments give the same
    answer on every machine."""
    if not (0 <= rank < world_size and 0 <= worker_id < num_workers):
        raise ValueError(f"rank {rank} of {world_size}, worker {worker_id} of {num_workers}")
    order = np.arange(len(shards))
    if shuffle:
        order = np.random.default_rng([seed, epoch]).permutation(len(shards))
    slot, slots = rank * num_workers + worker_id, world_size * num_workers
    return [shards[i] for i in order[slot::slots]]


def sample_order(n, seed, epoch, shard_index, shuffle=True):
    """The order in which a shard's n samples are yielded."""
    if not shuffle:
        return np.arange(n)
    return np.random.default_rng([seed, epoch, shard_index]).permutation(n)


class KhfarmDataset(_Base):
    """Yields dicts: points (N, 3) float32 metres in the object frame, instance (N,) uint16 part
    ids, motion (N,) uint8, kinematics (the /kinematics record), shard and index in shard."""

    def __init__(self, root, split="train", seed=0, shuffle=True, verify=False,
                 rank=None, world_size=None, worker_id=None, num_workers=None):
        self.root = root
        self.split = split
        self.seed = seed
        self.shuffle = shuffle
        self.verify = verify
        self.epoch = 0
        self._fixed = (rank, world_size, worker_id, num_workers)
        self._take_manifest(json.loads(read_bytes(root, "manifest.json")))

    def _take_manifest(self, manifest):
        # A live manifest (a job still running) lists a prefix of each split's final shards.
        self.live = "live" in manifest
        self.shards = [s for s in manifest["shards"] if s["split"] == self.split]
        self.index = {s["path"]: i for i, s in enumerate(self.shards)}
        return manifest

    def set_epoch(self, epoch):
        self.epoch = epoch

    def __len__(self):
        return sum(s["samples"] for s in self.shards)

    def _placement(self):
        rank, world_size, worker_id, num_workers = self._fixed
        if torch is not None:
            info = torch.utils.data.get_worker_info()
            if worker_id is None and info is not None:
                worker_id, num_workers = info.id, info.num_workers
            dist = torch.distributed
            if rank is None and dist.is_available() and dist.is_initialized():
                rank, world_size = dist.get_rank(), dist.get_world_size()
        return (rank or 0, world_size or 1, worker_id or 0, num_workers or 1)

    def shards_for_me(self):
        rank, world_size, worker_id, num_workers = self._placement()
        return assign_shards(self.shards, self.seed, self.epoch, rank, world_size, worker_id,
                             num_workers, self.shuffle)

    def _follow(self):
        """The shards of a running job for this worker, as they are listed, until it is done."""
        rank, world_size, worker_id, num_workers = self._placement()
        slot, slots = rank * num_workers + worker_id, world_size * num_workers
        taken = 0
        while True:
            manifest = self._take_manifest(json.loads(read_bytes(self.root, "manifest.json")))
            for k in range(taken, len(self.shards)):
                if k % slots == slot:
                    yield self.shards[k]
            taken = len(self.shards)
            if not self.live:
                return
            state = manifest["live"]["state"]
            if state in ("failed", "cancelled"):
                raise RuntimeError(f"{self.root}: the job is {state}: {manifest['live'].get('error')}")
            time.sleep(0.5)

    def __iter__(self):
        shards = self._follow() if self.live else self.shards_for_me()
        for shard in shards:
            path = self.root.rstrip("/") + "/" + shard["path"]
            data = read_bytes(self.root, shard["path"])
            if self.verify and hashlib.sha256(data).hexdigest() != shard["sha256"]:
                raise ValueError(f"{path}: sha256 does not match the manifest")
            samples = list(iter_samples(io.BytesIO(data)))
            if len(samples) != shard["samples"]:
                raise ValueError(f"{path}: {len(samples)} samples, the manifest says {shard['samples']}")
            for k in sample_order(len(samples), self.seed, self.epoch, self.index[shard["path"]], self.shuffle):
                _, cloud, kin, _ = samples[k]
                yield {
                    "points": np.stack([cloud["x"], cloud["y"], cloud["z"]], axis=1),
                    "instance": cloud["instance"],
                    "motion": cloud["motion"],
                    "kinematics": kin,
                    "shard": shard["path"],
                    "index_in_shard": int(k),
                }


if __name__ == "__main__":
    ds = KhfarmDataset(sys.argv[1], split=sys.argv[2] if len(sys.argv) > 2 else "train")
    n = sum(1 for _ in ds)
    print(f"{n} samples of {len(ds)} in {len(ds.shards)} shards")
