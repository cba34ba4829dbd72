#!/usr/bin/env python3
"""Benchmark: LiRE pickle -> Parquet store, pbrl-data against a plain Python baseline.

    tools/.venv/bin/python tools/bench_convert.py [--transitions 1000000] [--repeat 3]

Builds a LiRE-shaped replay buffer (obs 39, action 4, float32, 500-step episodes, dones at
episode ends) as a protocol-4 pickle, then converts it, in the same run and alternating:
  * pbrl:     target/release/pbrl-data convert BUF.pkl -o OUT --force
  * pbrl MCAP: the same into OUT.mcap (goal: within 1.5x of the Parquet time)
  * baseline: pickle.load + numpy episode ids/steps + pyarrow writing the same columns
              (FixedSizeList obs/action/next_obs, zstd level 1, one row group per 8192 rows)
Each run is a fresh process; wall time and peak RSS (from wait4's rusage) are the median
over --repeat runs. Prints both and the ratios (goal: pbrl >= 3x faster, <= baseline RSS).
"""
import argparse
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

BASELINE = r'''
import pickle, sys, numpy as np, pyarrow as pa, pyarrow.parquet as pq
src, out = sys.argv[1], sys.argv[2]
with open(src, "rb") as f:
    d = pickle.load(f)
obs, act, nxt = d["observations"], d["actions"], d["next_observations"]
rew = d["rewards"].reshape(-1).astype(np.float32)
dones = d["dones"].reshape(-1) != 0
n = len(rew)
ends = np.flatnonzero(dones)
if len(ends) == 0 or ends[-1] != n - 1:
    ends = np.r_[ends, n - 1]
lengths = np.diff(np.r_[-1, ends])
episode_id = np.repeat(np.arange(len(lengths), dtype=np.uint64), lengths)
step = (np.arange(n) - np.repeat(np.r_[0, ends[:-1] + 1], lengths)).astype(np.uint32)
term = np.zeros(n, bool)
trunc = dones.copy()
def fsl(a):
    return pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1), pa.float32()), a.shape[1])
table = pa.table({
    "episode_id": episode_id, "step": step, "obs": fsl(obs), "action": fsl(act), "reward": rew,
    "next_obs": fsl(nxt), "terminated": term, "truncated": trunc,
    "success": pa.nulls(n, pa.bool_()),
})
pq.write_table(table, out, compression="zstd", compression_level=1, row_group_size=8192, use_dictionary=False)
'''


def make_buffer(path, n, seed=0):
    rng = np.random.default_rng(seed)
    T = 500
    eps = n // T
    walk = np.cumsum(rng.normal(0, 0.01, size=(eps, T + 1, 39)).astype(np.float32), axis=1)
    obs = walk[:, :-1].reshape(-1, 39)
    nxt = walk[:, 1:].reshape(-1, 39)
    dones = np.zeros(eps * T, np.float32)
    dones[T - 1 :: T] = 1.0
    d = dict(
        observations=obs,
        actions=rng.uniform(-1, 1, size=(eps * T, 4)).astype(np.float32),
        next_observations=nxt,
        rewards=rng.uniform(0, 10, size=eps * T).astype(np.float32),
        dones=dones,
    )
    with open(path, "wb") as f:
        pickle.dump(d, f, protocol=4)


def timed(cmd, env=None):
    t = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    err = p.stderr.read().decode()
    if status != 0:
        raise SystemExit(f"{cmd[0]} failed: {err}")
    return wall, ru.ru_maxrss * 1024


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--transitions", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--make", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.make:
        make_buffer(args.make, args.transitions)
        return
    binary = ROOT / "target" / "release" / "pbrl-data"
    if not binary.exists():
        raise SystemExit("build first: cargo build --release")
    with tempfile.TemporaryDirectory(prefix="pbrl-bench-") as tmp:
        tmp = Path(tmp)
        buf = tmp / "buffer.pkl"
        # In a child process: the benchmark process itself must stay small, since a child's
        # peak RSS as wait4 reports it starts from its parent's at fork.
        subprocess.run([sys.executable, __file__, "--make", str(buf), "--transitions", str(args.transitions)], check=True)
        size = buf.stat().st_size
        base_script = tmp / "baseline.py"
        base_script.write_text(BASELINE)
        ours, mcap, base = [], [], []
        for _ in range(args.repeat):
            # Drop the page cache's advantage for neither: all read the same warm file.
            ours.append(timed([str(binary), "-q", "convert", str(buf), "-o", str(tmp / "out"), "--force"]))
            base.append(timed([sys.executable, str(base_script), str(buf), str(tmp / "baseline.parquet")]))
            mcap.append(timed([str(binary), "-q", "convert", str(buf), "-o", str(tmp / "out.mcap"), "--force"]))
        ow, orss = statistics.median(w for w, _ in ours), statistics.median(r for _, r in ours)
        mw, mrss = statistics.median(w for w, _ in mcap), statistics.median(r for _, r in mcap)
        bw, brss = statistics.median(w for w, _ in base), statistics.median(r for _, r in base)
    mib = 1 << 20
    print(f"input: {args.transitions} transitions, pickle {size / mib:.0f} MiB, {args.repeat} runs each (median)")
    print(f"pbrl-data convert : {ow:7.3f} s  peak RSS {orss / mib:7.1f} MiB")
    print(f"pbrl-data to MCAP : {mw:7.3f} s  peak RSS {mrss / mib:7.1f} MiB")
    print(f"python baseline   : {bw:7.3f} s  peak RSS {brss / mib:7.1f} MiB")
    print(f"speed-up {bw / ow:.2f}x (goal >= 3x), memory ratio pbrl/baseline {orss / brss:.2f} (goal <= 1)")
    print(f"MCAP time / Parquet time {mw / ow:.2f} (goal <= 1.5)")


if __name__ == "__main__":
    main()
