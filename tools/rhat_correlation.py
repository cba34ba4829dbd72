#!/usr/bin/env python3
"""How well a reward model tracks a store's true reward, recomputed outside pbrl.

    tools/.venv/bin/python tools/rhat_correlation.py MODEL.safetensors STORE [--segment 25]

Reads the reward model (`pbrl train reward`: NAME.safetensors with NAME.json beside it) with
numpy_nets' safetensors parser and runs its ensemble in numpy: each member is
x -> relu(W0 x + b0) -> ... -> W_last x + b_last -> tanh on x = concat((obs - obs_mean) /
(obs_std + obs_std_eps), action), and r-hat is the members' mean. Then it prints the Pearson
and Spearman correlations of r-hat with the store's `reward` column per step, per segment of
--segment consecutive steps within an episode, and per episode (returns). Use it to tell a
reward model that ranks the data well from an agent that does not learn from it.
Reads a Parquet store's transitions part files (all of them, in memory: for checks, not for
very large stores).
"""
import argparse
import glob
import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from scipy.stats import pearsonr, spearmanr

from numpy_nets import forward, load_safetensors, sub_network


def reward_hat(weights, meta, obs, action):
    x = np.concatenate([(obs - np.asarray(meta["obs_mean"])) / (np.asarray(meta["obs_std"]) + meta["obs_std_eps"]), action], 1)
    members = sorted({k.split(".")[0] for k in weights})
    return np.mean([np.tanh(forward(sub_network(weights, m), x)[0][:, 0]) for m in members], 0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 2)[2], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model", help="reward model NAME.safetensors (NAME.json beside it)")
    ap.add_argument("store", help="a Parquet store directory (transitions/*.parquet)")
    ap.add_argument("--segment", type=int, default=25, help="steps per segment (default 25, the paper's)")
    a = ap.parse_args()
    meta_path = Path(a.model).with_suffix(".json")
    parts = sorted(glob.glob(str(Path(a.store) / "transitions" / "*.parquet")))
    if not parts:
        sys.exit(f"error: {a.store}: no transitions/*.parquet (not a Parquet store)")
    try:
        weights, meta = load_safetensors(a.model), json.loads(meta_path.read_text())
    except (OSError, ValueError, KeyError) as e:
        sys.exit(f"error: {a.model}: cannot read the reward model ({e})")
    r_hat, reward, episode = [], [], []
    for p in parts:
        t = pq.read_table(p, columns=["episode_id", "obs", "action", "reward"])
        obs = np.asarray(t.column("obs").combine_chunks().flatten()).reshape(t.num_rows, -1)
        act = np.asarray(t.column("action").combine_chunks().flatten()).reshape(t.num_rows, -1)
        if obs.shape[1] != meta["obs_dim"] or act.shape[1] != meta["action_dim"]:
            sys.exit(f"error: {p}: obs/action dims {obs.shape[1]}/{act.shape[1]} differ from the model's {meta['obs_dim']}/{meta['action_dim']}")
        r_hat.append(reward_hat(weights, meta, obs, act))
        reward.append(np.asarray(t.column("reward"), dtype=np.float64))
        episode.append(np.asarray(t.column("episode_id")))
    r_hat, reward, episode = np.concatenate(r_hat), np.concatenate(reward), np.concatenate(episode)
    _, ep = np.unique(episode, return_inverse=True)
    step = np.arange(len(ep)) - np.r_[0, np.flatnonzero(np.diff(ep)) + 1].repeat(np.bincount(ep))
    seg = ep * (step.max() // a.segment + 1) + step // a.segment
    used = np.bincount(seg) > 0  # ids of segments that exist (episodes differ in length)
    rows = [
        ("step", r_hat, reward),
        (f"segment of {a.segment}", np.bincount(seg, r_hat)[used], np.bincount(seg, reward)[used]),
        ("episode", np.bincount(ep, r_hat), np.bincount(ep, reward)),
    ]
    print(f"{a.model} on {a.store}: {len(reward)} transitions, {ep.max() + 1} episodes")
    for name, x, y in rows:
        print(f"  per {name:<14} pearson {pearsonr(x, y)[0]:.3f}  spearman {spearmanr(x, y)[0]:.3f}  (n = {len(x)})")


if __name__ == "__main__":
    main()
