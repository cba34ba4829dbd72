#!/usr/bin/env python3
"""`pbrl-data query` vs duckdb on the same Parquet store: each query run by both, interleaved,
3 times; medians, the ratio ours/duckdb, and whether both gave the same rows.

Our time is the whole command (process start, plan, scan, print JSON); duckdb's is an
in-process connect + query + fetch, with as many threads as polars uses (all cores).

A third column times py-polars (the tools venv's, in process) on the same SQL over the same
tables as `pbrl-data query` registers them (vectors cast to lists, reward to float64), to
tell our code from the polars version: py-polars' wheels are built from newer polars sources
than the newest `polars` crate on crates.io.
"""
import argparse
import json
import statistics
import subprocess
import sys
import time

import duckdb
import numpy as np
import polars as pl

QUERIES = [
    ("mean reward by source (join over transitions)",
     "SELECT e.source, AVG(t.reward) AS r FROM transitions t JOIN episodes e ON t.episode_id = e.episode_id GROUP BY e.source ORDER BY e.source"),
    ("mean reward by episode_id % 7 (transitions only)",
     "SELECT episode_id % 7 AS k, AVG(reward) AS r, COUNT(*) AS n FROM transitions GROUP BY k ORDER BY k"),
    ("range of observation dimension 1",
     "SELECT MIN(obs[1]) AS lo, MAX(obs[1]) AS hi FROM transitions"),
    ("success rate by source (episodes)",
     "SELECT source, AVG(CAST(success AS DOUBLE)) AS s, COUNT(*) AS n FROM episodes GROUP BY source ORDER BY source"),
]


def ours(binary, store, sql):
    t = time.perf_counter()
    out = subprocess.run([binary, "query", store, sql, "--json"], check=True, capture_output=True).stdout
    return time.perf_counter() - t, [list(r.values()) for r in json.loads(out)]


def theirs(store, sql):
    t = time.perf_counter()
    c = duckdb.connect()
    c.execute(f"CREATE VIEW episodes AS SELECT * FROM '{store}/episodes.parquet'")
    c.execute(f"CREATE VIEW transitions AS SELECT * FROM '{store}/transitions/*.parquet'")
    rows = [list(r) for r in c.execute(sql).fetchall()]
    c.close()
    return time.perf_counter() - t, rows


def pypolars(store, sql):
    t = time.perf_counter()
    ctx = pl.SQLContext()
    ctx.register("episodes", pl.scan_parquet(f"{store}/episodes.parquet"))
    vectors = [pl.col(c).cast(pl.List(pl.Float32)) for c in ("obs", "action", "next_obs")]
    ctx.register("transitions", pl.scan_parquet(f"{store}/transitions/*.parquet").with_columns(*vectors, pl.col("reward").cast(pl.Float64)))
    rows = [list(r) for r in ctx.execute(sql).collect(engine="streaming").rows()]
    return time.perf_counter() - t, rows


def same(a, b):
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            if isinstance(u, float) or isinstance(v, float):
                # a float32 result prints as its shortest f32 text from us, as f64 from duckdb
                if np.float32(u) != np.float32(v) and abs(float(u) - float(v)) > 1e-9 * max(1.0, abs(float(u)), abs(float(v))):
                    return False
            elif u != v:
                return False
    return True


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("store")
    ap.add_argument("--bin", default="target/release/pbrl-data")
    ap.add_argument("--reps", type=int, default=3)
    a = ap.parse_args()
    meta = json.load(open(f"{a.store}/manifest.json"))
    print(f"store {a.store}: {meta['transitions']} transitions, {meta['episodes']} episodes")
    results = []
    for name, sql in QUERIES:
        t_ours, t_duck, t_py = [], [], []
        for _ in range(a.reps):
            t, r1 = ours(a.bin, a.store, sql)
            t_ours.append(t)
            t, r2 = theirs(a.store, sql)
            t_duck.append(t)
            t, r3 = pypolars(a.store, sql)
            t_py.append(t)
        mo, md, mp = statistics.median(t_ours), statistics.median(t_duck), statistics.median(t_py)
        ok = same(r1, r2) and same(r3, r2)
        results.append(dict(query=name, ours_s=mo, duckdb_s=md, py_polars_s=mp, ratio=mo / md, same_rows=ok))
        print(f"{name:<50} ours {mo:6.3f} s  duckdb {md:6.3f} s  ratio {mo / md:5.2f}  "
              f"(py-polars {pl.__version__} {mp:6.3f} s)  {'same rows' if ok else 'ROWS DIFFER'}")
    print(json.dumps(results))
    sys.exit(0 if all(r["same_rows"] for r in results) else 1)


if __name__ == "__main__":
    main()
