#!/usr/bin/env python3
"""Independent checks of pbrl stores, used by the Rust test suite.

    check_store.py compare --store S --format F [--env E] [--episode-len L] INPUT...
        Recomputes the episodes of INPUT(s) from the upstream format with numpy / h5py /
        the official mcap reader, reads the store with pyarrow (Parquet) or the official
        mcap reader with protobuf decoding (MCAP), and requires every value to be equal bit
        for bit (float32), episode ids, steps, boundaries and flags to match, and the
        manifest statistics to agree.
    check_store.py engines --store S
        Reads a Parquet store with pyarrow, polars and duckdb (or an MCAP store with the
        mcap reader) and requires all of them to agree with the episode index.
    check_store.py content-hash --store S
        Recomputes the store's content hash (pbrl_store::content: SHA-256 over its episodes
        in store order, as the writer records it in the manifest's `content_sha256`) from
        what pyarrow or the mcap reader reads, prints it, and requires it to equal the
        manifest's when the manifest has one.
    check_store.py export --store S --format F EXPORT
        Loads EXPORT (written by `pbrl-data convert S --to F`) the way the tools that use
        the format do: h5py with the keys CORL/d3rlpy read (d4rl-hdf5), `minari.load_dataset`
        from MINARI_DATASETS_PATH (minari), `pickle.load` (lire-pickle), and requires it
        to hold the store's episodes bit for bit under the format's conventions.

Exit status 0 when every check holds; otherwise 1 with the first failure on stderr.
This is a second implementation of the store contract and of each format's semantics
(docs/architecture.md), written against the upstream libraries rather than the Rust code.
"""
import argparse
import json
import pickle
import sys
from pathlib import Path

import numpy as np

F32 = np.float32


class Mismatch(Exception):
    pass


def need(cond, msg):
    if not cond:
        raise Mismatch(msg)


def episode(eid, source, obs, act, rew, nxt, term, trunc, success=None):
    n = len(rew)
    t = np.zeros(n, bool)
    u = np.zeros(n, bool)
    t[-1], u[-1] = term, trunc
    return dict(
        episode_id=eid,
        source=source,
        obs=np.asarray(obs, F32).reshape(n, -1),
        action=np.asarray(act, F32).reshape(n, -1),
        reward=np.asarray(rew, F32).reshape(n),
        next_obs=np.asarray(nxt, F32).reshape(n, -1),
        terminated=t,
        truncated=u,
        success=None if success is None else np.asarray(success, bool).reshape(n),
    )


# ---------------------------------------------------------------- upstream formats


def lire_expected(path, first_id, env, episode_len):
    with open(path, "rb") as f:
        d = pickle.load(f)
    obs = np.asarray(d["observations"]).astype(F32)
    nxt = np.asarray(d["next_observations"]).astype(F32)
    act = np.asarray(d["actions"]).astype(F32)
    rew = np.asarray(d["rewards"]).astype(F32).reshape(-1)
    dones = np.asarray(d.get("dones", d.get("terminals"))).reshape(-1) != 0
    success = d.get("success")
    n = len(rew)
    same = np.all(nxt[:-1].view(np.uint32) == obs[1:].view(np.uint32), axis=1)
    breaks = np.flatnonzero(~same)
    inner = np.flatnonzero(dones[:-1])
    if "timeouts" in d:
        tout = np.asarray(d["timeouts"]).reshape(-1) != 0
        sem, ends, term_rule = "dones-and-timeouts", np.flatnonzero((dones | tout)[:-1]), "done"
    elif len(breaks) == 0:
        if len(inner):
            sem, ends, term_rule = "dones-unvalidated", inner, "shorter"
        else:
            L = episode_len or {"metaworld": 500, "dmc": 1000}.get((env or "").split(":")[0])
            if L is None:
                cands = [l for l in (500, 1000) if n > l and n % l == 0]
                L = cands[0] if len(cands) == 1 else None
            if L:
                sem, ends, term_rule = f"fixed-length-{L}", np.arange(L - 1, n - 1, L), "never"
            else:
                sem, ends, term_rule = "single-episode", np.array([], int), "never"
    elif np.array_equal(inner, breaks):
        sem, ends, term_rule = "dones-mark-episode-ends", breaks, "shorter"
    elif len(inner) == 0 and not dones[-1]:
        sem, ends, term_rule = "continuity-only", breaks, "never"
    elif np.all(np.isin(inner, breaks)):
        sem, ends, term_rule = "dones-mark-terminations", breaks, "done"
    else:
        sem, ends, term_rule = "dones-not-boundaries", breaks, "never"
    if (env or "").startswith("metaworld:"):
        term_rule = "never"
    bounds = list(zip(np.r_[0, ends + 1], np.r_[ends + 1, n]))
    longest = max(e - s for s, e in bounds)
    full = {"metaworld": 500, "dmc": 1000}.get((env or "").split(":")[0], longest)
    out = []
    for k, (s, e) in enumerate(bounds):
        done = bool(dones[e - 1])
        term = {"never": False, "done": done, "shorter": done and (e - s) < full}[term_rule]
        succ = None if success is None else np.asarray(success).reshape(-1)[s:e] != 0
        out.append(episode(first_id + k, Path(path).stem, obs[s:e], act[s:e], rew[s:e], nxt[s:e], term, not term, succ))
    return out, sem


def ipl_expected(path, first_id):
    z = np.load(path)
    obs, act, rew, done = z["obs"], z["action"], z["reward"], z["done"] != 0
    disc = z["discount"] if "discount" in z else np.ones(len(rew))
    succ = z["success"] if "success" in z else None
    out, k, n = [], 0, len(rew)
    while k < n:
        start = k
        if done[start]:
            k += 1
            continue
        end = start + 1
        while end < n and not done[end]:
            end += 1
        last = min(end, n - 1)
        idx = np.arange(start + 1, last + 1)
        term = bool(done[last] and disc[last] == 0)
        s = None if succ is None else succ[idx] != 0
        out.append(episode(first_id + len(out), Path(path).stem, obs[idx - 1], act[idx], rew[idx], obs[idx], term, not term, s))
        k = last + 1
    return out, "done-marks-last-entry (one leading dummy entry per episode)"


def d4rl_expected(path, first_id):
    import h5py

    with h5py.File(path, "r") as f:
        obs = f["observations"][:].astype(F32)
        act = f["actions"][:].astype(F32)
        rew = f["rewards"][:].astype(F32).reshape(-1)
        term = f["terminals"][:].reshape(-1) != 0
        has_timeouts = "timeouts" in f
        tout = f["timeouts"][:].reshape(-1) != 0 if has_timeouts else np.zeros(len(rew), bool)
        nxt = f["next_observations"][:].astype(F32) if "next_observations" in f else None
        succ = f["infos"]["success"][:].reshape(-1) != 0 if "infos" in f and "success" in f["infos"] else None
    n = len(rew)
    ends = np.flatnonzero(term | tout)
    if len(ends) == 0 or ends[-1] != n - 1:
        ends = np.r_[ends, n - 1]
    out, s = [], 0
    for e in ends:
        idx = np.arange(s, e + 1)
        t = bool(term[e])
        if nxt is not None:
            no = nxt[idx]
        elif t:
            # a terminal step keeps its reward; its next obs is never used (V = 0): obs itself
            no = np.concatenate([obs[idx[:-1] + 1], obs[[e]]])
        else:
            # the last step of a time-limited episode has no next obs: dropped
            idx = idx[:-1]
            no = obs[idx + 1]
        if len(idx):
            out.append(episode(first_id + len(out), Path(path).stem, obs[idx], act[idx], rew[idx], no, t, not t, None if succ is None else succ[idx]))
        s = e + 1
    return out, "terminals-or-timeouts" if has_timeouts else "terminals"


def minari_expected(path, first_id):
    import h5py

    out = []
    with h5py.File(Path(path) / "data" / "main_data.hdf5", "r") as f:
        names = sorted((int(k.split("_")[1]), k) for k in f.keys() if k.startswith("episode_"))
        for _, name in names:
            g = f[name]
            o = g["observations"][:].astype(F32)
            term = bool(g["terminations"][-1])
            succ = None
            if "infos" in g and "success" in g["infos"]:
                s = g["infos"]["success"][:]
                succ = s[1:] if len(s) == len(o) else s
            source = g.attrs["source"] if "source" in g.attrs else Path(path).stem
            source = source.decode() if isinstance(source, bytes) else str(source)
            out.append(episode(first_id + len(out), source, o[:-1], g["actions"][:], g["rewards"][:], o[1:], term, not term, succ))
    return out, "episode-groups"


def lerobot_expected(path, first_id):
    """A LeRobot dataset directory read with pyarrow alone: the numeric observation.* features
    concatenated in info.json order, the last frame's next observation its own state, the
    episode's task its source."""
    import json
    import pyarrow.parquet as pq

    root = Path(path)
    info = json.loads((root / "meta" / "info.json").read_text())
    feats = info["features"]
    obs_keys = [k for k, f in feats.items() if k.startswith("observation.") and f["dtype"] not in ("image", "video")]
    tasks = {}
    if (root / "meta" / "tasks.jsonl").exists():
        for line in (root / "meta" / "tasks.jsonl").read_text().splitlines():
            if line.strip():
                t = json.loads(line)
                tasks[t["task_index"]] = t["task"]
    elif (root / "meta" / "tasks.parquet").exists():
        tt = pq.read_table(root / "meta" / "tasks.parquet").to_pydict()
        text = tt.get("task", tt.get("__index_level_0__"))
        tasks = {int(i): str(t) for t, i in zip(text, tt["task_index"])}
    cols = obs_keys + ["action", "episode_index", "frame_index"] + [k for k in ("next.reward", "next.done", "next.success", "task_index") if k in feats]
    files = sorted((root / "data").glob("*/*.parquet"))
    t = __import__("pyarrow").concat_tables([pq.read_table(f, columns=cols) for f in files]).to_pydict()
    n = len(t["episode_index"])
    as2d = lambda k: np.asarray([np.atleast_1d(v) for v in t[k]], dtype=F32).reshape(n, -1)
    obs = np.concatenate([as2d(k) for k in obs_keys], axis=1)
    act = as2d("action")
    rew = np.asarray(t["next.reward"], F32) if "next.reward" in t else np.zeros(n, F32)
    done = np.asarray(t["next.done"], bool) if "next.done" in t else np.zeros(n, bool)
    ep = np.asarray(t["episode_index"])
    out = []
    for e in sorted(set(ep.tolist())):
        i = np.flatnonzero(ep == e)
        o = obs[i]
        nxt = np.concatenate([o[1:], o[-1:]])
        term = bool(done[i][-1])
        succ = np.asarray(t["next.success"], bool)[i] if "next.success" in t else None
        source = tasks.get(t["task_index"][i[0]], root.name) if "task_index" in t and tasks else root.name
        out.append(episode(first_id + len(out), source, o, act[i], rew[i], nxt, term, not term, succ))
    return out, "episode_index"


def mcap_messages(path):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        trans, eps = [], []
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            if channel.topic == "/pbrl/transition":
                trans.append(decoded)
            elif channel.topic == "/pbrl/episode":
                eps.append(decoded)
    return trans, eps, meta, summary


def mcap_expected(path, first_id):
    trans, eps, _, _ = mcap_messages(path)
    labels = {e.episode_id: e.source for e in eps}
    groups = {}
    for t in trans:
        groups.setdefault(t.episode_id, []).append(t)
    out = []
    for k, eid in enumerate(sorted(groups)):
        ts = sorted(groups[eid], key=lambda t: t.step)
        has_s = all(t.HasField("success") for t in ts)
        out.append(
            episode(
                eid if first_id == 0 else first_id + k,
                labels.get(eid, "mcap"),
                [list(t.obs) for t in ts],
                [list(t.action) for t in ts],
                [t.reward for t in ts],
                [list(t.next_obs) for t in ts],
                ts[-1].terminated,
                ts[-1].truncated,
                [t.success for t in ts] if has_s else None,
            )
        )
    return out, "store-episode-index"


# ---------------------------------------------------------------- the store


def read_parquet_store(store):
    import pyarrow.parquet as pq

    store = Path(store)
    manifest = json.loads((store / "manifest.json").read_text())
    index = pq.read_table(store / "episodes.parquet").to_pylist()
    table = pq.read_table(sorted((store / "transitions").glob("*.parquet")))
    cols = {c: table.column(c) for c in table.column_names}
    od, ad = manifest["obs_dim"], manifest["action_dim"]

    def mat(name, w):
        flat = cols[name].combine_chunks().flatten().to_numpy()
        return flat.astype(F32).reshape(-1, w)

    obs, nxt, act = mat("obs", od), mat("next_obs", od), mat("action", ad)
    rew = cols["reward"].to_numpy().astype(F32)
    ids = cols["episode_id"].to_numpy()
    steps = cols["step"].to_numpy()
    term = cols["terminated"].to_numpy(zero_copy_only=False)
    trunc = cols["truncated"].to_numpy(zero_copy_only=False)
    succ = cols["success"].to_pylist()
    # store contract version 2: the simulator state at s_t, where the manifest says so
    need(("sim_state" in cols) == bool(manifest.get("sim_state")), "sim_state column and manifest disagree")
    states = mat("sim_state", manifest["sim_state"]["dim"]) if manifest.get("sim_state") else None
    # version 3: one encoded camera frame per step
    need(("frame" in cols) == bool(manifest.get("frames")), "frame column and manifest disagree")
    frames = cols["frame"].to_pylist() if manifest.get("frames") else None
    eps, row = [], 0
    for m in index:
        n = m["length"]
        sl = slice(row, row + n)
        need(np.all(ids[sl] == m["episode_id"]), f"rows {row}..{row+n} are not all episode {m['episode_id']}")
        need(np.array_equal(steps[sl], np.arange(n)), f"episode {m['episode_id']}: steps are not 0..{n-1}")
        need(m["first_row"] == row, f"episode {m['episode_id']}: first_row {m['first_row']}, expected {row}")
        s = succ[row : row + n]
        e = dict(
            episode_id=m["episode_id"], source=m["source"], obs=obs[sl], action=act[sl], reward=rew[sl],
            next_obs=nxt[sl], terminated=term[sl], truncated=trunc[sl],
            success=None if any(v is None for v in s) else np.array(s, bool),
        )
        if states is not None:
            e["sim_state"] = states[sl]
        if frames is not None:
            e["frames"] = frames[row : row + n]
        eps.append(e)
        row += n
    need(row == len(rew), f"index covers {row} rows, the transitions hold {len(rew)}")
    return manifest, index, eps


def read_mcap_store(store):
    trans, eps_msgs, meta, summary = mcap_messages(store)
    need("pbrl.dataset" in meta, "no pbrl.dataset metadata record")
    manifest = json.loads(meta["pbrl.dataset"]["manifest"])
    index = []
    for e in eps_msgs:
        index.append(dict(episode_id=e.episode_id, source=e.source, length=e.length, first_row=e.first_row,
                          terminated=e.terminated, truncated=e.truncated,
                          success=e.success if e.HasField("success") else None, **{"return": getattr(e, "return")}))
    od, ad = manifest["obs_dim"], manifest["action_dim"]
    eps, row = [], 0
    for m in index:
        n = m["length"]
        ts = trans[row : row + n]
        need(all(t.episode_id == m["episode_id"] for t in ts), f"episode {m['episode_id']}: transitions out of place")
        need([t.step for t in ts] == list(range(n)), f"episode {m['episode_id']}: steps are not 0..{n-1}")
        need(m["first_row"] == row, f"episode {m['episode_id']}: first_row {m['first_row']}, expected {row}")
        has_s = all(t.HasField("success") for t in ts)
        eps.append(dict(
            episode_id=m["episode_id"], source=m["source"],
            obs=np.array([t.obs for t in ts], F32).reshape(n, od), action=np.array([t.action for t in ts], F32).reshape(n, ad),
            reward=np.array([t.reward for t in ts], F32), next_obs=np.array([t.next_obs for t in ts], F32).reshape(n, od),
            terminated=np.array([t.terminated for t in ts]), truncated=np.array([t.truncated for t in ts]),
            success=np.array([t.success for t in ts]) if has_s else None,
        ))
        if manifest.get("sim_state"):
            sd = manifest["sim_state"]["dim"]
            need(all(len(t.sim_state) == sd for t in ts), f"episode {m['episode_id']}: sim_state widths differ from {sd}")
            eps[-1]["sim_state"] = np.array([t.sim_state for t in ts], F32).reshape(n, sd)
        if manifest.get("frames"):
            need(all(t.HasField("frame") for t in ts), f"episode {m['episode_id']}: a step without its frame")
            eps[-1]["frames"] = [t.frame for t in ts]
        row += n
    need(row == len(trans), f"index covers {row} transitions, the file holds {len(trans)}")
    return manifest, index, eps


def read_store(store):
    return read_mcap_store(store) if Path(store).is_file() else read_parquet_store(store)


def bits_equal(a, b):
    return a.shape == b.shape and np.array_equal(a.view(np.uint32), b.view(np.uint32))


def compare(args):
    expected, sems = [], []
    for path in args.inputs:
        first = expected[-1]["episode_id"] + 1 if expected else 0
        if args.format == "lire-pickle":
            eps, sem = lire_expected(path, first, args.env, args.episode_len)
        elif args.format == "ipl-npz":
            eps, sem = ipl_expected(path, first)
        elif args.format == "d4rl-hdf5":
            eps, sem = d4rl_expected(path, first)
        elif args.format == "minari":
            eps, sem = minari_expected(path, first)
        elif args.format == "mcap":
            eps, sem = mcap_expected(path, first)
        elif args.format == "lerobot":
            eps, sem = lerobot_expected(path, first)
        else:
            raise SystemExit(f"unknown format {args.format}")
        if args.source:
            for e in eps:
                e["source"] = args.source
        expected += eps
        sems.append(sem)
    manifest, index, got = read_store(args.store)
    need(len(got) == len(expected), f"{len(got)} episodes in the store, {len(expected)} expected")
    for g, e in zip(got, expected):
        eid = e["episode_id"]
        need(g["episode_id"] == eid, f"episode id {g['episode_id']}, expected {eid}")
        need(g["source"] == e["source"], f"episode {eid}: source {g['source']!r}, expected {e['source']!r}")
        for k in ("obs", "action", "reward", "next_obs"):
            need(bits_equal(g[k], e[k]), f"episode {eid}: {k} differs from the source")
        for k in ("terminated", "truncated"):
            need(np.array_equal(g[k], e[k]), f"episode {eid}: {k} {np.flatnonzero(g[k])} expected {np.flatnonzero(e[k])}")
        need((g["success"] is None) == (e["success"] is None), f"episode {eid}: success presence differs")
        if e["success"] is not None:
            need(np.array_equal(g["success"], e["success"]), f"episode {eid}: success differs")
    for m, e in zip(index, expected):
        r = float(np.sum(e["reward"].astype(np.float64)))
        need(abs(m["return"] - r) <= 1e-9 * max(1.0, abs(r)), f"episode {m['episode_id']}: return {m['return']} expected {r}")
        need(m["length"] == len(e["reward"]), "length differs")
        succ = None if e["success"] is None else bool(e["success"].any())
        need(m["success"] == succ, f"episode {m['episode_id']}: index success {m['success']} expected {succ}")
    all_obs = np.concatenate([e["obs"] for e in expected]).astype(np.float64)
    need(manifest["episodes"] == len(expected) and manifest["transitions"] == len(all_obs), "manifest counts differ")
    need(np.allclose(manifest["obs_mean"], all_obs.mean(0), rtol=1e-9, atol=1e-9), "manifest obs_mean differs")
    need(np.allclose(manifest["obs_std"], all_obs.std(0), rtol=1e-7, atol=1e-9), "manifest obs_std differs")
    if args.format not in ("mcap", "parquet") and not args.skip_sources:
        got_sems = [s.get("boundaries") for s in manifest["sources"]]
        need(got_sems == sems, f"boundary semantics {got_sems}, expected {sems}")
        for s, p in zip(manifest["sources"], args.inputs):
            need(len(s["sha256"]) == 64, "source sha256 missing")
    print(f"ok: {len(expected)} episodes, {len(all_obs)} transitions equal ({', '.join(sems)})")


def engines(args):
    store = Path(args.store)
    if store.is_file():
        manifest, index, eps = read_mcap_store(store)
        print(f"ok: mcap reader decoded {len(eps)} episodes")
        return
    import duckdb
    import polars as pl
    import pyarrow.parquet as pq

    manifest, index, eps = read_parquet_store(store)
    glob = str(store / "transitions" / "*.parquet")
    reward_sum = float(np.sum(np.concatenate([e["reward"] for e in eps]).astype(np.float64)))
    obs_sum = float(np.sum(np.concatenate([e["obs"] for e in eps]).astype(np.float64)))
    # polars
    df = pl.read_parquet(glob)
    need(df.height == manifest["transitions"], f"polars reads {df.height} rows")
    need(df["obs"].dtype == pl.Array(pl.Float32, manifest["obs_dim"]), f"polars obs dtype {df['obs'].dtype}")
    per_ep = df.group_by("episode_id").agg(pl.len().alias("n")).sort("episode_id")
    need(per_ep["n"].to_list() == [m["length"] for m in index], "polars episode lengths differ from the index")
    need(abs(df["reward"].cast(pl.Float64).sum() - reward_sum) < 1e-6 * max(1, abs(reward_sum)), "polars reward sum differs")
    polars_obs = df.select(pl.col("obs").arr.sum()).to_series().cast(pl.Float64).sum()
    need(abs(polars_obs - obs_sum) < 1e-3 * max(1, abs(obs_sum)), "polars obs sum differs")
    # duckdb
    con = duckdb.connect()
    n, rsum, eps_n = con.execute(f"select count(*), sum(reward::double), count(distinct episode_id) from read_parquet('{glob}')").fetchone()
    need(n == manifest["transitions"] and eps_n == manifest["episodes"], f"duckdb reads {n} rows / {eps_n} episodes")
    need(abs(rsum - reward_sum) < 1e-6 * max(1, abs(reward_sum)), "duckdb reward sum differs")
    first = con.execute(f"select obs from read_parquet('{glob}') order by episode_id, step limit 1").fetchone()[0]
    need(np.array_equal(np.array(first, F32), eps[0]["obs"][0]), "duckdb first obs differs")
    idx = con.execute(f"select count(*), sum(length) from read_parquet('{store / 'episodes.parquet'}')").fetchone()
    need(idx == (manifest["episodes"], manifest["transitions"]), f"duckdb episode index {idx}")
    # pyarrow dataset API with a filter on episode_id (row-group statistics)
    t = pq.read_table(store / "transitions", filters=[("episode_id", "=", index[-1]["episode_id"])])
    need(t.num_rows == index[-1]["length"], "pyarrow filtered read differs")
    print(f"ok: pyarrow, polars and duckdb agree on {manifest['episodes']} episodes / {manifest['transitions']} transitions")


def export_ends(e):
    """An episode's (terminals, timeouts) as the exports write them: an end with neither flag
    set becomes a time-limit end."""
    term, tout = e["terminated"].copy(), e["truncated"].copy()
    if not term[-1] and not tout[-1]:
        tout[-1] = True
    return term, tout


def check_export(args):
    manifest, index, eps = read_store(args.store)
    has_success = any(e["success"] is not None for e in eps)
    succ_of = lambda e: e["success"] if e["success"] is not None else np.zeros(len(e["reward"]), bool)
    cat = lambda k: np.concatenate([e[k] for e in eps])
    ends = [export_ends(e) for e in eps]
    path = Path(args.export)
    if args.format == "d4rl-hdf5":
        import h5py

        with h5py.File(path, "r") as f:
            # the keys and dtypes CORL's and d3rlpy's loaders read
            d = {k: f[k][()] for k in ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")}
            need(("infos" in f and "success" in f["infos"]) == has_success, "infos/success presence differs from the store's success flags")
            if has_success:
                d["success"] = f["infos"]["success"][()]
        for k, (store_key, dt) in {"observations": ("obs", F32), "actions": ("action", F32), "rewards": ("reward", F32), "next_observations": ("next_obs", F32)}.items():
            need(d[k].dtype == dt, f"{k} has dtype {d[k].dtype}, expected {dt}")
            need(bits_equal(d[k], cat(store_key)), f"{k} differs from the store")
        for k, want in (("terminals", np.concatenate([t for t, _ in ends])), ("timeouts", np.concatenate([u for _, u in ends]))):
            need(d[k].dtype == bool and np.array_equal(d[k], want), f"{k} differs from the store's episode ends")
        if has_success:
            need(np.array_equal(d["success"], np.concatenate([succ_of(e) for e in eps])), "infos/success differs")
    elif args.format == "lire-pickle":
        with open(path, "rb") as f:
            d = pickle.load(f)
        want_keys = {"observations", "actions", "next_observations", "rewards", "dones", "timeouts"} | ({"success"} if has_success else set())
        need(set(d) == want_keys, f"keys {sorted(d)}, expected {sorted(want_keys)}")
        for k, store_key in {"observations": "obs", "actions": "action", "rewards": "reward", "next_observations": "next_obs"}.items():
            need(isinstance(d[k], np.ndarray) and d[k].dtype == F32, f"{k} is not a float32 numpy array")
            need(bits_equal(d[k], cat(store_key)), f"{k} differs from the store")
        need(np.array_equal(d["dones"], np.concatenate([t for t, _ in ends]).astype(F32)), "dones are not the store's terminations")
        need(np.array_equal(d["timeouts"], np.concatenate([u for _, u in ends]).astype(F32)), "timeouts are not the store's other episode ends")
        if has_success:
            need(d["success"].dtype == bool and np.array_equal(d["success"], np.concatenate([succ_of(e) for e in eps])), "success differs")
    elif args.format == "minari":
        import os

        meta = json.loads((path / "data" / "metadata.json").read_text())
        dataset_id = meta["dataset_id"]
        namespace = dataset_id.rsplit("/", 1)[0] if "/" in dataset_id else None
        need(path.name == dataset_id.rsplit("/", 1)[-1], f"directory {path.name} does not match dataset_id {dataset_id}")
        root = path.parent.parent if namespace else path.parent
        os.environ["MINARI_DATASETS_PATH"] = str(root)
        import minari

        ds = minari.load_dataset(dataset_id)
        need(ds.total_episodes == len(eps) and ds.total_steps == sum(len(e["reward"]) for e in eps), f"minari sees {ds.total_episodes} episodes / {ds.total_steps} steps")
        need(ds.observation_space.shape == (manifest["obs_dim"],) and ds.action_space.shape == (manifest["action_dim"],), "spaces differ")
        for e, (term, tout), got in zip(eps, ends, ds.iterate_episodes()):
            eid = e["episode_id"]
            o = np.concatenate([e["obs"], e["next_obs"][-1:]])
            need(bits_equal(got.observations.astype(F32), o), f"episode {eid}: observations differ")
            need(bits_equal(got.actions.astype(F32), e["action"]), f"episode {eid}: actions differ")
            need(got.rewards.dtype == np.float64 and np.array_equal(got.rewards, e["reward"].astype(np.float64)), f"episode {eid}: rewards differ")
            need(np.array_equal(got.terminations, term) and np.array_equal(got.truncations, tout), f"episode {eid}: terminations/truncations differ")
            if has_success:
                need(np.array_equal(got.infos["success"], np.r_[False, succ_of(e)]), f"episode {eid}: infos/success differs")
        sampled = ds.sample_episodes(min(2, len(eps)))
        need(len(sampled) == min(2, len(eps)), "sample_episodes failed")
    else:
        raise SystemExit(f"unknown export format {args.format}")
    print(f"ok: {args.format} export holds the store's {len(eps)} episodes")


def content_hash(manifest, eps):
    """The store's content hash, written from the layout pbrl_store::content documents."""
    import hashlib
    import struct
    h = hashlib.sha256()
    h.update(b"pbrl-content-1")
    h.update(struct.pack("<II", manifest["obs_dim"], manifest["action_dim"]))
    for e in eps:
        n = len(e["reward"])
        src = e["source"].encode()
        h.update(struct.pack("<QI", e["episode_id"], len(src)) + src + struct.pack("<I", n))
        for k in ("obs", "action", "reward", "next_obs"):
            h.update(np.ascontiguousarray(e[k], dtype="<f4").tobytes())
        for k in ("terminated", "truncated"):
            h.update(np.asarray(e[k], bool).astype(np.uint8).tobytes())
        succ, states, frames = e.get("success"), e.get("sim_state"), e.get("frames")
        h.update(b"\0" if succ is None else b"\1" + np.asarray(succ, bool).astype(np.uint8).tobytes())
        h.update(b"\0" if states is None else b"\1" + np.ascontiguousarray(states, dtype="<f4").tobytes())
        if frames is None:
            h.update(b"\0")
        else:
            h.update(b"\1")
            for f in frames:
                h.update(struct.pack("<I", len(f)) + bytes(f))
    return h.hexdigest()


def check_content_hash(args):
    manifest, _, eps = read_store(args.store)
    got = content_hash(manifest, eps)
    recorded = manifest.get("content_sha256")
    need(recorded is None or recorded == got, f"content hash {got}, the manifest records {recorded}")
    print(got)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("compare")
    c.add_argument("--store", required=True)
    c.add_argument("--format", required=True)
    c.add_argument("--env")
    c.add_argument("--source")
    c.add_argument("--episode-len", type=int)
    c.add_argument("--skip-sources", action="store_true")
    c.add_argument("inputs", nargs="+")
    e = sub.add_parser("engines")
    e.add_argument("--store", required=True)
    h = sub.add_parser("content-hash")
    h.add_argument("--store", required=True)
    x = sub.add_parser("export")
    x.add_argument("--store", required=True)
    x.add_argument("--format", required=True)
    x.add_argument("export")
    args = ap.parse_args()
    try:
        {"compare": compare, "engines": engines, "content-hash": check_content_hash, "export": check_export}[args.cmd](args)
    except Mismatch as m:
        print(f"mismatch: {m}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
