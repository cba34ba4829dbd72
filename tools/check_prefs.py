#!/usr/bin/env python3
"""Independent checks of a pbrl preference set against its store, used by the test suite.

    check_prefs.py --store S --prefs P [--uniformity]

Reads the store with pyarrow (Parquet) or the official mcap reader (MCAP) and the
preference set with pyarrow, then requires, for every pair: both segments inside their
episodes; return_0/return_1 equal to the undiscounted sums of the store's rewards; the label
equal to what the recorded teacher gives (recomputed here from the rewards, with the pair's
noise u = SplitMix64(seed ^ pair_id * 0xD1B54A32D192ED03) >> 11 / 2^53); and, when embedded,
the segments' obs/action equal to the store's bit for bit. With --uniformity, also a chi-square
test that every valid (episode, start) cell is drawn equally often (alpha = 0.001).
Exit 0 when all hold, else 1 with the first failure.
"""
import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

M64 = (1 << 64) - 1


def splitmix64(state):
    state = (state + 0x9E3779B97F4A7C15) & M64
    z = state
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & M64
    return z ^ (z >> 31)


def pair_uniform(seed, pair_id):
    s = seed ^ ((pair_id * 0xD1B54A32D192ED03) & M64)
    return (splitmix64(s) >> 11) / float(1 << 53)


def strict(r0, r1):
    return 1.0 if r1 > r0 else (0.0 if r0 > r1 else 0.5)


def label(teacher, s0, s1, u):
    r0, r1 = float(np.sum(s0.astype(np.float64))), float(np.sum(s1.astype(np.float64)))
    name = teacher["name"]
    if name == "oracle":
        return 0.5 if abs(r0 - r1) <= teacher["tie_threshold"] else strict(r0, r1)
    if name == "stochastic":
        p1 = 1.0 / (1.0 + math.exp(-teacher["beta"] * (r1 - r0)))
        return 1.0 if u < p1 else 0.0
    if name == "mistake":
        l = strict(r0, r1)
        return 1.0 - l if u < teacher["epsilon"] else l
    if name == "skip":
        return None if (r0 < teacher["threshold"] and r1 < teacher["threshold"]) else strict(r0, r1)
    if name == "equal":
        return 0.5 if abs(r0 - r1) < teacher["threshold"] else strict(r0, r1)
    if name == "myopic":
        g = teacher["gamma"]
        w0 = g ** np.arange(len(s0) - 1, -1, -1)
        return strict(float(np.sum(w0 * s0.astype(np.float64))), float(np.sum(w0 * s1.astype(np.float64))))
    raise SystemExit(f"unknown teacher {name}")


def store_episodes(store):
    """episode_id -> (rewards, obs, action) as float32 arrays."""
    store = Path(store)
    if store.is_file():
        from mcap.reader import make_reader
        from mcap_protobuf.decoder import DecoderFactory

        eps = {}
        with open(store, "rb") as f:
            for _, ch, _, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/pbrl/transition"]):
                e = eps.setdefault(m.episode_id, ([], [], []))
                e[0].append(m.reward)
                e[1].append(list(m.obs))
                e[2].append(list(m.action))
        return {k: tuple(np.array(x, np.float32) for x in v) for k, v in eps.items()}
    manifest = json.loads((store / "manifest.json").read_text())
    t = pq.read_table(sorted((store / "transitions").glob("*.parquet")))
    ids = t.column("episode_id").to_numpy()
    rew = t.column("reward").to_numpy()
    obs = t.column("obs").combine_chunks().flatten().to_numpy().reshape(-1, manifest["obs_dim"])
    act = t.column("action").combine_chunks().flatten().to_numpy().reshape(-1, manifest["action_dim"])
    out = {}
    bounds = np.flatnonzero(np.diff(ids)) + 1
    for s, e in zip(np.r_[0, bounds], np.r_[bounds, len(ids)]):
        out[int(ids[s])] = (rew[s:e], obs[s:e], act[s:e])
    return out


def fail(msg):
    print(f"mismatch: {msg}", file=sys.stderr)
    sys.exit(1)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--store", required=True)
    ap.add_argument("--prefs", required=True)
    ap.add_argument("--uniformity", action="store_true")
    args = ap.parse_args()
    pf = pq.ParquetFile(args.prefs)
    meta = json.loads(pf.metadata.metadata[b"pbrl.prefs"])
    t = pf.read()
    rows = t.to_pylist()
    eps = store_episodes(args.store)
    L = meta["segment_len"]
    teacher = meta["teacher"]
    for r in rows:
        for side in (0, 1):
            e, s = r[f"episode_{side}"], r[f"start_{side}"]
            if e not in eps:
                fail(f"pair {r['pair_id']}: episode {e} not in the store")
            n = len(eps[e][0])
            if r["length"] != L or s + L > n:
                fail(f"pair {r['pair_id']}: segment {s}..{s + L} outside episode {e} of {n} steps")
            if meta["start_mode"] == "lire" and s + L >= n:
                fail(f"pair {r['pair_id']}: LiRE mode starts at n - L")
            want = float(np.sum(eps[e][0][s : s + L].astype(np.float64)))
            if abs(r[f"return_{side}"] - want) > 1e-9 * max(1.0, abs(want)):
                fail(f"pair {r['pair_id']}: return_{side} {r[f'return_{side}']} != {want}")
            if meta["embedded"]:
                got_obs = np.array(r[f"obs_{side}"], np.float32)
                got_act = np.array(r[f"action_{side}"], np.float32)
                if not (np.array_equal(got_obs.view(np.uint32), eps[e][1][s : s + L].view(np.uint32))
                        and np.array_equal(got_act.view(np.uint32), eps[e][2][s : s + L].view(np.uint32))):
                    fail(f"pair {r['pair_id']}: embedded segment {side} differs from the store")
        if (r["episode_0"], r["start_0"]) == (r["episode_1"], r["start_1"]):
            fail(f"pair {r['pair_id']}: both segments are the same")
        if teacher is not None:
            s0 = eps[r["episode_0"]][0][r["start_0"] : r["start_0"] + L]
            s1 = eps[r["episode_1"]][0][r["start_1"] : r["start_1"] + L]
            want = label(teacher, s0, s1, pair_uniform(meta["seed"], r["pair_id"]))
            if want is None or want != r["label"]:
                fail(f"pair {r['pair_id']}: label {r['label']}, the {teacher['name']} teacher gives {want}")
    if meta["distinct"]:
        segs = [(r["episode_0"], r["start_0"]) for r in rows] + [(r["episode_1"], r["start_1"]) for r in rows]
        if len(set(segs)) != len(segs):
            fail("distinct set reuses a segment")
    if teacher is not None and teacher["name"] == "skip":
        # every gap in the pair ids is a pair the teacher must have skipped: nothing to
        # recompute without the segments, but kept + skipped must add up
        if meta["pairs"] + meta["skipped_by_teacher"] != max(r["pair_id"] for r in rows) + 1 and meta["pairs"] < meta["requested"]:
            fail("pair ids and the skipped count do not add up")
    msg = f"ok: {len(rows)} pairs, labels of the {teacher['name'] if teacher else 'external'} teacher recomputed"
    if args.uniformity:
        lire = meta["start_mode"] == "lire"
        cells = [(e, s) for e, v in sorted(eps.items()) for s in range(max(0, len(v[0]) - L + (0 if lire else 1)))]
        counts = dict.fromkeys(cells, 0)
        for r in rows:
            for side in (0, 1):
                counts[(r[f"episode_{side}"], r[f"start_{side}"])] += 1
        obs = np.array(list(counts.values()), np.float64)
        # Each pair's second segment is redrawn if it equals the first: a 1/S effect per
        # draw, far below the test's resolution for S in the hundreds.
        expected = obs.sum() / len(cells)
        chi2 = float(np.sum((obs - expected) ** 2 / expected))
        k = len(cells) - 1
        z = 3.090  # alpha = 0.001, Wilson-Hilferty
        crit = k * (1 - 2 / (9 * k) + z * math.sqrt(2 / (9 * k))) ** 3
        if chi2 >= crit:
            fail(f"start/episode frequencies are not uniform: chi2 {chi2:.1f} >= {crit:.1f} (df {k})")
        msg += f"; uniform over {len(cells)} segments (chi2 {chi2:.1f} < {crit:.1f})"
    print(msg)


if __name__ == "__main__":
    main()
