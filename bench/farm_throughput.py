#!/usr/bin/env python3
"""Farm throughput: one job run as 1 process with 1 and 2 threads, and as N = 2, 3 local
processes (`--shard-index I --shard-count N`, 1 thread each, side by side) followed by
`khfarm merge`; plus `khfarm verify` of the result. Every variant's shards and manifest are
compared byte for byte with the single-process output.

usage: bench/farm_throughput.py [--input ../shared/data/partnet-mobility-corpus] [--poses 6]
                                [--points 4096] [--khfarm target/release/khfarm]

Prints a table (wall seconds, samples/s, MB written, MB/s of output). On the 2-core VM, N
processes beyond 2 only share the cores; the table shows what splitting costs, not a speed-up.
"""
import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time


def tree_digest(root):
    h = hashlib.sha256()
    for dirpath, _, files in sorted(os.walk(root)):
        for name in sorted(files):
            path = os.path.join(dirpath, name)
            h.update(os.path.relpath(path, root).encode())
            h.update(open(path, "rb").read())
    return h.hexdigest()


def output_bytes(root):
    m = json.load(open(os.path.join(root, "manifest.json")))
    return sum(s["bytes"] for s in m["shards"]), m["totals"]["train_samples"] + m["totals"]["test_samples"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--input", default=os.path.join(os.path.dirname(__file__), "../../shared/data/partnet-mobility-corpus"))
    ap.add_argument("--poses", type=int, default=6)
    ap.add_argument("--points", type=int, default=4096)
    ap.add_argument("--khfarm", default=os.path.join(os.path.dirname(__file__), "../target/release/khfarm"))
    args = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="khfarm-farm-bench-")
    job = ["--input", args.input, "--poses", str(args.poses), "--points", str(args.points)]

    def generate(out, *extra):
        return subprocess.Popen([args.khfarm, "generate", "--out", out, *job, *extra],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)

    rows = []
    reference = None
    for label, procs, threads in [("1 process, 1 thread", 1, 1), ("1 process, 2 threads", 1, 2),
                                  ("2 processes x 1 thread + merge", 2, 1), ("3 processes x 1 thread + merge", 3, 1)]:
        base = os.path.join(tmp, label.replace(" ", "_").replace(",", ""))
        start = time.perf_counter()
        if procs == 1:
            out = base
            p = generate(out, "--threads", str(threads))
            _, err = p.communicate()
            assert p.returncode in (0, 3), err.decode()
        else:
            parts = [f"{base}-part{i}" for i in range(procs)]
            ps = [generate(parts[i], "--threads", "1", "--shard-index", str(i), "--shard-count", str(procs)) for i in range(procs)]
            for p in ps:
                _, err = p.communicate()
                assert p.returncode in (0, 3), err.decode()
            out = base
            r = subprocess.run([args.khfarm, "merge", out, *parts], capture_output=True)
            assert r.returncode in (0, 3), r.stderr.decode()
        wall = time.perf_counter() - start
        nbytes, samples = output_bytes(out)
        digest = tree_digest(out)
        reference = reference or digest
        rows.append((label, wall, samples / wall, nbytes / 1e6, nbytes / 1e6 / wall, digest == reference))
    start = time.perf_counter()
    r = subprocess.run([args.khfarm, "verify", out], capture_output=True)
    verify_s = time.perf_counter() - start
    assert r.returncode == 0, r.stderr.decode()

    print(f"farm throughput: {args.input}, {args.poses} poses x {args.points} points, {os.cpu_count()} cores")
    print(f"| run | wall s | samples/s | MB out | MB/s out | same bytes as 1 process |")
    print(f"|---|---|---|---|---|---|")
    for label, wall, sps, mb, mbps, same in rows:
        print(f"| {label} | {wall:.1f} | {sps:.1f} | {mb:.1f} | {mbps:.2f} | {'yes' if same else 'NO'} |")
    print(f"| verify (sha256, decode, invariants) | {verify_s:.1f} | {samples / verify_s:.1f} | | {nbytes / 1e6 / verify_s:.2f} | |")
    shutil.rmtree(tmp)
    if not all(r[-1] for r in rows):
        sys.exit(1)


if __name__ == "__main__":
    main()
