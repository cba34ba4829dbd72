#!/usr/bin/env python3
"""How reward models, critics and policies treat one action component, on a store's states.

    tools/.venv/bin/python tools/rhat_action_component.py STORE MODEL.safetensors... \
        [--component 3] [--low -1] [--high 1] [--states 20000] [--seed 0]

For `--states` transitions drawn uniformly from STORE's first transitions part (seeded), the
dataset's action is kept but for component `--component` (0-based; Meta-World's gripper is
3), set once to `--low` and once to `--high`; each model's ensemble-mean r-hat (computed in
numpy as tools/rhat_correlation.py does) is printed for both, with the share of states on
which `--high` scores higher. It tells whether a reward model, not the agent, favours a value
of that component (docs/results/feedback-count.md, "success without reward"). With
`--obs-components`, observation components are varied instead (to their 10th and 90th
percentiles in the drawn states), the action kept as recorded.

A MODEL may also be a checkpoint of an IQL or PVO run (RUN_DIR/checkpoint-N.safetensors,
with RUN_DIR/policy.json for the observation normalisation): then it prints, for the same
states, the advantage min(Q1, Q2)(s, a) - V(s) of the dataset's actions (the target critics', as
AWR weights them) split by the component's sign, and the overall mean (to set beside the
run's logged `adv_mean`), the target critics' min(Q1, Q2) at `--high` minus at `--low` (and on which
share of states it is above 0), and the share of states where the policy's deterministic
action has the component above 0. For an IQL run on an MLP reward model (whose Q is fitted by
TD; PVO's is fitted by the value alignment loss instead) it also splits what the critic is
fitted to, the TD target's advantage r + gamma V(s') - V(s) (r the run's scaled
r-hat, V the checkpoint's), into its parts by the component's sign.
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parent))
from advantage_check import twin  # noqa: E402
from numpy_nets import forward, load_safetensors, sub_network  # noqa: E402
from rhat_correlation import parts_of, read_model, reward_hat  # noqa: E402


def checkpoint_weights(path):
    """The tensors of an IQL/PVO checkpoint (it has target critics), else None: read once."""
    w = load_safetensors(path)
    return w if "q_target.w0" in w else None


def critic_and_policy(path, weights, obs, act, nxt, a):
    run = Path(path).parent
    spec = json.loads((run / "policy.json").read_text())
    cfg = json.loads((run / "config.json").read_text())
    x = (obs - np.asarray(spec["obs_mean"])) / (np.asarray(spec["obs_std"]) + spec["obs_std_eps"])
    w = {k: v.astype(np.float64) for k, v in weights.items()}

    def q_min(actions):
        # the advantages that weight AWR are the target critics' (IQL's and PVO's update_pi)
        return twin(w, "q_target", np.concatenate([x, actions], 1)).min(0)

    v = forward(sub_network(w, "v"), x)[0][:, 0]
    adv = q_min(act) - v
    pos = act[:, a.component] > 0
    lo, hi = act.copy(), act.copy()
    lo[:, a.component], hi[:, a.component] = a.low, a.high
    dq = q_min(hi) - q_min(lo)
    pi = np.tanh(forward(sub_network(w, "pi.mean"), x)[0])
    print(f"{path}: advantage of the dataset's actions {adv.mean():+.3f} ({adv[pos].mean():+.3f} with the component > 0, {adv[~pos].mean():+.3f} with it <= 0); "
          f"Q at {a.high:g} minus at {a.low:g} {dq.mean():+.3f} (> 0 on {100 * np.mean(dq > 0):.1f} % of states); "
          f"the policy's component > 0 on {100 * np.mean(pi[:, a.component] > 0):.1f} % of states")
    # What the critic is fitted to, split the same way: the TD target's advantage
    # r + gamma V(s') - V(s), with r the run's scaled r-hat (an MLP reward model only)
    reward_model = cfg.get("run", {}).get("reward_model")
    scaling = cfg.get("reward_hat_scaling")
    if cfg.get("algorithm") != "iql" or not reward_model or not scaling or json.loads(Path(reward_model).with_suffix(".json").read_text()).get("model", "mlp") != "mlp":
        return
    wr, meta = read_model(reward_model)
    r = (reward_hat(wr, meta, obs, act) - scaling["shift"]) / scaling["divisor"]
    gamma = cfg["agent"]["gamma"]
    v_next = gamma * forward(sub_network(w, "v"), (nxt - np.asarray(spec["obs_mean"])) / (np.asarray(spec["obs_std"]) + spec["obs_std_eps"]))[0][:, 0]
    gap = lambda y: y[pos].mean() - y[~pos].mean()
    print(f"  the data's transitions with the component > 0 minus <= 0: scaled r-hat {gap(r):+.3f}, gamma V(s') {gap(v_next):+.3f}, V(s) {gap(v):+.3f}; "
          f"TD target's advantage r + gamma V(s') - V(s) {gap(r + v_next - v):+.3f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("store")
    ap.add_argument("models", nargs="+")
    ap.add_argument("--component", type=int, default=3)
    ap.add_argument("--low", type=float, default=-1.0)
    ap.add_argument("--high", type=float, default=1.0)
    ap.add_argument("--states", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--obs-components", default=None,
                    help="comma-separated observation components (e.g. 3,21: Meta-World's finger opening now and a frame ago): "
                         "vary these instead of the action component, all set to the 10th and then the 90th percentile of the first "
                         "one's values in the drawn states (reward models only)")
    a = ap.parse_args()
    t = pq.read_table(parts_of(a.store)[0], columns=["obs", "action", "next_obs"])
    n = t.num_rows
    idx = np.random.default_rng(a.seed).choice(n, min(a.states, n), replace=False)
    col = lambda c: np.asarray(t.column(c).combine_chunks().flatten()).reshape(n, -1)[idx].astype(np.float64)
    obs, act, nxt = col("obs"), col("action"), col("next_obs")
    if not 0 <= a.component < act.shape[1]:
        sys.exit(f"error: --component {a.component}: the store's actions have {act.shape[1]} components")
    if a.obs_components is not None:
        comps = [int(c) for c in a.obs_components.split(",")]
        if not all(0 <= c < obs.shape[1] for c in comps):
            sys.exit(f"error: --obs-components {a.obs_components}: the store's observations have {obs.shape[1]} components")
        q_lo, q_hi = np.quantile(obs[:, comps[0]], [0.1, 0.9])
        for m in a.models:
            if checkpoint_weights(m) is not None:
                sys.exit(f"error: {m}: --obs-components is for reward models")
            w, meta = read_model(m)
            lo, hi = obs.copy(), obs.copy()
            lo[:, comps], hi[:, comps] = q_lo, q_hi
            r_lo, r_hi = reward_hat(w, meta, lo, act), reward_hat(w, meta, hi, act)
            print(f"{m}: observation components {comps} at {q_lo:.3f} (10th percentile): mean r-hat {r_lo.mean():+.3f}; at {q_hi:.3f} (90th): "
                  f"{r_hi.mean():+.3f}; the 90th scores higher on {100 * np.mean(r_hi > r_lo):.1f} % of {len(idx)} states")
        return
    for m in a.models:
        ckpt = checkpoint_weights(m)
        if ckpt is not None:
            critic_and_policy(m, ckpt, obs, act, nxt, a)
            continue
        w, meta = read_model(m)
        lo, hi = act.copy(), act.copy()
        lo[:, a.component], hi[:, a.component] = a.low, a.high
        r_lo, r_hi = reward_hat(w, meta, obs, lo), reward_hat(w, meta, obs, hi)
        print(f"{m}: mean r-hat {r_lo.mean():+.3f} at {a.low:g}, {r_hi.mean():+.3f} at {a.high:g}; "
              f"{a.high:g} scores higher on {100 * np.mean(r_hi > r_lo):.1f} % of {len(idx)} states")


if __name__ == "__main__":
    main()
