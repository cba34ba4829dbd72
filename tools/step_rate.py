#!/usr/bin/env python3
"""Steps/s of each logged interval of a run, from its metrics.jsonl.

`steps_per_second` in metrics.jsonl is cumulative since the training process started
((step + 1 - first) / elapsed, evaluations included), so a run that slows down shows it late
and blurred. This recovers each interval's own rate: elapsed_i = (step_i + 1 - first) / sps_i,
rate_i = (step_i - step_{i-1}) / (elapsed_i - elapsed_{i-1}). It assumes one training process
from step 1 (or from `--first`, the step a resumed process started at).

    python3 tools/step_rate.py RUN_DIR [RUN_DIR...] [--every 5000] [--first STEP]
"""
import argparse
import json
import os
import sys


def intervals(path, first=1):
    rows = []
    with open(path) as f:
        for line in f:
            try:
                v = json.loads(line)
            except json.JSONDecodeError:
                continue
            if v.get("steps_per_second") and v["step"] >= first:
                rows.append((v["step"], v["steps_per_second"]))
    out, prev = [], (first - 1, 0.0)
    for step, sps in rows:
        elapsed = (step + 1 - first) / sps
        if step > prev[0]:
            out.append((prev[0], step, (step - prev[0]) / max(elapsed - prev[1], 1e-9)))
        prev = (step, elapsed)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--every", type=int, default=5000, help="merge intervals into blocks of this many steps")
    ap.add_argument("--first", type=int, default=1, help="the first step of the process that wrote the lines")
    a = ap.parse_args()
    for run in a.runs:
        path = os.path.join(run, "metrics.jsonl")
        if not os.path.exists(path):
            print(f"error: {path}: no such file", file=sys.stderr)
            sys.exit(1)
        blocks = {}
        for lo, hi, rate in intervals(path, a.first):
            b = (hi - 1) // a.every
            n, t = blocks.get(b, (0, 0.0))
            blocks[b] = (n + hi - lo, t + (hi - lo) / rate)
        cells = " ".join(f"{n / t:5.1f}" for _, (n, t) in sorted(blocks.items()))
        print(f"{os.path.basename(os.path.normpath(run))}: steps/s per {a.every} steps: {cells}")


if __name__ == "__main__":
    main()
