#!/usr/bin/env python3
"""Runs a command and prints its peak resident set size in KiB (getrusage of the child).

usage: peak_rss.py CMD [ARG...]   exits with the command's status
"""
import resource
import subprocess
import sys

run = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
if run.returncode != 0:
    sys.stderr.write(run.stderr)
sys.exit(run.returncode)
