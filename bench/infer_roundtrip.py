#!/usr/bin/env python3
"""Round trip: stored scans -> `khfarm infer` -> URDF -> compared with the original object.

usage: infer_roundtrip.py --khfarm BIN --data DIR [--data DIR ...] [--run RUN_DIR | --joint-run RUN_DIR]
                          [--joints auto|rules|learned] [--split test|train] [--poses K] [--simulate]

For every object of the split (its first K poses), runs `khfarm infer --data DIR --sample
OBJECT:POSE` with the sample's true structure (`--truth-structure`, the default: the joint
estimator and the URDF alone; with --joint-run, the true structure with that run's learned joint
head, `--truth-structure --run RUN_DIR`) or, with --run, the trained networks; `--joints` is passed
on; with --simulate also the rapier3d check. For each joint of the true structure it reads prediction.json and reports:
type right, axis error (degrees, sign-free), pivot distance of rotating joints (m), and whether
the joint *sweeps the same part positions* as the original: the child's mesh vertices moved by
the estimated joint and by the true one over the true joint's whole range (from the observed
value to each limit, 9 steps; the estimate moved the same way along its own axis) stay within
2 cm of each other. Prints a table per category (and overall) and the commands' wall time.
With --run the networks' parts are not matched to true parts here (use `khfarm eval` for that);
only the simulation pass rate and the timing are reported.
"""
import argparse
import collections
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

SWEEP_M = 0.02


def rotation(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def moved(points, kind, axis, pivot, delta):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    if kind == "prismatic":
        return points + delta * axis
    return (rotation(axis, delta) @ (points - pivot).T).T + pivot


def obj_vertices(path):
    return np.array([[float(x) for x in l.split()[1:4]] for l in open(path) if l.startswith("v ")])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--khfarm", required=True)
    ap.add_argument("--data", action="append", required=True)
    ap.add_argument("--run")
    ap.add_argument("--joint-run")
    ap.add_argument("--joints", default="auto")
    ap.add_argument("--split", default="test")
    ap.add_argument("--poses", type=int, default=1)
    ap.add_argument("--simulate", action="store_true")
    args = ap.parse_args()
    rows = collections.defaultdict(lambda: collections.Counter())
    axis_err = collections.defaultdict(list)
    pivot_err = collections.defaultdict(list)
    wall = 0.0
    runs = 0
    for data in args.data:
        manifest = json.load(open(os.path.join(data, "manifest.json")))
        for obj in manifest["objects"]:
            if obj["split"] != args.split:
                continue
            for pose in range(min(args.poses, obj["samples"])):
                with tempfile.TemporaryDirectory() as out:
                    cmd = [args.khfarm, "infer", "--data", data, "--sample", f"{obj['id']}:{pose}", "--out", out]
                    if args.run:
                        cmd += ["--run", args.run]
                    else:
                        cmd += ["--truth-structure"] + (["--run", args.joint_run] if args.joint_run else [])
                    cmd += ["--joints", args.joints]
                    if args.simulate:
                        cmd.append("--simulate")
                    t = time.time()
                    r = subprocess.run(cmd, capture_output=True, text=True)
                    wall += time.time() - t
                    runs += 1
                    cat = obj["category"]
                    if not os.path.exists(os.path.join(out, "prediction.json")):
                        rows[cat]["failed_runs"] += 1
                        print(f"{obj['id']}:{pose}: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}", file=sys.stderr)
                        continue
                    p = json.load(open(os.path.join(out, "prediction.json")))
                    sim = (p.get("simulation") or {}).get("joints") or []
                    for key in (cat, "Overall"):
                        rows[key]["sim_joints"] += len(sim)
                        rows[key]["sim_passed"] += sum(1 for s in sim if s["passed"])
                    if args.run:
                        continue
                    est = {j["child"]: j["estimate"] for j in p["prediction"]["joints"] if j["estimate"]}
                    for t in p["truth"] or []:
                        e = est[t["child"]]
                        mesh = os.path.join(out, "meshes", f"part_{t['child']}.obj")
                        pts = obj_vertices(mesh) + np.asarray(e["pivot_m"]) if os.path.exists(mesh) else None
                        true_kind = "prismatic" if "prismatic" in t["joint_type"] and "+" not in t["joint_type"] else "revolute"
                        est_kind = "prismatic" if e["kind"] == "prismatic" else "revolute"
                        same = 0
                        if pts is not None and len(pts):
                            # The true joint's range from the observed value, and the estimate moved
                            # the same physical way (its axis signed like the true one).
                            value = t["value"]
                            lo, hi = t["limits"] or (None, None)
                            if "continuous" in t["joint_type"] or lo is None or not np.isfinite(hi - lo):
                                lo, hi = value - np.pi / 2, value + np.pi / 2
                            sign = 1.0 if np.dot(e["axis"], t["axis"]) >= 0 else -1.0
                            worst = 0.0
                            for delta in np.linspace(lo - value, hi - value, 9):
                                a = moved(pts, true_kind, t["axis"], np.asarray(t["origin"]), delta)
                                b = moved(pts, est_kind, e["axis"], np.asarray(e["pivot_m"]), sign * delta)
                                worst = max(worst, float(np.linalg.norm(a - b, axis=1).max()))
                            same = int(worst <= SWEEP_M)
                        for key in (cat, "Overall"):
                            rows[key]["joints"] += 1
                            rows[key]["type_right"] += int(t["type_right"])
                            rows[key]["sweeps_same"] += same
                            axis_err[key].append(t["axis_error_deg"])
                            if t["pivot_distance_m"] is not None and true_kind != "prismatic":
                                pivot_err[key].append(t["pivot_distance_m"])
    keys = sorted(k for k in rows if k != "Overall") + ["Overall"]
    print(f"{'category':<18} {'joints':>6} {'type %':>7} {'axis med °':>10} {'pivot med cm':>12} {'sweep<=2cm %':>12} {'sim pass':>9}")
    for k in keys:
        r = rows[k]
        n = max(r["joints"], 1)
        med = lambda v: float(np.median(v)) if v else float("nan")
        sim = f"{r['sim_passed']}/{r['sim_joints']}" if r["sim_joints"] else "-"
        print(f"{k:<18} {r['joints']:>6} {100 * r['type_right'] / n:>7.1f} {med(axis_err[k]):>10.2f} {100 * med(pivot_err[k]):>12.2f} {100 * r['sweeps_same'] / n:>12.1f} {sim:>9}")
    print(f"\n{runs} infer runs, {wall:.1f} s wall ({wall / max(runs, 1):.2f} s each, process start included)")


if __name__ == "__main__":
    main()
