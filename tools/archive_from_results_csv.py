"""Rebuild an experiment archive (DIR/runs/RUN/result.json) from a committed report.

Before `pbrl experiment --archive` existed, a grid's run directories lived only on the
machine that ran them; what survived a fresh machine was the committed report: results.csv
(one row per run) and curves.csv (every evaluation). Those two hold every field of a run's
result.json, so the archive can be rebuilt from them exactly; metrics.jsonl and config.json
are gone for those runs, and each rebuilt result.json says so in `restored_from`.

    python tools/archive_from_results_csv.py docs/results/metaworld-medium-expert-50k \\
        --rename pvo=pvo-beta10 --rename pvo-beta3=pvo --source "commit 65891aa"

--rename OLD=NEW gives a run the algorithm name the plan uses now (PVO's default beta became
3, so the grid's old `pvo` cells are `pvo-beta10` and its `pvo-beta3` cells are `pvo`).
Runs already in the archive are left as they are.
"""
import argparse
import csv
import json
import os
import sys


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dir", help="report directory with results.csv and curves.csv; runs/ is written under it")
    ap.add_argument("--rename", action="append", default=[], metavar="OLD=NEW")
    ap.add_argument("--source", required=True, help="where the report came from (recorded in each result)")
    a = ap.parse_args()
    rename = {}
    for r in a.rename:
        old, sep, new = r.partition("=")
        if not sep or not old or not new:
            sys.exit(f"--rename {r}: expected OLD=NEW")
        rename[old] = new
    results_path, curves_path = os.path.join(a.dir, "results.csv"), os.path.join(a.dir, "curves.csv")
    for p in (results_path, curves_path):
        if not os.path.isfile(p):
            sys.exit(f"{p}: no such file")
    curves = {}
    with open(curves_path, newline="") as f:
        for row in csv.DictReader(f):
            key = (row["dataset"], row["labels"], row["algorithm"], row["seed"])
            curves.setdefault(key, []).append({"step": int(row["step"]), "success": float(row["eval_success"]), "episode_return": float(row["eval_return"])})
    written = 0
    with open(results_path, newline="") as f:
        for row in csv.DictReader(f):
            key = (row["dataset"], row["labels"], row["algorithm"], row["seed"])
            curve = sorted(curves.get(key, []), key=lambda p: p["step"])
            if not curve:
                sys.exit(f"{curves_path}: no evaluations of {key}")
            # (curves.csv was written by another program from metrics.jsonl: last-digit
            # differences in the returns are formatting, not another evaluation)
            if curve[-1]["success"] != float(row["final_success"]) or abs(curve[-1]["episode_return"] - float(row["final_return"])) > 1e-9 * abs(float(row["final_return"])):
                sys.exit(f"{curves_path}: the last evaluation of {key} is not results.csv's final one")
            alg = rename.get(row["algorithm"], row["algorithm"])
            name = f"{row['dataset']}-L{row['labels']}-{alg}-s{row['seed']}"
            out = os.path.join(a.dir, "runs", name)
            if os.path.exists(os.path.join(out, "result.json")):
                continue
            acc = row["reward_heldout_accuracy"]
            result = {
                "dataset": row["dataset"],
                "env": row["env"],
                "labels": int(row["labels"]),
                "algorithm": alg,
                "seed": int(row["seed"]),
                "steps": int(row["steps"]),
                "final_success": float(row["final_success"]),
                "best_success": float(row["best_success"]),
                "final_return": float(row["final_return"]),
                "best_return": float(row["best_return"]),
                "reward_heldout_accuracy": float(acc) if acc else None,
                "wall_seconds": float(row["wall_seconds"]),
                "resumed": row["resumed"] == "true",
                "curve": curve,
                "restored_from": f"{results_path} and {curves_path} ({a.source}; algorithm '{row['algorithm']}' then); metrics.jsonl and config.json not kept",
            }
            os.makedirs(out, exist_ok=True)
            tmp = os.path.join(out, "result.json.tmp")
            with open(tmp, "w") as g:
                json.dump(result, g, indent=2)
            os.replace(tmp, os.path.join(out, "result.json"))
            written += 1
    print(f"wrote {written} runs under {os.path.join(a.dir, 'runs')}")


if __name__ == "__main__":
    main()
