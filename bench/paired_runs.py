#!/usr/bin/env python3
"""Two khfarm builds, the same command, whole processes in pairs: which is faster.

usage: paired_runs.py --before BIN --after BIN [--pairs 30] -- ARGS...

Runs `BIN ARGS... --out FRESH_DIR` for both binaries in each of --pairs pairs, the order
alternating from pair to pair (before first, then after first), so that both runs of a pair
share the VM's swings, which on this project's 2-core VM last minutes and are larger than a
change of a few percent. Exit codes 0 and 3 (finished with skips) count as success. Prints
each build's median and minimum wall time, the median of the pairs' differences, and in how
many pairs the after build was faster.

    python3 bench/paired_runs.py --before OLD/khfarm --after NEW/khfarm --pairs 30 -- \\
        generate --input ../shared/data/partnet-mobility --poses 18 --points 10000 --threads 1
"""
import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--before", required=True)
    parser.add_argument("--after", required=True)
    parser.add_argument("--pairs", type=int, default=30)
    parser.add_argument("args", nargs=argparse.REMAINDER, help="-- then the khfarm arguments")
    opts = parser.parse_args()
    args = opts.args[1:] if opts.args[:1] == ["--"] else opts.args
    if not args:
        parser.error("the khfarm arguments are missing (after --)")
    bins = {"before": opts.before, "after": opts.after}
    times = {k: [] for k in bins}
    with tempfile.TemporaryDirectory() as tmp:
        out = f"{tmp}/out"
        for i in range(opts.pairs):
            for k in ("before", "after") if i % 2 == 0 else ("after", "before"):
                shutil.rmtree(out, ignore_errors=True)
                t0 = time.perf_counter()
                run = subprocess.run([bins[k], *args, "--out", out], capture_output=True, text=True)
                times[k].append(time.perf_counter() - t0)
                if run.returncode not in (0, 3):
                    sys.exit(f"paired_runs: {bins[k]} exited {run.returncode}: {run.stderr.strip()[-400:]}")
    diff = [a - b for a, b in zip(times["after"], times["before"])]
    print(f"command: khfarm {' '.join(args)}; {opts.pairs} pairs, the order alternating")
    print("| build | median s | min s |")
    print("|---|---:|---:|")
    for k in bins:
        print(f"| {k} ({bins[k]}) | {statistics.median(times[k]):.3f} | {min(times[k]):.3f} |")
    faster = sum(d < 0 for d in diff)
    print(f"after - before, median of the pairs: {statistics.median(diff) * 1e3:+.1f} ms; "
          f"after faster in {faster} of {opts.pairs}")


if __name__ == "__main__":
    main()
