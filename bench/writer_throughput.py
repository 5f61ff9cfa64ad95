#!/usr/bin/env python3
"""The shard writer alone: khfarm's "encode, compress, hash, write" stage (from `generate
--timings`, one thread) against the raw `mcap` crate writing the same messages with the same
settings (bench/raw_mcap_write.rs: zstd level 1, 384 KiB chunks, fsync, rename, sha256), in MB/s
of shard bytes written.

usage: bench/writer_throughput.py [--input ../shared/data/partnet-mobility-corpus] [--poses 6]
                                  [--points 4096] [--khfarm target/release/khfarm]
                                  [--raw target/release/examples/raw_mcap_write]

Build both first: cargo build --release && cargo build --release --example raw_mcap_write.
khfarm's stage also encodes the messages (protobuf point clouds, JSON records, transforms),
which the raw writer is handed ready-made: the gap is what encoding costs.
"""
import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser()
    ap.add_argument("--input", default=os.path.join(here, "../../shared/data/partnet-mobility-corpus"))
    ap.add_argument("--poses", type=int, default=6)
    ap.add_argument("--points", type=int, default=4096)
    ap.add_argument("--khfarm", default=os.path.join(here, "../target/release/khfarm"))
    ap.add_argument("--raw", default=os.path.join(here, "../target/release/examples/raw_mcap_write"))
    args = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="khfarm-writer-bench-")
    try:
        out = os.path.join(tmp, "ds")
        r = subprocess.run([args.khfarm, "generate", "--input", args.input, "--out", out, "--poses", str(args.poses),
                            "--points", str(args.points), "--threads", "1", "--timings"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        if r.returncode not in (0, 3):
            sys.exit(r.stderr)
        m = re.search(r"encode, compress, hash, write\s+([0-9.]+) s", r.stderr)
        khfarm_s = float(m.group(1))
        manifest = json.load(open(os.path.join(out, "manifest.json")))
        mb = sum(s["bytes"] for s in manifest["shards"]) / 1e6
        samples = manifest["totals"]["train_samples"] + manifest["totals"]["test_samples"]
        r = subprocess.run([args.raw, out], capture_output=True, text=True, check=True)
        raw_s = float(re.search(r"([0-9.]+) seconds", r.stdout).group(1))
        print(f"{samples} samples, {len(manifest['shards'])} shards, {mb:.1f} MB "
              f"({args.poses} poses x {args.points} points)")
        print("| writer | s | MB/s | vs raw mcap |")
        print("|---|---|---|---|")
        print(f"| raw mcap crate (messages ready-made) | {raw_s:.3f} | {mb / raw_s:.1f} | 1.00x |")
        print(f"| khfarm SplitWriter (encode + write) | {khfarm_s:.3f} | {mb / khfarm_s:.1f} | {khfarm_s / raw_s:.2f}x the time |")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
