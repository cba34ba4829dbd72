#!/usr/bin/env python3
"""Sets a `pbrl experiment` results.csv beside the paper's Table 4 (Meta-World medium-expert,
success rate %, mean ± std over five seeds): one Markdown table, ours (mean ± std over our
seeds, population std) next to the paper's, for the final and the best evaluation.

    python3 tools/paper_table4.py data/experiments/metaworld-medium-expert/results.csv
    python3 tools/paper_table4.py --iql iql-cosine --pvo pvo-beta3-cosine \
        docs/results/pvo-stability/stage4/results.csv    # plan variants in the two columns
"""
import argparse
import csv
import statistics

# Table 4 of the paper (appendix F.4): (task, labels) -> {algorithm: (mean, std)}
PAPER = {
    ("box-close", 500): {"iql": (19.68, 11.96), "pvo": (49.44, 12.19)},
    ("dial-turn", 500): {"iql": (13.60, 8.95), "pvo": (73.44, 22.96)},
    ("drawer-open", 500): {"iql": (100.00, 0.00), "pvo": (100.00, 0.00)},
    ("lever-pull", 500): {"iql": (71.28, 3.30), "pvo": (66.56, 18.12)},
    ("sweep-into", 500): {"iql": (89.44, 6.02), "pvo": (85.12, 14.86)},
    ("sweep", 500): {"iql": (99.12, 0.78), "pvo": (96.80, 2.48)},
    ("button-press-topdown", 500): {"iql": (59.84, 18.13), "pvo": (70.40, 14.20)},
    ("button-press-topdown-wall", 500): {"iql": (9.28, 3.02), "pvo": (2.72, 2.41)},
    ("box-close", 1000): {"iql": (57.28, 7.72), "pvo": (63.36, 23.67)},
    ("dial-turn", 1000): {"iql": (26.72, 24.13), "pvo": (76.64, 12.72)},
    ("drawer-open", 1000): {"iql": (100.00, 0.00), "pvo": (96.00, 8.00)},
    ("lever-pull", 1000): {"iql": (77.68, 6.99), "pvo": (69.28, 5.00)},
    ("sweep-into", 1000): {"iql": (95.04, 1.92), "pvo": (93.28, 8.34)},
    ("sweep", 1000): {"iql": (99.28, 0.73), "pvo": (98.88, 1.39)},
    ("button-press-topdown", 1000): {"iql": (78.24, 11.15), "pvo": (81.12, 5.02)},
    ("button-press-topdown-wall", 1000): {"iql": (8.48, 3.94), "pvo": (5.44, 7.76)},
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", help="results.csv of pbrl experiment")
    ap.add_argument("--iql", default="iql", help="the plan's algorithm name in the IQL column (default iql)")
    ap.add_argument("--pvo", default="pvo", help="the plan's algorithm name in the PVO column (default pvo)")
    a = ap.parse_args(argv)
    rows = list(csv.DictReader(open(a.results)))
    groups = {}
    for r in rows:
        groups.setdefault((r["dataset"], int(r["labels"]), r["algorithm"]), []).append(r)
    keys = sorted({(d, l) for d, l, _ in groups}, key=lambda k: (k[1], k[0]))
    fmt = lambda xs: f"{statistics.fmean(xs):.1f} ± {statistics.pstdev(xs):.1f} (n={len(xs)})"
    for column, title in (("final_success", "final evaluation"), ("best_success", "best evaluation during training")):
        print(f"| Dataset (labels) | IQL, ours: {a.iql} ({title}) | IQL, paper | PVO, ours: {a.pvo} ({title}) | PVO, paper |")
        print("|---|---|---|---|---|")
        for d, l in keys:
            cells = []
            for alg, ours_name in (("iql", a.iql), ("pvo", a.pvo)):
                ours = [100 * float(r[column]) for r in groups.get((d, l, ours_name), [])]
                paper = PAPER.get((d, l), {}).get(alg)
                cells += [fmt(ours) if ours else "–", f"{paper[0]:.1f} ± {paper[1]:.1f}" if paper else "–"]
            print(f"| {d}-{l} | " + " | ".join(cells) + " |")
        print()


if __name__ == "__main__":
    main()
