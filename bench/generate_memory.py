#!/usr/bin/env python3
"""Peak RSS of `khfarm generate` as the job grows in objects and in poses.

Runs each job once per binary (a fresh output folder each time) and prints a table of peak
resident set size (getrusage of the child, KiB -> MB) and wall time. Jobs: the catalog at
--objects N (poses fixed), and a fixed catalog size at --poses P.

usage: bench/generate_memory.py --khfarm BIN [--khfarm BIN2 ...] [--threads 2] [--points 4000]
       [--objects 20,200,1000] [--poses 2,20,60] [--base-poses 4] [--base-objects 20]
       [--input DIR]   (real objects instead of the catalog; --objects then caps how many)
"""
import argparse
import os
import shutil
import subprocess
import tempfile
import time


def peak_rss(cmd):
    """(peak RSS in KiB, wall seconds) of one run of cmd."""
    start = time.perf_counter()
    child = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(child.pid, 0)
    wall = time.perf_counter() - start
    err = child.stderr.read().decode(errors="replace")
    code = os.waitstatus_to_exitcode(status)
    if code not in (0, 3):
        raise SystemExit(f"{' '.join(cmd)} exited {code}:\n{err}")
    return usage.ru_maxrss, wall


def run(binary, objects, poses, args, tmp):
    out, cache = os.path.join(tmp, "out"), os.path.join(tmp, "cache")
    for d in (out, cache):
        shutil.rmtree(d, ignore_errors=True)
    cmd = [binary, "generate", "--objects", str(objects), "--poses", str(poses),
           "--points", str(args.points), "--threads", str(args.threads), "--out", out]
    cmd += ["--input", args.input] if args.input else ["--cache", cache]
    return peak_rss(cmd)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--khfarm", action="append", required=True)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--points", type=int, default=4000)
    p.add_argument("--objects", default="20,200,1000")
    p.add_argument("--poses", default="2,20,60")
    p.add_argument("--base-poses", type=int, default=4)
    p.add_argument("--base-objects", type=int, default=20)
    p.add_argument("--input")
    args = p.parse_args()
    jobs = [(int(n), args.base_poses) for n in args.objects.split(",")]
    jobs += [(args.base_objects, int(k)) for k in args.poses.split(",")]
    print(f"generate, {args.threads} threads, {args.points} points, "
          f"{'objects from ' + args.input if args.input else 'the catalog'}; one run each")
    print()
    print("| binary | objects | poses | samples | peak RSS MB | wall s |")
    print("|---|---:|---:|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        for binary in args.khfarm:
            for objects, poses in jobs:
                rss, wall = run(binary, objects, poses, args, tmp)
                print(f"| {binary} | {objects} | {poses} | {objects * poses} | {rss / 1024:.1f} | {wall:.2f} |",
                      flush=True)


if __name__ == "__main__":
    main()
