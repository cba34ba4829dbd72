#!/usr/bin/env python3
"""The value alignment ablation's table (docs/results/va-ablation.md), computed from the run
directories themselves with numpy/scipy, independently of `pbrl experiment`'s report.

    tools/.venv/bin/python tools/va_ablation_table.py STEP RUNS_DIR... [--csv OUT.csv]

For every run directory `DATASET-L{labels}-{algorithm}-s{seed}` under the RUNS_DIRs (the
`runs/` folders of one or more experiments on the same datasets, labels and reward models), it
takes the evaluation logged at STEP in metrics.jsonl (a longer run's evaluation at STEP is a
shorter run's final one: the runs are deterministic), and prints per dataset mean ± std (ddof 0)
over seeds and, over all datasets, the interquartile mean with a 95 % stratified-bootstrap
interval (Agarwal et al. 2021: each dataset's seeds resampled with replacement, 2000 times).

    --curves CURVES.csv  also a runner report's curves.csv (every evaluation of every run; what
                         survives of runs whose directories are gone): its row at STEP
    --rows RESULTS.csv   also a runner's results.csv: a row counts when its `steps` is STEP,
                         with its final_success
    --datasets A,B       only these datasets
    --drop-rows A,B      ignore these algorithms' rows in the --rows files
    --skip-runs A,B      ignore these algorithms' run directories (their cells then come from
                         --curves/--rows: e.g. a variant rerun on other reward models)
    --only A,B           only these algorithms' rows
    --svg OUT.svg        a plot like the paper's Fig. 3 left: each algorithm's IQM over the
                         datasets with its 95 % interval, the seeds' scores as dots
Also prints, per agent family, the value alignment variant minus its TD counterpart on each
dataset and seed where both ran (the same data, labels and reward model: a paired difference).
A run directory wins over a curves row of the same cell, and that over a results row.
"""
import csv
import argparse
import json
import re
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy.stats import trim_mean

NAME = re.compile(r"^(?P<dataset>.+)-L(?P<labels>\d+)-(?P<algorithm>.+)-s(?P<seed>\d+)$")
# va-ablation.toml's algorithms: its PVO is IQL's β 10 with Q by the value alignment loss
FAMILIES = [("IQL", "iql", "pvo-beta10"), ("XQL", "xql", "xql-va"), ("TD3+BC", "td3bc", "td3bc-va"), ("APPO", "appo", "pac"),
            # appendix F.1, Table F.1: the expectation over a learned model against the dataset's next state
            ("PVO β 10, model − samples", "pvo-beta10", "pvo-beta10-model")]
ORDER = ["iql", "pvo-beta10", "xql", "xql-va", "td3bc", "td3bc-va", "appo", "pac", "pvo-beta10-model"]
SHOW = {"iql": "IQL", "pvo-beta10": "PVO β 10 (IQL+VA)", "xql": "XQL", "xql-va": "XQL+VA", "td3bc": "TD3+BC", "td3bc-va": "TD3+BC+VA", "appo": "APPO", "pac": "PAC (APPO+VA)", "pvo-beta10-model": "PVO β 10 + transition model"}


def score_at(run: Path, step: int):
    for line in (run / "metrics.jsonl").read_text().splitlines():
        v = json.loads(line)
        if v.get("step") == step and "eval_success" in v:
            return 100.0 * v["eval_success"]
    return None


def iqm_ci(tasks, reps=2000, seed=0):
    rng = np.random.default_rng(seed)
    point = trim_mean(np.concatenate(tasks), 0.25)
    boot = [trim_mean(np.concatenate([rng.choice(t, len(t)) for t in tasks]), 0.25) for _ in range(reps)]
    return point, np.percentile(boot, 2.5), np.percentile(boot, 97.5)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("step", type=int, help="the gradient step whose evaluation is each run's score (e.g. 30000)")
    ap.add_argument("runs", nargs="+", type=Path, help="runs/ folders holding DATASET-L{labels}-{algorithm}-s{seed} run directories")
    ap.add_argument("--csv", type=Path, help="write the table's rows (algorithm, dataset, seed, score) here")
    ap.add_argument("--curves", type=Path, action="append", default=[], help="a curves.csv of runs whose directories are gone")
    ap.add_argument("--rows", type=Path, action="append", default=[], help="a results.csv of runs whose directories are gone")
    ap.add_argument("--datasets", help="only these datasets (comma-separated)")
    ap.add_argument("--drop-rows", default="", help="ignore these algorithms' rows in the --rows files (e.g. runs made before a change)")
    ap.add_argument("--skip-runs", default="", help="ignore these algorithms' run directories")
    ap.add_argument("--only", help="only these algorithms (comma-separated)")
    ap.add_argument("--svg", type=Path, help="write the IQM plot here")
    ap.add_argument("--all", action="store_true", help="also the runs of other algorithms (e.g. the stability plan's variants)")
    a = ap.parse_args()
    scores = defaultdict(dict)  # (algorithm, dataset) -> {seed: score}
    # later sources win: results rows, then curves rows, then run directories
    drop = set(a.drop_rows.split(","))
    skip_runs = set(a.skip_runs.split(","))
    for files, step_col, value_col, skip in [(a.rows, "steps", "final_success", drop), (a.curves, "step", "eval_success", set())]:
        for f in files:
            with open(f, newline="") as fh:
                for r in csv.DictReader(fh):
                    if int(r[step_col]) == a.step and r[value_col] != "" and r["algorithm"] not in skip:
                        scores[(r["algorithm"], r["dataset"])][int(r["seed"])] = 100.0 * float(r[value_col])
    for d in a.runs:
        for run in sorted(d.iterdir()):
            m = NAME.match(run.name)
            if not m or m["algorithm"] in skip_runs or not (run / "metrics.jsonl").exists():
                continue
            s = score_at(run, a.step)
            if s is not None:
                scores[(m["algorithm"], m["dataset"])][int(m["seed"])] = s
    keep = set(a.datasets.split(",")) if a.datasets else None
    datasets = sorted({k[1] for k in scores if keep is None or k[1] in keep})
    algorithms = [x for x in ORDER if any((x, d) in scores for d in datasets)] + (sorted({k[0] for k in scores} - set(ORDER)) if a.all else [])
    if a.only:
        algorithms = [x for x in algorithms if x in a.only.split(",")]
    print(f"| Algorithm | " + " | ".join(datasets) + " | IQM over datasets [95 % CI] |")
    print("|---|" + "---|" * (len(datasets) + 1))
    rows, bars = [], []
    for alg in algorithms:
        cells, tasks = [], []
        for d in datasets:
            xs = np.array([v for _, v in sorted(scores.get((alg, d), {}).items())])
            if len(xs) == 0:
                cells.append("–")
                continue
            cells.append(f"{xs.mean():.1f} ± {xs.std():.1f} (n={len(xs)})")
            tasks.append(xs)
            rows.extend((alg, d, seed, v) for seed, v in sorted(scores[(alg, d)].items()))
        agg = "–"
        if len(tasks) == len(datasets):
            p, lo, hi = iqm_ci(tasks)
            agg = f"{p:.1f} [{lo:.1f}, {hi:.1f}]"
            bars.append((SHOW.get(alg, alg), p, lo, hi, np.concatenate(tasks)))
        print(f"| {SHOW.get(alg, alg)} | " + " | ".join(cells) + f" | {agg} |")
    print()
    print("| family | dataset | seeds | VA − TD per seed (points) | mean |")
    print("|---|---|---|---|---|")
    for name, td, va in FAMILIES:
        if td not in algorithms or va not in algorithms:
            continue
        for d in datasets:
            x, y = scores.get((td, d), {}), scores.get((va, d), {})
            both = sorted(set(x) & set(y))
            if both:
                diff = [y[k] - x[k] for k in both]
                print(f"| {name} | {d} | {','.join(map(str, both))} | " + " ".join(f"{v:+.0f}" for v in diff) + f" | {np.mean(diff):+.1f} |")
    if a.svg:
        a.svg.write_text(svg(bars, f"IQM success at {a.step} steps over {', '.join(datasets)} (95 % stratified bootstrap)"))
    if a.csv:
        a.csv.write_text("algorithm,dataset,seed,success_at_step\n" + "".join(f"{r[0]},{r[1]},{r[2]},{r[3]}\n" for r in rows))


def svg(bars, title):
    """Horizontal bars (IQM), whiskers (interval) and dots (the seeds), 0-100 %, plain SVG."""
    left, width, row, top = 190, 420, 26, 40
    h = top + row * len(bars) + 40
    x = lambda v: left + width * v / 100.0
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{left + width + 30}" height="{h}" font-family="DejaVu Sans, sans-serif" font-size="12">',
           f'<rect width="100%" height="100%" fill="white"/>', f'<text x="10" y="20" font-size="13">{title}</text>']
    for t in range(0, 101, 20):
        out.append(f'<line x1="{x(t)}" y1="{top - 5}" x2="{x(t)}" y2="{h - 30}" stroke="#ddd"/><text x="{x(t)}" y="{h - 14}" text-anchor="middle">{t}</text>')
    for i, (name, p, lo, hi, pts) in enumerate(bars):
        y = top + row * i
        colour = "#c0504d" if ("VA" in name or "PAC" in name) else "#4f81bd"
        out.append(f'<text x="{left - 8}" y="{y + 15}" text-anchor="end">{name}</text>')
        out.append(f'<rect x="{left}" y="{y + 4}" width="{x(p) - left}" height="{row - 10}" fill="{colour}" opacity="0.75"/>')
        out.append(f'<line x1="{x(lo)}" y1="{y + row / 2}" x2="{x(hi)}" y2="{y + row / 2}" stroke="black" stroke-width="1.5"/>')
        out.extend(f'<circle cx="{x(v)}" cy="{y + row / 2}" r="2.5" fill="black" opacity="0.6"/>' for v in pts)
    out.append("</svg>\n")
    return "\n".join(out)


if __name__ == "__main__":
    main()
