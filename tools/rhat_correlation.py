#!/usr/bin/env python3
"""How well a reward model tracks a store's true reward, recomputed outside pbrl.

    tools/.venv/bin/python tools/rhat_correlation.py SOURCE STORE [--segment 25] [--prefs PREFS] [--json]

SOURCE is where r-hat comes from: either an MLP reward ensemble (`pbrl train reward`:
NAME.safetensors with NAME.json beside it), run here in numpy with numpy_nets' safetensors
parser (each member x -> relu(W0 x + b0) -> ... -> W_last x + b_last -> tanh on
x = concat((obs - obs_mean) / (obs_std + obs_std_eps), action), r-hat the members' mean), or
a store that `pbrl relabel` wrote from STORE, whose reward column is taken as r-hat (any
reward model, the transformer's windowed r-hat included; relabel with --reward-scale raw to
see it unscaled). It prints the Pearson and Spearman correlations of r-hat with STORE's
`reward` column per step, per segment of --segment consecutive steps within an episode, and
per episode (returns). Use it to tell a reward model that ranks the data well from an agent
that does not learn from it.

With --prefs (a preference set of STORE), it also prints the share of the set's non-tied pairs
whose preferred segment has the larger sum of per-step r-hat (a tie in the sums counts as
preferring the first segment, as `pbrl eval-reward` counts it), over all pairs and over the
held-out rows that the reward model's NAME.json lists (for a relabelled SOURCE, the model its
manifest names), beside the same share for the true reward. The sum of per-step r-hat is what
an agent trained on r-hat sees of a segment; for the MLP ensemble it is the model's own
segment score, so the share equals `pbrl eval-reward`'s accuracy, while a transformer scores a
segment by its preference attention, not by that sum.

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


def parts_of(store):
    parts = sorted(glob.glob(str(Path(store) / "transitions" / "*.parquet")))
    if not parts:
        sys.exit(f"error: {store}: no transitions/*.parquet (not a Parquet store)")
    return parts


def read_model(path):
    try:
        return load_safetensors(path), json.loads(Path(path).with_suffix(".json").read_text())
    except (OSError, ValueError, KeyError) as e:
        sys.exit(f"error: {path}: cannot read the reward model ({e})")


def r_hat_from_model(path, store):
    """r-hat of every transition of `store` (store order) by the MLP ensemble at `path`."""
    weights, meta = read_model(path)
    if meta.get("model", "mlp") != "mlp":
        sys.exit(f"error: {path}: a {meta['model']} reward model; relabel the store with it (`pbrl relabel --reward-scale raw`) and pass that store")
    out = []
    for p in parts_of(store):
        t = pq.read_table(p, columns=["obs", "action"])
        obs = np.asarray(t.column("obs").combine_chunks().flatten()).reshape(t.num_rows, -1)
        act = np.asarray(t.column("action").combine_chunks().flatten()).reshape(t.num_rows, -1)
        if obs.shape[1] != meta["obs_dim"] or act.shape[1] != meta["action_dim"]:
            sys.exit(f"error: {p}: obs/action dims {obs.shape[1]}/{act.shape[1]} differ from the model's {meta['obs_dim']}/{meta['action_dim']}")
        out.append(reward_hat(weights, meta, obs, act))
    return np.concatenate(out), meta


def read_columns(store, columns):
    tables = [pq.read_table(p, columns=columns) for p in parts_of(store)]
    return {c: np.concatenate([np.asarray(t.column(c), dtype=np.float64 if c == "reward" else None) for t in tables]) for c in columns}


def r_hat_from_relabelled(source, episode):
    """r-hat as the reward column of `source`, a store `pbrl relabel` wrote; its rows must be
    the true store's, episode for episode."""
    try:
        manifest = json.loads((Path(source) / "manifest.json").read_text())
    except (OSError, ValueError) as e:
        sys.exit(f"error: {source}: cannot read the store's manifest ({e})")
    rel = manifest.get("relabel")
    if not rel:
        sys.exit(f"error: {source}: not a relabelled store (its manifest has no `relabel` field)")
    c = read_columns(source, ["episode_id", "reward"])
    if len(c["episode_id"]) != len(episode) or not np.array_equal(c["episode_id"], episode):
        sys.exit(f"error: {source}: its rows are not the true store's ({len(c['episode_id'])} against {len(episode)} transitions, or other episodes)")
    model = Path(rel["reward_model"])
    meta = json.loads(model.with_suffix(".json").read_text()) if model.with_suffix(".json").is_file() else {}
    return c["reward"], meta


def pair_shares(prefs, r_hat, reward, episode, step, heldout):
    """Shares of non-tied pairs whose preferred segment has the larger sum, for r-hat and for
    the true reward, over all pairs and over `heldout` (row numbers of the set)."""
    t = pq.read_table(prefs).to_pydict()
    first = {}
    for i in np.flatnonzero(np.r_[True, np.diff(episode) != 0]):
        first[int(episode[i])] = i
    sums = np.zeros((len(t["label"]), 2, 2))
    for row in range(len(t["label"])):
        n = t["length"][row]
        for side in (0, 1):
            e, s0 = t[f"episode_{side}"][row], t[f"start_{side}"][row]
            if e not in first:
                sys.exit(f"error: {prefs}: row {row} names episode {e}, which the store does not have")
            lo = first[e] + s0
            if lo + n > len(episode) or episode[lo + n - 1] != e or step[lo] != s0:
                sys.exit(f"error: {prefs}: row {row}'s segment ({e}, {s0}, {n} steps) is outside its episode")
            sums[row, side] = r_hat[lo:lo + n].sum(), reward[lo:lo + n].sum()
    y = np.asarray(t["label"], dtype=np.float64)

    def share(rows, k):
        rows = np.asarray([r for r in rows if y[r] != 0.5], dtype=int)
        if len(rows) == 0:
            return None, 0
        pred1 = sums[rows, 1, k] > sums[rows, 0, k]
        return float(np.mean(pred1 == (y[rows] > 0.5))), len(rows)

    out = {"all": {"r_hat": share(range(len(y)), 0), "reward": share(range(len(y)), 1)}}
    if heldout is not None:
        out["heldout"] = {"r_hat": share(heldout, 0), "reward": share(heldout, 1)}
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 2)[2], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("source", help="reward ensemble NAME.safetensors (NAME.json beside it), or a store `pbrl relabel` wrote from STORE")
    ap.add_argument("store", help="the Parquet store with the true reward (transitions/*.parquet)")
    ap.add_argument("--segment", type=int, default=25, help="steps per segment (default 25, the paper's)")
    ap.add_argument("--prefs", help="a preference set of STORE: also the share of its pairs that the sums of r-hat order as labelled")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    a = ap.parse_args()
    c = read_columns(a.store, ["episode_id", "reward"])
    reward, episode = c["reward"], c["episode_id"]
    if Path(a.source).is_dir():
        r_hat, meta = r_hat_from_relabelled(a.source, episode)
    else:
        r_hat, meta = r_hat_from_model(a.source, a.store)
    _, ep = np.unique(episode, return_inverse=True)
    step = np.arange(len(ep)) - np.r_[0, np.flatnonzero(np.diff(ep)) + 1].repeat(np.bincount(ep))
    seg = ep * (step.max() // a.segment + 1) + step // a.segment
    used = np.bincount(seg) > 0  # ids of segments that exist (episodes differ in length)
    rows = [
        ("step", r_hat, reward),
        (f"segment of {a.segment}", np.bincount(seg, r_hat)[used], np.bincount(seg, reward)[used]),
        ("episode", np.bincount(ep, r_hat), np.bincount(ep, reward)),
    ]
    result = {"source": a.source, "store": a.store, "transitions": len(reward), "episodes": int(ep.max() + 1), "correlation": {}}
    for name, x, y in rows:
        result["correlation"][name] = {"pearson": float(pearsonr(x, y)[0]), "spearman": float(spearmanr(x, y)[0]), "n": len(x)}
    if a.prefs:
        heldout = meta.get("report", {}).get("heldout_rows")
        result["pairs"] = pair_shares(a.prefs, r_hat, reward, episode, step, heldout)
    if a.json:
        print(json.dumps(result))
        return
    print(f"{a.source} on {a.store}: {result['transitions']} transitions, {result['episodes']} episodes")
    for name, v in result["correlation"].items():
        print(f"  per {name:<14} pearson {v['pearson']:.3f}  spearman {v['spearman']:.3f}  (n = {v['n']})")
    for part, v in result.get("pairs", {}).items():
        (s, n), (t, _) = v["r_hat"], v["reward"]
        fmt = lambda x: "-" if x is None else f"{100 * x:.1f} %"
        print(f"  pairs ({part}, {n} non-tied): sum of r-hat orders {fmt(s)} as labelled, the true reward {fmt(t)}")


if __name__ == "__main__":
    main()
