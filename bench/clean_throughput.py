#!/usr/bin/env python3
"""Clean-sample throughput: khfarm against an independent Python reference, in one run.

usage: bench/clean_throughput.py [--data ../shared/data/partnet-mobility] [--poses 18] [--points 10000]
                                 [--khfarm target/release/khfarm] [--repeat 3] [--zstd-level L]...
                                 [--rounds N] [--baseline OTHER_KHFARM]...

khfarm: `generate --threads 1` end to end (process start, URDF parse, mesh load, pose draws with
interpenetration tests, sampling, part graph, MCAP encoding with zstd, sha256, manifest).
Reference: the same objects and pose count, yourdfpy forward kinematics (update_cfg) then trimesh
area-weighted sampling of the posed visual meshes (scene.to_geometry() +
trimesh.sample.sample_surface), single-threaded, timed two ways: its posing and sampling alone
(mesh loading excluded, the conservative ratio), and as a whole process (interpreter start,
imports, URDF and mesh loading, posing, sampling: what a user of such a script waits for, as
khfarm's row is). Prints a table; quote the ratio together with the machine.
"""
import argparse
import glob
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import trimesh  # noqa: E402
import yourdfpy  # noqa: E402


def reference(urdfs, poses, points, seed=0):
    rng = np.random.default_rng(seed)
    load_start = time.perf_counter()
    robots = [yourdfpy.URDF.load(u, load_meshes=True, build_collision_scene_graph=False, load_collision_meshes=False) for u in urdfs]
    start = time.perf_counter()
    samples = 0
    for robot in robots:
        for _ in range(poses):
            cfg = {}
            for name in robot.actuated_joint_names:
                j = robot.joint_map[name]
                lo, hi = (-np.pi, np.pi) if j.type == "continuous" else (j.limit.lower, j.limit.upper)
                cfg[name] = rng.uniform(lo, hi)
            robot.update_cfg(cfg)
            mesh = robot.scene.to_geometry()
            pts, faces = trimesh.sample.sample_surface(mesh, points)
            assert len(pts) == points
            samples += 1
    end = time.perf_counter()
    return samples, end - start, end - load_start


def khfarm(binary, data, poses, points, repeat, extra=()):
    best = None
    for _ in range(repeat):
        out = tempfile.mkdtemp()
        start = time.perf_counter()
        run = subprocess.run([binary, "generate", "--input", data, "--out", out, "--poses", str(poses), "--points", str(points), "--threads", "1", "--timings", *extra], capture_output=True, text=True)
        secs = time.perf_counter() - start
        if run.returncode not in (0, 3):
            sys.exit(run.stderr)
        m = json.load(open(os.path.join(out, "manifest.json")))
        shutil.rmtree(out)
        samples = m["totals"]["train_samples"] + m["totals"]["test_samples"]
        good = [o["source"] for o in m["objects"]]
        # The stages that do the reference's work: pose draws + FK (+ interpenetration tests,
        # which the reference does not do) and surface sampling, from --timings.
        stage = {}
        for line in run.stderr.splitlines():
            for name in ("poses (draw, FK, interpenetration)", "clouds (surface sampling or scans)"):
                if line.strip().startswith(name):
                    stage[name] = float(line.strip()[len(name):].split()[0])
        same_work = sum(stage.values())
        if best is None or secs < best[1]:
            best = (samples, secs, good, same_work)
    return best


def reference_process(urdfs, poses, points, repeat):
    """The reference as a user runs it: a fresh Python process that imports, loads and samples."""
    best = None
    for _ in range(repeat):
        start = time.perf_counter()
        run = subprocess.run([sys.executable, os.path.abspath(__file__), "--reference-only", "--poses", str(poses), "--points", str(points), *urdfs], capture_output=True, text=True)
        secs = time.perf_counter() - start
        if run.returncode != 0:
            sys.exit(run.stderr)
        best = secs if best is None else min(best, secs)
    return best


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    if "--reference-only" in sys.argv:
        ap = argparse.ArgumentParser()
        ap.add_argument("--reference-only", action="store_true")
        ap.add_argument("--poses", type=int)
        ap.add_argument("--points", type=int)
        ap.add_argument("urdfs", nargs="+")
        args = ap.parse_args()
        reference(args.urdfs, args.poses, args.points)
        return
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=os.path.join(here, "..", "..", "shared", "data", "partnet-mobility"))
    ap.add_argument("--poses", type=int, default=18)
    ap.add_argument("--points", type=int, default=10000)
    ap.add_argument("--khfarm", default=os.path.join(os.environ.get("CARGO_TARGET_DIR", os.path.join(here, "..", "target")), "release", "khfarm"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--zstd-level", type=int, action="append", default=[],
                    help="also time khfarm with --zstd-level L (repeatable); rows in the same run")
    ap.add_argument("--compression", action="append", default=[], choices=["zstd", "lz4", "none"],
                    help="also time khfarm with --compression C (repeatable); rows in the same run")
    ap.add_argument("--rounds", type=int, default=1,
                    help="rounds of (every khfarm binary, best of --repeat; the reference once, in process and as a process), "
                         "each round's ratios printed and their median: the VM's swings last minutes, so a ratio within a round "
                         "shares them")
    ap.add_argument("--baseline", action="append", default=[],
                    help="another khfarm binary timed in the same rounds (repeatable), in alternating order")
    args = ap.parse_args()
    data = os.path.abspath(args.data)
    if args.rounds > 1 or args.baseline:
        rounds(args, data)
        return
    k_samples, k_secs, good, k_same = khfarm(args.khfarm, data, args.poses, args.points, args.repeat)
    variants = [(f"--zstd-level {l}", ["--zstd-level", str(l)]) for l in args.zstd_level]
    variants += [(f"--compression {c}", ["--compression", c]) for c in args.compression]
    variants = [(name, khfarm(args.khfarm, data, args.poses, args.points, args.repeat, extra)[1]) for name, extra in variants]
    urdfs = [os.path.join(os.path.dirname(data), s) for s in good]
    runs = [reference(urdfs, args.poses, args.points) for _ in range(args.repeat)]
    r_samples, r_secs = runs[0][0], min(r[1] for r in runs)
    l_secs = min(r[2] for r in runs)
    w_secs = reference_process(urdfs, args.poses, args.points, args.repeat)
    k_rate, r_rate, l_rate, w_rate = k_samples / k_secs, r_samples / r_secs, r_samples / l_secs, r_samples / w_secs
    cpu = platform.processor() or platform.machine()
    print(f"machine: {os.cpu_count()} cores, {cpu}; objects: {len(urdfs)} from {data}; {args.poses} poses, {args.points} points; best of {args.repeat}")
    print(f"| implementation | threads | samples | seconds | samples/s | ratio |")
    print(f"|---|---|---|---|---|---|")
    print(f"| yourdfpy + trimesh (reference, load excluded) | 1 | {r_samples} | {r_secs:.2f} | {r_rate:.1f} | 1.0x |")
    print(f"| yourdfpy + trimesh, URDF and mesh loading included | 1 | {r_samples} | {l_secs:.2f} | {l_rate:.1f} | {l_rate / r_rate:.2f}x |")
    print(f"| yourdfpy + trimesh, whole process (interpreter start, imports, loading) | 1 | {r_samples} | {w_secs:.2f} | {w_rate:.1f} | {w_rate / r_rate:.2f}x |")
    print(f"| khfarm generate (end to end, whole process) | 1 | {k_samples} | {k_secs:.2f} | {k_rate:.1f} | {k_rate / r_rate:.1f}x; {k_rate / l_rate:.1f}x the reference with loading; {k_rate / w_rate:.1f}x its whole process |")
    for name, secs in variants:
        rate = k_samples / secs
        print(f"| khfarm generate {name} (whole process) | 1 | {k_samples} | {secs:.2f} | {rate:.1f} | {rate / r_rate:.1f}x; {rate / l_rate:.1f}x the reference with loading; {rate / w_rate:.1f}x its whole process |")
    print(f"| khfarm poses + FK + interpenetration + sampling stages (--timings) | 1 | {k_samples} | {k_same:.2f} | {k_samples / k_same:.1f} | {k_samples / k_same / r_rate:.1f}x |")


def rounds(args, data):
    binaries = [args.khfarm] + args.baseline
    samples, _, good, _ = khfarm(args.khfarm, data, args.poses, args.points, 1)
    urdfs = [os.path.join(os.path.dirname(data), s) for s in good]
    rows = []
    for r in range(args.rounds):
        order = list(range(len(binaries))) if r % 2 == 0 else list(range(len(binaries)))[::-1]
        secs = {k: khfarm(binaries[k], data, args.poses, args.points, args.repeat)[1] for k in order}
        r_samples, alone, loading = reference(urdfs, args.poses, args.points)
        whole = reference_process(urdfs, args.poses, args.points, 1)
        assert r_samples == samples, (r_samples, samples)
        rows.append((secs, alone, loading, whole))
    cpu = platform.processor() or platform.machine()
    print(f"machine: {os.cpu_count()} cores, {cpu}; objects: {len(urdfs)} from {data}; {args.poses} poses, {args.points} points; "
          f"{samples} samples; {args.rounds} rounds, khfarm best of {args.repeat} in each, the reference once")
    print("| round | reference s: alone / with loading / whole process | " + " | ".join(f"{b}: s, vs with loading, vs whole process" for b in binaries) + " |")
    print("|---|---|" + "---|" * len(binaries))
    for r, (secs, alone, loading, whole) in enumerate(rows):
        cells = [f"{secs[k]:.3f}, {loading / secs[k]:.1f}x, {whole / secs[k]:.1f}x" for k in range(len(binaries))]
        print(f"| {r + 1} | {alone:.2f} / {loading:.2f} / {whole:.2f} | " + " | ".join(cells) + " |")
    cells = [f"{statistics.median([row[0][k] for row in rows]):.3f}, {statistics.median([row[2] / row[0][k] for row in rows]):.1f}x, {statistics.median([row[3] / row[0][k] for row in rows]):.1f}x"
             for k in range(len(binaries))]
    print("| median | " + " / ".join(f"{statistics.median([row[k] for row in rows]):.2f}" for k in (1, 2, 3)) + " | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
