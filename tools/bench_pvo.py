#!/usr/bin/env python3
"""PVO step benchmark, pbrl against the PyTorch reference, interleaved chunk by chunk.

Starts `target/release/examples/bench_pvo serve THREADS` and
`tools/.venv-torch/bin/python tools/bench_pvo_torch.py serve THREADS` side by side (each
waits on its stdin while the other runs) and, for every round, asks each for one chunk of
10 steps (alternating which goes first), then pbrl for one set of the step's matrix products
alone and one measurement of the fp32 matmul bound. A shared machine's speed drifts by tens
of percent over seconds; chunks a fraction of a second apart see the same machine, so the
per-round ratio is far steadier than the ratio of two separate runs.

    python3 tools/bench_pvo.py [ROUNDS] [THREADS]

Prints a summary and one JSON line (medians over rounds; ratio = PyTorch's seconds per step
over pbrl's in the same round; FLOP-bound fractions against the best bound of the run, and
against each round's own bound measurement).
"""
import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ROUNDS = int(sys.argv[1]) if len(sys.argv) > 1 else 40
THREADS = sys.argv[2] if len(sys.argv) > 2 else "2"


class Server:
    def __init__(self, name, cmd):
        self.name = name
        self.p = subprocess.Popen(cmd, cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        if self.p.stdout.readline().strip() != "ready":
            sys.exit(f"bench_pvo: {name} did not start ({' '.join(cmd)})")

    def ask(self, cmd):
        self.p.stdin.write(cmd + "\n")
        self.p.stdin.flush()
        line = self.p.stdout.readline()
        if not line:
            sys.exit(f"bench_pvo: {self.name} exited while answering '{cmd}'")
        return float(line)

    def close(self):
        self.p.stdin.close()
        self.p.wait()


def median(v):
    v = sorted(v)
    return v[len(v) // 2]


def quartiles(v):
    v = sorted(v)
    return v[len(v) // 4], v[(3 * len(v)) // 4]


ours = Server("pbrl", [os.path.join(ROOT, "target/release/examples/bench_pvo"), "serve", THREADS])
theirs = Server("PyTorch", [os.path.join(ROOT, "tools/.venv-torch/bin/python"), os.path.join(ROOT, "tools/bench_pvo_torch.py"), "serve", THREADS])
flops = ours.ask("flops")
rows = []
for r in range(ROUNDS):
    if r % 2 == 0:
        a, b = ours.ask("step"), theirs.ask("step")
    else:
        b, a = theirs.ask("step"), ours.ask("step")
    rows.append({"pbrl_s": a, "torch_s": b, "ratio": b / a, "products_s": ours.ask("products"), "bound_gflops": ours.ask("bound")})
ours.close()
theirs.close()

bound = max(r["bound_gflops"] for r in rows)
ratio = median([r["ratio"] for r in rows])
q1, q3 = quartiles([r["ratio"] for r in rows])
pbrl_s, torch_s, prod_s = (median([r[k] for r in rows]) for k in ("pbrl_s", "torch_s", "products_s"))
step_frac = median([flops / (bound * 1e9) / r["pbrl_s"] for r in rows])
prod_frac = median([flops / (bound * 1e9) / r["products_s"] for r in rows])
# The same against each round's own bound measurement (the machine as the step saw it).
step_frac_round = median([flops / (r["bound_gflops"] * 1e9) / r["pbrl_s"] for r in rows])
prod_frac_round = median([flops / (r["bound_gflops"] * 1e9) / r["products_s"] for r in rows])
print(f"{ROUNDS} rounds of 10 steps each, {THREADS} threads, interleaved:")
print(f"  pbrl    {1 / pbrl_s:6.1f} steps/s ({pbrl_s * 1e3:.2f} ms)")
print(f"  PyTorch {1 / torch_s:6.1f} steps/s ({torch_s * 1e3:.2f} ms)")
print(f"  ratio   {ratio:.2f}x (median of per-round ratios; quartiles {q1:.2f}-{q3:.2f})")
print(f"  FLOP bound {bound:.0f} GFLOPS (best of the run); the step's {flops / 1e9:.2f} GFLOP of products: "
      f"step {100 * step_frac:.0f} %, the products alone {100 * prod_frac:.0f} % of it ({prod_s * 1e3:.2f} ms)")
print(f"  against each round's own bound: step {100 * step_frac_round:.0f} %, the products alone {100 * prod_frac_round:.0f} %")
print(json.dumps({"rounds": ROUNDS, "threads": int(THREADS), "pbrl_steps_per_second": 1 / pbrl_s, "torch_steps_per_second": 1 / torch_s,
                  "ratio": ratio, "ratio_quartiles": [q1, q3], "bound_gflops": bound, "flop_bound_fraction": step_frac,
                  "products_flop_bound_fraction": prod_frac, "flop_bound_fraction_same_round": step_frac_round,
                  "products_flop_bound_fraction_same_round": prod_frac_round}))
