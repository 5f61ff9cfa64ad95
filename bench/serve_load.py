#!/usr/bin/env python3
"""Load on `khfarm serve`: N concurrent readers following J queued jobs while they generate.

usage: serve_load.py --khfarm BIN [--readers 32] [--jobs 4] [--seconds 60] [--workers 1]
                     [--objects 12] [--poses 4] [--points 3000]

Starts `khfarm serve` on 127.0.0.1 (a free port) over a fresh data folder, submits J catalog
jobs at once (J-1 of them wait in the queue while the first runs), and starts R reader threads,
reader r following job r mod J: each polls the job's live manifest and fetches every shard it
lists, once, checking its sha256. Readers stop when their job is done or after --seconds.
Meanwhile the service's resident memory (VmRSS of the server process, not of its generate
children) is sampled every 0.2 s.

Prints one table: requests and latency percentiles per request kind (manifest polls, shard
fetches), samples and bytes delivered per second, and the server's peak RSS at the start, the
middle and the end (flat memory: the end no higher than the middle by more than a few MiB).
Uses the Python standard library only.
"""
import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request


def get(addr, target):
    t0 = time.perf_counter()
    with urllib.request.urlopen(f"http://{addr}{target}", timeout=60) as r:
        body = r.read()
    return body, time.perf_counter() - t0


def rss_mib(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def percentile(values, q):
    if not values:
        return float("nan")
    v = sorted(values)
    return v[min(len(v) - 1, int(round(q / 100 * (len(v) - 1))))]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--khfarm", required=True)
    ap.add_argument("--readers", type=int, default=32)
    ap.add_argument("--jobs", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=60)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--objects", type=int, default=12)
    ap.add_argument("--poses", type=int, default=4)
    ap.add_argument("--points", type=int, default=3000)
    args = ap.parse_args()

    tmp = tempfile.mkdtemp(prefix="khfarm-serve-load-")
    server = subprocess.Popen(
        [args.khfarm, "serve", "--data-dir", os.path.join(tmp, "service"), "--listen", "127.0.0.1:0",
         "--workers", str(args.workers)],
        stdout=subprocess.PIPE, stderr=open(os.path.join(tmp, "serve.log"), "w"), text=True)
    try:
        addr = server.stdout.readline().strip().removeprefix("listening on ")
        ids = []
        for j in range(args.jobs):
            spec = (f"name = \"load-{j}\"\nobjects = {args.objects}\nposes = {args.poses}\n"
                    f"points = {args.points}\nshard_samples = 8\nseed = {j}\n").encode()
            req = urllib.request.Request(f"http://{addr}/jobs", data=spec, method="POST",
                                         headers={"Content-Type": "application/toml"})
            with urllib.request.urlopen(req, timeout=60) as r:
                ids.append(json.loads(r.read())["id"])

        lock = threading.Lock()
        latency = {"manifest": [], "shard": []}
        delivered = {"samples": 0, "bytes": 0, "bad": 0}
        deadline = time.monotonic() + args.seconds
        rss = []
        stop = threading.Event()

        def sample_rss():
            while not stop.is_set():
                rss.append((time.monotonic(), rss_mib(server.pid)))
                time.sleep(0.2)

        def reader(job):
            seen = set()
            while time.monotonic() < deadline:
                body, dt = get(addr, f"/jobs/{job}/manifest.json")
                doc = json.loads(body)
                with lock:
                    latency["manifest"].append(dt)
                for s in doc["shards"]:
                    if s["path"] in seen:
                        continue
                    data, dt = get(addr, f"/jobs/{job}/files/{s['path']}")
                    ok = hashlib.sha256(data).hexdigest() == s["sha256"]
                    seen.add(s["path"])
                    with lock:
                        latency["shard"].append(dt)
                        delivered["samples"] += s["samples"]
                        delivered["bytes"] += len(data)
                        delivered["bad"] += not ok
                if "live" not in doc:
                    return
                time.sleep(0.05)

        monitor = threading.Thread(target=sample_rss)
        monitor.start()
        t0 = time.monotonic()
        threads = [threading.Thread(target=reader, args=(ids[r % len(ids)],)) for r in range(args.readers)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        wall = time.monotonic() - t0
        stop.set()
        monitor.join()
        with urllib.request.urlopen(f"http://{addr}/jobs", timeout=60) as r:
            states = [j["state"] for j in json.loads(r.read())["jobs"]]
    finally:
        server.terminate()
        server.wait(timeout=30)

    third = len(rss) // 3 or 1
    peak = lambda part: max((m for _, m in part), default=float("nan"))
    print(f"khfarm serve under load: {args.readers} readers, {args.jobs} jobs "
          f"({args.objects} objects x {args.poses} poses x {args.points} points each), "
          f"--workers {args.workers}, {wall:.1f} s; jobs ended {states}")
    print()
    print("| requests | count | p50 ms | p90 ms | p99 ms | max ms |")
    print("|---|---:|---:|---:|---:|---:|")
    for kind, values in latency.items():
        ms = [v * 1e3 for v in values]
        print(f"| {kind} | {len(ms)} | {percentile(ms, 50):.2f} | {percentile(ms, 90):.2f} | "
              f"{percentile(ms, 99):.2f} | {max(ms, default=float('nan')):.2f} |")
    print()
    print("| delivered | samples/s | MiB/s | sha256 mismatches |")
    print("|---|---:|---:|---:|")
    print(f"| to all readers | {delivered['samples'] / wall:.1f} | "
          f"{delivered['bytes'] / wall / 2**20:.2f} | {delivered['bad']} |")
    print()
    print("| server RSS, MiB | first third peak | middle third peak | last third peak |")
    print("|---|---:|---:|---:|")
    print(f"| khfarm serve | {peak(rss[:third]):.1f} | {peak(rss[third:2 * third]):.1f} | "
          f"{peak(rss[2 * third:]):.1f} |")
    if delivered["bad"]:
        sys.exit(1)


if __name__ == "__main__":
    main()
