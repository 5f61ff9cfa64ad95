#!/usr/bin/env python3
"""An S3 client independent of khfarm (boto3), for the object-storage tests.

    python3 tests/oracle/s3.py mkbucket BUCKET
    python3 tests/oracle/s3.py download BUCKET PREFIX DIR    # every object under PREFIX/
    python3 tests/oracle/s3.py flip BUCKET KEY OFFSET        # flip one byte of an object

The endpoint and credentials come from the environment (AWS_ENDPOINT_URL, AWS_ACCESS_KEY_ID,
AWS_SECRET_ACCESS_KEY, AWS_DEFAULT_REGION), as for any boto3 program."""
import os
import sys

import boto3


def main():
    s3 = boto3.client("s3")
    cmd = sys.argv[1]
    if cmd == "mkbucket":
        s3.create_bucket(Bucket=sys.argv[2])
    elif cmd == "download":
        bucket, prefix, out = sys.argv[2], sys.argv[3].strip("/") + "/", sys.argv[4]
        n = 0
        for page in s3.get_paginator("list_objects_v2").paginate(Bucket=bucket, Prefix=prefix):
            for obj in page.get("Contents", []):
                rel = obj["Key"][len(prefix):]
                path = os.path.join(out, rel)
                os.makedirs(os.path.dirname(path), exist_ok=True)
                with open(path, "wb") as f:
                    f.write(s3.get_object(Bucket=bucket, Key=obj["Key"])["Body"].read())
                n += 1
        print(f"{n} objects")
    elif cmd == "flip":
        bucket, key, offset = sys.argv[2], sys.argv[3], int(sys.argv[4])
        data = bytearray(s3.get_object(Bucket=bucket, Key=key)["Body"].read())
        data[offset] ^= 0xFF
        s3.put_object(Bucket=bucket, Key=key, Body=bytes(data))
    else:
        sys.exit(f"unknown command {cmd}")


if __name__ == "__main__":
    main()
