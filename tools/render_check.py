#!/usr/bin/env python3
"""Checks a clip that `pbrl-data label` rendered from a store's recorded simulator states
against frames rendered from the live simulation (tests/train/label.rs runs it):

  python tools/render_check.py STORE CANDIDATES CLIP.png [--frames 0,12,24] [--tolerance 2.0]

CLIP.png is item 0's left segment (candidate row 0, segment 0). Independently of pbrl's
Rust side, this script reads that segment's first recorded state and its actions from the
store (pyarrow), puts the state into a fresh Meta-World environment, steps the physics with
the recorded actions and renders each asked-for step with MuJoCo, so the live frame comes
from the simulation, not from the recorded state of that step. It prints, per step, the mean
absolute pixel difference (0-255) to the clip's frame and the largest qpos gap between the
simulation and the recorded state; it fails when a mean difference exceeds --tolerance, when
a live frame is not closer to its own clip frame than to the clip's first frame, or when the
simulation leaves the recorded trajectory (qpos gap > 1e-3).
"""
import argparse
import json
import os
import struct
import sys
import zlib

os.environ.setdefault("MUJOCO_GL", "egl")
import numpy as np
import pyarrow.dataset as ds
import pyarrow.parquet as pq


def read_png(path):
    """RGB8 PNG to an (h, w, 3) array, by the PNG specification (no imaging library)."""
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    pos, idat, w = 8, b"", None
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            w, h, depth, color = struct.unpack(">IIBB", body[:10])
            assert (depth, color) == (8, 2), f"expected 8-bit RGB, got depth {depth} color type {color}"
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    raw = zlib.decompress(idat)
    stride, bpp = 3 * w, 3
    out = np.zeros((h, stride), dtype=np.uint8)
    prev = np.zeros(stride, dtype=np.int32)
    for y in range(h):
        f = raw[y * (stride + 1)]
        line = np.frombuffer(raw, dtype=np.uint8, count=stride, offset=y * (stride + 1) + 1).astype(np.int32)
        cur = np.zeros(stride, dtype=np.int32)
        if f == 0:
            cur = line
        elif f == 2:
            cur = (line + prev) & 255
        else:  # Sub, Average, Paeth depend on the pixel to the left: byte by byte
            for x in range(stride):
                a = cur[x - bpp] if x >= bpp else 0
                b, c = prev[x], (prev[x - bpp] if x >= bpp else 0)
                if f == 1:
                    p = a
                elif f == 3:
                    p = (a + b) >> 1
                else:
                    pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                    p = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                cur[x] = (line[x] + p) & 255
        out[y] = cur
        prev = cur
    return out.reshape(h, w, 3)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("store")
    ap.add_argument("candidates")
    ap.add_argument("clip")
    ap.add_argument("--frames", default="0,12,24")
    ap.add_argument("--tolerance", type=float, default=2.0)
    args = ap.parse_args()
    manifest = json.load(open(os.path.join(args.store, "manifest.json")))
    layout = manifest["sim_state"]["layout"]
    task = manifest["env"].split(":", 1)[1]
    row = pq.read_table(args.candidates).to_pylist()[0]
    ep, start, length = row["episode_0"], row["start_0"], row["length"]
    t = ds.dataset(os.path.join(args.store, "transitions"), format="parquet").to_table(filter=ds.field("episode_id") == ep).sort_by("step")
    states = np.array(t.column("sim_state").to_pylist(), dtype=np.float32)
    actions = np.array(t.column("action").to_pylist(), dtype=np.float32)
    clip = read_png(args.clip)
    fh = clip.shape[0] // length

    import metaworld
    import mujoco

    env = metaworld.env_dict.ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{task}-goal-observable"](seed=0)
    env.reset()
    m, d = env.unwrapped.model, env.unwrapped.data
    data_parts = {"qpos", "qvel", "act", "mocap_pos", "mocap_quat"}

    def put(s):
        off = 0
        for name, n in layout:
            target = getattr(d if name in data_parts else m, name)
            target[...] = np.asarray(s[off:off + n], dtype=np.float64).reshape(target.shape)
            off += n
        mujoco.mj_forward(m, d)

    put(states[start])
    renderer = mujoco.Renderer(m, fh, clip.shape[1])
    want = sorted(int(x) for x in args.frames.split(","))
    nq = layout[0][1]
    report, ok = [], True
    for k in range(length):
        if k in want:
            renderer.update_scene(d, camera="corner")
            for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
                renderer.scene.flags[flag] = 0  # as the bridge renders clips
            live = renderer.render()[::-1].astype(np.int32)  # the camera looks upside down
            frame = clip[k * fh:(k + 1) * fh].astype(np.int32)
            diff = float(np.abs(live - frame).mean())
            gap = float(np.abs(d.qpos - states[start + k][:nq]).max())
            # and closer to its own frame than to the clip's first one: frames that did not
            # follow the segment (all the first state, say) fail here once the scene moved
            first = float(np.abs(live - clip[:fh].astype(np.int32)).mean())
            report.append({"step": k, "mean_abs_pixel_diff": round(diff, 3), "diff_to_first_frame": round(first, 3), "qpos_gap": gap})
            ok &= diff <= args.tolerance and gap <= 1e-3 and (k == 0 or diff < first)
        env.step(actions[start + k])
    print(json.dumps({"episode": ep, "start": start, "frames": report, "tolerance": args.tolerance}))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
