#!/usr/bin/env python3
"""`generate --compression zstd|lz4|none`: write cost, whole-process time, size and read time.

usage: compression.py --khfarm BIN --input DIR [--poses 6] [--points 4096] [--threads 1]
                      [--repeats 3] [--zstd-levels -1,-3]

For each choice (zstd at its default level 1, lz4, none, and zstd at each of --zstd-levels;
runs alternating, --repeats rounds): `khfarm generate --input DIR --poses P --points N
--threads T --compression C [--zstd-level L] --timings` into a fresh folder, timing the whole process and reading the
"encode, compress, hash, write" stage from --timings; the shards' total bytes from the
manifest; then the read side twice: `khfarm verify` (every message decoded, every sample
checked) and a pass of the PyPI `mcap` reader over every message's bytes (chunks decompressed,
no decoding), both whole processes. Prints the best of the rounds per choice and the ratios to
zstd, the default.
"""
import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time

CHOICES = ["zstd", "lz4", "none"]

READ_ALL = """
import sys
from mcap.reader import make_reader
n = 0
for path in sys.argv[1:]:
    with open(path, "rb") as f:
        for _, _, message in make_reader(f).iter_messages():
            n += len(message.data)
print(n)
"""


def timed(cmd, **kw):
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if out.returncode not in (0, 3):
        sys.exit(f"{' '.join(cmd)} failed:\n{out.stderr}")
    return time.perf_counter() - t0, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--khfarm", required=True)
    ap.add_argument("--input", required=True)
    ap.add_argument("--poses", type=int, default=6)
    ap.add_argument("--points", type=int, default=4096)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--zstd-levels", default="", help="comma-separated zstd levels to add as rows, e.g. -1,-3")
    args = ap.parse_args()
    choices = CHOICES + [f"zstd {int(l)}" for l in args.zstd_levels.split(",") if l.strip()]
    tmp = tempfile.mkdtemp(prefix="khfarm-compression-")
    best = {c: {} for c in choices}
    for r in range(args.repeats):
        for c in choices:
            out = os.path.join(tmp, f"{c.replace(' ', '')}-{r}")
            flags = ["--compression", c] if " " not in c else ["--compression", "zstd", "--zstd-level", c.split()[1]]
            wall, run = timed([args.khfarm, "generate", "--input", args.input, "--poses", str(args.poses),
                               "--points", str(args.points), "--threads", str(args.threads),
                               *flags, "--timings", "--out", out])
            stage = re.search(r"encode, compress, hash, write\s+([\d.]+) s\s+([\d.]+)%", run.stderr)
            manifest = json.load(open(os.path.join(out, "manifest.json")))
            shards = [os.path.join(out, s["path"]) for s in manifest["shards"]]
            samples = manifest["totals"]["train_samples"] + manifest["totals"]["test_samples"]
            verify, _ = timed([args.khfarm, "verify", out])
            read, _ = timed([sys.executable, "-c", READ_ALL] + shards)
            row = {
                "wall": wall, "write": float(stage.group(1)) if stage else float("nan"),
                "write_pct": float(stage.group(2)) if stage else float("nan"),
                "bytes": sum(s["bytes"] for s in manifest["shards"]), "samples": samples,
                "verify": verify, "read": read,
            }
            for k, v in row.items():
                keep = max if k in ("bytes", "samples") else min
                best[c][k] = keep(best[c].get(k, v), v)
    z = best["zstd"]
    print(f"generate --input {args.input} --poses {args.poses} --points {args.points} "
          f"--threads {args.threads}: {z['samples']} samples; best of {args.repeats} rounds alternating")
    print()
    print("| --compression (--zstd-level) | generate s (vs zstd) | write stage s (% of thread time) | MB of shards (vs zstd) | verify s | PyPI mcap read s |")
    print("|---|---:|---:|---:|---:|---:|")
    for c in choices:
        b = best[c]
        print(f"| {c} | {b['wall']:.2f} ({b['wall'] / z['wall']:.2f}x) | {b['write']:.3f} ({b['write_pct']:.1f} %) | "
              f"{b['bytes'] / 1e6:.1f} ({b['bytes'] / z['bytes']:.2f}x) | {b['verify']:.2f} | {b['read']:.2f} |")


if __name__ == "__main__":
    main()
