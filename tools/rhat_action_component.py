#!/usr/bin/env python3
"""How MLP reward models score one action component set to two values, on a store's states.

    tools/.venv/bin/python tools/rhat_action_component.py STORE MODEL.safetensors... \
        [--component 3] [--low -1] [--high 1] [--states 20000] [--seed 0]

For `--states` transitions drawn uniformly from STORE's first transitions part (seeded), the
dataset's action is kept but for component `--component` (0-based; Meta-World's gripper is
3), set once to `--low` and once to `--high`; each model's ensemble-mean r-hat (computed in
numpy as tools/rhat_correlation.py does) is printed for both, with the share of states on
which `--high` scores higher. It tells whether a reward model, not the agent, favours a value
of that component (docs/results/feedback-count.md, "success without reward").
"""
import argparse
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rhat_correlation import parts_of, read_model, reward_hat  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("store")
    ap.add_argument("models", nargs="+")
    ap.add_argument("--component", type=int, default=3)
    ap.add_argument("--low", type=float, default=-1.0)
    ap.add_argument("--high", type=float, default=1.0)
    ap.add_argument("--states", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    t = pq.read_table(parts_of(a.store)[0], columns=["obs", "action"])
    n = t.num_rows
    idx = np.random.default_rng(a.seed).choice(n, min(a.states, n), replace=False)
    obs = np.asarray(t.column("obs").combine_chunks().flatten()).reshape(n, -1)[idx].astype(np.float64)
    act = np.asarray(t.column("action").combine_chunks().flatten()).reshape(n, -1)[idx].astype(np.float64)
    if not 0 <= a.component < act.shape[1]:
        sys.exit(f"error: --component {a.component}: the store's actions have {act.shape[1]} components")
    for m in a.models:
        w, meta = read_model(m)
        lo, hi = act.copy(), act.copy()
        lo[:, a.component], hi[:, a.component] = a.low, a.high
        r_lo, r_hi = reward_hat(w, meta, obs, lo), reward_hat(w, meta, obs, hi)
        print(f"{m}: mean r-hat {r_lo.mean():+.3f} at {a.low:g}, {r_hi.mean():+.3f} at {a.high:g}; "
              f"{a.high:g} scores higher on {100 * np.mean(r_hi > r_lo):.1f} % of {len(idx)} states")


if __name__ == "__main__":
    main()
