#!/usr/bin/env python3
"""Kinematic structure of two object sets side by side, per category: parts per object,
the motion type of every moving part, tree depth. How issue 14 matches the procedural
catalog's structure to the real corpus.

    python3 scripts/structure_table.py --khfarm BIN catalog=FOLDER corpus=FOLDER [--categories A,B]

Each FOLDER is searched for object folders (a `mobility.urdf` beside a `meta.json`, the
PartNet-Mobility layout the catalog also writes to `urdf_cache/procedural/seed-S/`); every
object is read with `khfarm inspect --json`, so parts are what training sees (links joined by
fixed joints form one part, empty helper links fold away). Depth is the longest chain of
parts below the root (a door on a body: 1; a knob on that door: 2).
"""
import argparse
import collections
import json
import os
import subprocess
import sys

MOTIONS = ["rotating", "translating", "rotating_translating"]
JOINTS = ["revolute", "continuous", "prismatic"]


def object_folders(root):
    for dirpath, dirnames, filenames in os.walk(root):
        if "mobility.urdf" in filenames and "meta.json" in filenames:
            dirnames[:] = []
            yield dirpath
        dirnames.sort()


def inspect(khfarm, folder):
    out = subprocess.run([khfarm, "inspect", folder, "--json"], capture_output=True, text=True)
    if out.returncode != 0:
        print(f"skipped {folder}: {out.stderr.strip()}", file=sys.stderr)
        return None
    return json.loads(out.stdout)


def depth(parts):
    by_id = {p["id"]: p for p in parts}

    def up(p):
        d = 0
        while p["parent"] is not None:
            p = by_id[p["parent"]]
            d += 1
        return d

    return max(up(p) for p in parts)


def collect(khfarm, root):
    stats = collections.defaultdict(lambda: {"objects": 0, "parts": [], "depth": [], "motions": collections.Counter(),
                                             "joints": collections.Counter()})
    for folder in object_folders(root):
        obj = inspect(khfarm, folder)
        if obj is None:
            continue
        s = stats[obj["category"]]
        s["objects"] += 1
        s["parts"].append(len(obj["parts"]))
        s["depth"].append(depth(obj["parts"]))
        for p in obj["parts"]:
            if p["parent"] is not None:
                s["motions"][p["motion"]] += 1
        for j in obj["joints"]:
            if j["type"] != "fixed":
                s["joints"][j["type"]] += 1
    return stats


def mean(xs):
    return sum(xs) / len(xs) if xs else float("nan")


def row(name, category, s):
    moving = sum(s["motions"][m] for m in MOTIONS)
    shares = " / ".join(f"{100 * s['motions'][m] / moving:.0f}" if moving else "-" for m in MOTIONS)
    joints = sum(s["joints"].values())
    kinds = " / ".join(f"{100 * s['joints'][k] / joints:.0f}" if joints else "-" for k in JOINTS)
    return (f"| {name} | {category} | {s['objects']} | {mean(s['parts']):.1f} ({min(s['parts'])}-{max(s['parts'])}) "
            f"| {shares} | {kinds} | {mean(s['depth']):.2f} ({max(s['depth'])}) |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--khfarm", default="khfarm")
    ap.add_argument("--categories", default=None, help="comma-separated; default: every category of the first set")
    ap.add_argument("sets", nargs="+", help="NAME=FOLDER")
    args = ap.parse_args()
    sets = []
    for s in args.sets:
        name, _, folder = s.partition("=")
        if not folder:
            ap.error(f"'{s}' is not NAME=FOLDER")
        sets.append((name, collect(args.khfarm, folder)))
    categories = args.categories.split(",") if args.categories else sorted(sets[0][1])
    print("| set | category | objects | parts per object, mean (range) | moving parts: rotating / translating / both, % "
          "| joints: revolute / continuous / prismatic, % | tree depth, mean (max) |")
    print("|---|---|---|---|---|---|---|")
    for category in categories:
        for name, stats in sets:
            if category in stats:
                print(row(name, category, stats[category]))


if __name__ == "__main__":
    main()
