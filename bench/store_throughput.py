#!/usr/bin/env python3
"""Object-storage throughput: one job generated into a folder and into an S3 bucket served on
loopback by PyPI moto (server mode), then the finished folder uploaded alone (`khfarm merge
s3://... FOLDER`, khfarm's upload path without the sampling) against copying the same bytes
to disk. The bucket's objects are compared byte for byte with the folder.

usage: bench/store_throughput.py [--input ../shared/data/partnet-mobility-corpus] [--poses 6]
                                 [--points 4096] [--threads 2] [--khfarm target/release/khfarm]

Needs `pip install "moto[server]"` (boto3 comes with it). Prints a table. moto is a Python
server: its rate bounds the upload rows, so they say what khfarm costs against a slow store,
not what S3 would take.
"""
import argparse
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time

import boto3


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def tree_files(root):
    out = {}
    for dirpath, _, files in os.walk(root):
        for name in files:
            path = os.path.join(dirpath, name)
            rel = os.path.relpath(path, root)
            if not rel.startswith("."):
                out[rel] = open(path, "rb").read()
    return out


def bucket_files(s3, bucket, prefix):
    out = {}
    for page in s3.get_paginator("list_objects_v2").paginate(Bucket=bucket, Prefix=prefix + "/"):
        for obj in page.get("Contents", []):
            out[obj["Key"][len(prefix) + 1:]] = s3.get_object(Bucket=bucket, Key=obj["Key"])["Body"].read()
    return out


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser()
    ap.add_argument("--input", default=os.path.join(here, "../../shared/data/partnet-mobility-corpus"))
    ap.add_argument("--poses", type=int, default=6)
    ap.add_argument("--points", type=int, default=4096)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--khfarm", default=os.path.join(here, "../target/release/khfarm"))
    args = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="khfarm-store-bench-")
    port = free_port()
    endpoint = f"http://127.0.0.1:{port}"
    env = dict(os.environ, AWS_ENDPOINT=endpoint, AWS_ENDPOINT_URL=endpoint, AWS_ALLOW_HTTP="true",
               AWS_ACCESS_KEY_ID="bench", AWS_SECRET_ACCESS_KEY="bench", AWS_REGION="us-east-1",
               AWS_DEFAULT_REGION="us-east-1", KHFARM_CACHE=os.path.join(tmp, "cache"))
    moto = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    try:
        for _ in range(300):
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.1).close()
                break
            except OSError:
                time.sleep(0.1)
        os.environ.update({k: env[k] for k in ("AWS_ENDPOINT_URL", "AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY", "AWS_DEFAULT_REGION")})
        s3 = boto3.client("s3")
        s3.create_bucket(Bucket="bench")
        job = ["--input", args.input, "--poses", str(args.poses), "--points", str(args.points),
               "--threads", str(args.threads)]

        def timed(cmd):
            start = time.perf_counter()
            r = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            if r.returncode not in (0, 3):
                sys.exit(f"{' '.join(cmd)} failed:\n{r.stderr}")
            return time.perf_counter() - start

        folder = os.path.join(tmp, "folder")
        timed([args.khfarm, "generate", "--out", os.path.join(tmp, "warm-up"), *job])  # meshes into the page cache
        t_folder = timed([args.khfarm, "generate", "--out", folder, *job])
        t_bucket = timed([args.khfarm, "generate", "--out", "s3://bench/generated", *job])
        t_upload = timed([args.khfarm, "merge", "s3://bench/uploaded", folder])
        start = time.perf_counter()
        shutil.copytree(folder, os.path.join(tmp, "copy"))
        os.sync()
        t_copy = time.perf_counter() - start

        local = tree_files(folder)
        mb = sum(len(b) for b in local.values()) / 1e6
        for prefix in ("generated", "uploaded"):
            got = bucket_files(s3, "bench", prefix)
            same = sorted(got) == sorted(local) and all(got[k] == local[k] for k in local)
            print(f"s3://bench/{prefix}: {len(got)} objects, {'byte-identical to' if same else 'DIFFERENT from'} the folder")
        print()
        print(f"{args.poses} poses x {args.points} points, {args.threads} threads, {mb:.1f} MB of files")
        print("| run | wall s | MB/s | vs folder |")
        print("|---|---|---|---|")
        print(f"| generate -> folder | {t_folder:.1f} | {mb / t_folder:.1f} | 1.00x |")
        print(f"| generate -> s3:// (moto, loopback) | {t_bucket:.1f} | {mb / t_bucket:.1f} | {t_bucket / t_folder:.2f}x |")
        print(f"| upload alone (merge s3:// FOLDER) | {t_upload:.1f} | {mb / t_upload:.1f} | |")
        print(f"| copy the same files to disk | {t_copy:.2f} | {mb / t_copy:.1f} | |")
    finally:
        moto.kill()
        moto.wait()
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
