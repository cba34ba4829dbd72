#!/usr/bin/env python3
"""Summarises tools/query_selection.sh's outputs: one CSV line per task, seed and arm, and the
paired comparison (disagreement-selected minus uniform, seed by seed) of the reward model's
held-out accuracy and of PVO's final and best success, as Markdown tables.

    python3 tools/query_selection_summary.py OUT [--csv FILE]

OUT is the script's output folder (OUT/TASK/sN/...); every task folder in it is read. --csv
writes the lines there (default OUT/summary.csv). Cells whose PVO run has not finished
(no policy.json) are left empty and out of the paired PVO rows.
"""
import argparse
import json
import pathlib
import statistics

ARMS = ("select300", "uniform300")


def cells(out):
    for task_dir in sorted(p for p in out.iterdir() if p.is_dir() and (p / "s0").is_dir()):
        for seed_dir in sorted(task_dir.glob("s[0-9]*")):
            seed = int(seed_dir.name[1:])
            for arm in ARMS:
                test = seed_dir / f"{arm}.test.json"
                if not test.exists():
                    continue
                acc = json.loads(test.read_text())["accuracy"]
                run = seed_dir / f"{arm}-pvo"
                ev = []
                if (run / "policy.json").exists():
                    ev = [json.loads(l) for l in (run / "metrics.jsonl").read_text().splitlines() if l.strip()]
                    ev = [e["eval_success"] for e in ev if "eval_success" in e]
                yield task_dir.name, seed, arm, acc, (ev[-1] if ev else None), (max(ev) if ev else None)


def mean_std(xs):
    return statistics.mean(xs), (statistics.stdev(xs) if len(xs) > 1 else 0.0)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=pathlib.Path)
    ap.add_argument("--csv", type=pathlib.Path)
    args = ap.parse_args()
    rows = list(cells(args.out))
    lines = ["task,seed,arm,reward_test_accuracy,final_success,best_success"]
    lines += [f"{t},{s},{a},{acc},{'' if f is None else f},{'' if b is None else b}" for t, s, a, acc, f, b in rows]
    (args.csv or args.out / "summary.csv").write_text("\n".join(lines) + "\n")
    by = {(t, s, a): (acc, f, b) for t, s, a, acc, f, b in rows}
    tasks = sorted({t for t, *_ in rows})
    print("| task | measure | selected | uniform | selected − uniform, paired | seeds above / level / below |")
    print("|---|---|---|---|---|---|")
    for t in tasks:
        seeds = sorted({s for tt, s, *_ in rows if tt == t})
        for k, name in ((0, "reward accuracy"), (1, "PVO final success"), (2, "PVO best success")):
            pairs = [(by[(t, s, ARMS[0])][k], by[(t, s, ARMS[1])][k]) for s in seeds if (t, s, ARMS[0]) in by and (t, s, ARMS[1]) in by]
            pairs = [(x * 100, y * 100) for x, y in pairs if x is not None and y is not None]
            if not pairs:
                continue
            (ms, ss), (mu, su) = mean_std([p[0] for p in pairs]), mean_std([p[1] for p in pairs])
            d = [x - y for x, y in pairs]
            md, sd = mean_std(d)
            tally = f"{sum(v > 0 for v in d)} / {sum(v == 0 for v in d)} / {sum(v < 0 for v in d)}"
            print(f"| {t} | {name} | {ms:.1f} ± {ss:.1f} % | {mu:.1f} ± {su:.1f} % | {md:+.1f} ± {sd:.1f} points | {tally} (of {len(d)}) |")


if __name__ == "__main__":
    main()
