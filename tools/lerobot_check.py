#!/usr/bin/env python3
"""Loads a LeRobot dataset folder with LeRobot's own reader (LeRobotDataset of the PyPI
package lerobot-dataset, module `ledataset`, offline) and writes what it read as JSON, in the
shape of fixtures/lerobot/pick.json (tools/make_lerobot_fixture.py):

    tools/.venv-lerobot/bin/python tools/lerobot_check.py DATASET_DIR OUT.json

OUT.json: {"fps", "num_episodes", "num_frames", "features" (meta/info.json's features),
"episodes": [{"episode_index", "length", "tasks"}...], "frames": [{"episode_index",
"frame_index", "state" (observation.state), "action", "reward" (next.reward, or null where
the dataset has none), "done" (next.done, or null)}...]}, frames in the dataset's order.
Used to check that a dataset pbrl writes is one LeRobot loads, with the values pbrl meant.
Exits 1 with a one-line message when the dataset does not load, or when a frame's task does not
resolve to one of its episode's task strings (LeRobot itself loads such a dataset silently).
"""
import argparse
import atexit
import json
import logging
import os
import shutil
import sys
import tempfile
import warnings
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
# `datasets` converts the parquet files into an Arrow cache keyed by file name and time stamp:
# a fresh one per run, so that a rewritten file is never answered from a stale copy
if "HF_DATASETS_CACHE" not in os.environ:
    os.environ["HF_DATASETS_CACHE"] = tempfile.mkdtemp(prefix="lerobot_check-")
    atexit.register(shutil.rmtree, os.environ["HF_DATASETS_CACHE"], True)


class Unfaithful(Exception):
    """LeRobot loaded the dataset but reads something else than the files say."""


def value(item, key, i):
    v = item[key]
    if v is None:  # a feature of info.json that the data files lack reads as None
        raise Unfaithful(f"frame {i} has no {key} (in meta/info.json's features but not in the data files?)")
    return v


def scalar(v):
    """A frame's value of a shape-(1,) feature (a 0-d tensor; a 1-element one in old files)."""
    v = v.tolist()
    return v[0] if isinstance(v, list) else v


def read(root):
    logging.disable(logging.CRITICAL)  # LeRobot's and datasets' log lines: the answer is one line
    warnings.filterwarnings("ignore")
    import datasets
    from ledataset.datasets.lerobot_dataset import LeRobotDataset

    datasets.disable_progress_bars()
    ds = LeRobotDataset(repo_id="pbrl/check", root=root)
    feats = ds.meta.features
    has_reward, has_done = "next.reward" in feats, "next.done" in feats
    episodes = [{"episode_index": int(ep["episode_index"]), "length": ep.get("length"), "tasks": ep.get("tasks")}
                for ep in ds.meta.episodes]
    ep_tasks = {ep["episode_index"]: ep["tasks"] for ep in episodes}
    frames = []
    for i in range(len(ds)):
        item = ds[i]
        ep = int(value(item, "episode_index", i))
        # LeRobot resolves task_index through meta/tasks.parquet's pandas index; without that
        # index it hands out the row number instead of the task string, silently
        task = item["task"]
        if not isinstance(task, str) or (ep_tasks.get(ep) is not None and task not in ep_tasks[ep]):
            raise Unfaithful(f"frame {i}: task_index {int(item['task_index'])} resolves to {task!r}, not one of episode {ep}'s "
                             f"tasks {ep_tasks.get(ep)} (meta/tasks.parquet must have the task strings as its pandas index)")
        frames.append({
            "episode_index": ep,
            "frame_index": int(value(item, "frame_index", i)),
            "state": value(item, "observation.state", i).tolist(),
            "action": value(item, "action", i).tolist(),
            "reward": float(scalar(value(item, "next.reward", i))) if has_reward else None,
            "done": bool(scalar(value(item, "next.done", i))) if has_done else None,
        })
    features = {k: {**ft, "shape": list(ft["shape"])} for k, ft in feats.items()}
    return {"fps": ds.fps, "num_episodes": ds.num_episodes, "num_frames": ds.num_frames, "features": features,
            "episodes": episodes, "frames": frames}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", type=Path, help="the dataset's root folder (with meta/info.json)")
    ap.add_argument("out", type=Path, help="JSON file to write")
    args = ap.parse_args()
    # LeRobotDataset creates a missing root and meta/ and then asks the hub: refuse first
    if not (args.dataset / "meta" / "info.json").is_file():
        sys.exit(f"lerobot_check: {args.dataset} is not a LeRobot dataset (no meta/info.json)")
    try:
        out = read(args.dataset)
    except Unfaithful as e:
        sys.exit(f"lerobot_check: LeRobot loads {args.dataset} but {e}")
    except Exception as e:  # noqa: BLE001 (any failure to load is the answer)
        msg = f"{type(e).__name__}: {' '.join(str(e).split())}"
        if e.__cause__ is not None:  # datasets wraps the Arrow error that says what was wrong
            cause = " ".join(str(e.__cause__).split())
            cause = cause if len(cause) < 300 else f"{cause[:150]} ... {cause[-150:]}"
            msg += f" (from {type(e.__cause__).__name__}: {cause})"
        if "offline mode" in str(e).lower():  # LeRobot asks the hub for any file it misses locally
            msg = "a file LeRobot needs is missing or unreadable, so it asked the hub: " + msg
        sys.exit(f"lerobot_check: LeRobot could not load {args.dataset}: {msg[:800]}")
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(f"{args.dataset}: {out['num_episodes']} episodes, {out['num_frames']} frames, fps {out['fps']} -> {args.out}")


if __name__ == "__main__":
    main()
