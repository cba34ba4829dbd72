#!/usr/bin/env python3
"""Writes fixtures/lerobot/pick/ and fixtures/lerobot/video/, small LeRobot v3.0 datasets written by LeRobot's own
writer (LeRobotDataset.create / add_frame / save_episode / finalize of the PyPI package
lerobot-dataset, module `ledataset`), and fixtures/lerobot/pick.json: every frame as it was
fed to the writer, the independent expectation for a reader of the dataset.

    HF_HUB_OFFLINE=1 tools/.venv-lerobot/bin/python tools/make_lerobot_fixture.py
    HF_HUB_OFFLINE=1 tools/.venv-lerobot/bin/python tools/make_lerobot_fixture.py --out /tmp/lr

(tools/.venv-lerobot: `LEROBOT=1 bash tools/setup.sh`, tools/requirements-lerobot.txt.)

The dataset: repo_id "pbrl/pick", 10 fps, robot_type "so100", no videos; 3 episodes of
30, 41 and 27 frames (98 in all), episodes 0 and 2 with the task "pick the red cube",
episode 1 with "pick the blue cube". Features:
  observation.state          float32 (6,)  an SO-100's joint positions (named), a random walk
  action                     float32 (2,)  named dx, dy, uniform in [-1, 1]
  next.reward                float32 (1,)  uniform in [-1, 1], never 0
  next.done                  bool    (1,)  True only at an episode's last frame
  observation.images.wrist   image   (24, 32, 3) uint8: a square moving across a gradient
(plus LeRobot's own timestamp, frame_index, episode_index, index, task_index).
Values come from numpy's default_rng(seed 7) and the script re-runs itself with
PYTHONHASHSEED=0, so every run writes the same bytes (the data parquet's "huggingface"
metadata holds a fingerprint that depends on the output path); the output directory is
deleted and rewritten, and the writer's temporary (by then empty) images/ folder is removed.

video/: repo_id "pbrl/video", 10 fps, 2 episodes of 14 and 9 frames, observation.state
float32 (2,) (the frame index and the episode), action float32 (1,), and the camera
observation.images.top as a `video` feature (24x32, LeRobot's default AV1 encoding by
PyAV/SVT-AV1, both episodes in one MP4 file as v3.0 stores them): frame_image(ep + 3, t, n), a
square crossing a gradient, so neighbouring frames differ.

pick.json: {"episodes": [{"episode_index", "length", "tasks"}...], "frames": [{"episode_index",
"frame_index", "state", "action", "reward", "done"}...]} with the float32 values written out
exactly (as Python floats of the float32 numbers); tools/lerobot_check.py reads a dataset back
into the same shape (plus fps, num_episodes, num_frames, features).
"""
import argparse
import json
import os
import shutil
import sys
from pathlib import Path

# The writer's meta/stats.json lists the features in the order of a Python set of strings
# (compute_stats.aggregate_stats), so the same bytes on every run need a fixed hash seed.
if os.environ.get("PYTHONHASHSEED") != "0":
    os.environ["PYTHONHASHSEED"] = "0"
    os.execv(sys.executable, [sys.executable, *sys.argv])
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
LENGTHS = [30, 41, 27]
TASKS = ["pick the red cube", "pick the blue cube", "pick the red cube"]
H, W = 24, 32
STATE_NAMES = ["shoulder_pan.pos", "shoulder_lift.pos", "elbow_flex.pos", "wrist_flex.pos", "wrist_roll.pos", "gripper.pos"]
FEATURES = {
    "observation.state": {"dtype": "float32", "shape": (6,), "names": STATE_NAMES},
    "action": {"dtype": "float32", "shape": (2,), "names": ["dx", "dy"]},
    "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
    "next.done": {"dtype": "bool", "shape": (1,), "names": None},
    "observation.images.wrist": {"dtype": "image", "shape": (H, W, 3), "names": ["height", "width", "channels"]},
}


def frame_image(ep, t, n):
    """A 6x6 square moving left to right over a vertical gradient tinted per episode."""
    img = np.zeros((H, W, 3), np.uint8)
    img[..., 0] = np.linspace(20, 220, H, dtype=np.uint8)[:, None]
    img[..., 1] = np.linspace(200, 40, W, dtype=np.uint8)[None, :]
    img[..., 2] = 60 * ep
    x = round((W - 6) * t / max(n - 1, 1))
    y = 4 + 3 * ep
    img[y:y + 6, x:x + 6] = (255, 255, 255) if ep != 1 else (0, 0, 255)
    return img


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "fixtures" / "lerobot", help="folder for pick/ and pick.json")
    args = ap.parse_args()

    import datasets
    from ledataset.datasets.lerobot_dataset import LeRobotDataset

    datasets.disable_progress_bars()
    root = args.out / "pick"
    if root.exists():
        shutil.rmtree(root)
    args.out.mkdir(parents=True, exist_ok=True)

    rng = np.random.default_rng(7)
    ds = LeRobotDataset.create(repo_id="pbrl/pick", fps=10, root=root, features=FEATURES, use_videos=False, robot_type="so100")
    frames, episodes = [], []
    for ep, (n, task) in enumerate(zip(LENGTHS, TASKS)):
        state = rng.uniform(-0.5, 0.5, 6).astype(np.float32)
        for t in range(n):
            action = rng.uniform(-1.0, 1.0, 2).astype(np.float32)
            reward = np.float32(rng.uniform(-1.0, 1.0))
            if reward == 0:
                reward = np.float32(0.5)
            done = t == n - 1
            ds.add_frame({
                "observation.state": state.copy(),
                "action": action,
                "next.reward": np.array([reward], np.float32),
                "next.done": np.array([done], bool),
                "observation.images.wrist": frame_image(ep, t, n),
                "task": task,
            })
            frames.append({"episode_index": ep, "frame_index": t, "state": [float(v) for v in state],
                           "action": [float(v) for v in action], "reward": float(reward), "done": done})
            state = (state + 0.05 * rng.standard_normal(6)).astype(np.float32)
        ds.save_episode()
        episodes.append({"episode_index": ep, "length": n, "tasks": [task]})
    ds.finalize()

    # the writer's temporary PNG folder (empty once each episode is embedded in the parquet)
    if (root / "images").exists():
        left = [p for p in (root / "images").rglob("*") if p.is_file()]
        assert not left, f"the writer left images behind: {left[:3]}"
        shutil.rmtree(root / "images")

    (args.out / "pick.json").write_text(json.dumps({"episodes": episodes, "frames": frames}, indent=1) + "\n")
    files = sorted(p for p in root.rglob("*") if p.is_file())
    total = sum(p.stat().st_size for p in files)
    print(f"wrote {root} ({len(files)} files, {total / 1e3:.1f} kB) and {args.out / 'pick.json'}")
    video(args.out / "video")


def video(root):
    """The video dataset (see the module's text)."""
    from ledataset.datasets.lerobot_dataset import LeRobotDataset

    if root.exists():
        shutil.rmtree(root)
    features = {
        "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
        "action": {"dtype": "float32", "shape": (1,), "names": None},
        "observation.images.top": {"dtype": "video", "shape": (H, W, 3), "names": ["height", "width", "channels"]},
    }
    ds = LeRobotDataset.create(repo_id="pbrl/video", fps=10, root=root, features=features, use_videos=True)
    for ep, n in enumerate([14, 9]):
        for t in range(n):
            ds.add_frame({"observation.state": np.array([t, ep], np.float32), "action": np.array([0.1 * t], np.float32),
                          "observation.images.top": frame_image(ep + 3, t, n), "task": "cross the frame"})
        ds.save_episode()
    ds.finalize()
    if (root / "images").exists():
        shutil.rmtree(root / "images")
    files = sorted(p for p in root.rglob("*") if p.is_file())
    for p in files:
        p.chmod(0o644)  # the encoder's temporary file keeps mode 600
    print(f"wrote {root} ({len(files)} files, {sum(p.stat().st_size for p in files) / 1e3:.1f} kB)")


if __name__ == "__main__":
    main()
