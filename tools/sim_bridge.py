#!/usr/bin/env python3
"""Simulator bridge: owns one environment and the scripted experts, driven by the Rust side
over stdin/stdout with a compact binary protocol (all integers and floats little-endian).

Request:  u8 op, u32 n, n payload bytes.
Response: u8 status (0 ok, 1 error), u32 n, n payload bytes (an error's payload is UTF-8).

  op 1 MAKE    payload JSON {"env": "metaworld:TASK-v3" | "dmc:DOMAIN-TASK", "seed": int}
               -> JSON {"obs_dim", "action_dim", "max_steps", "tasks": [expert task names]}
  op 2 RESET   payload u64 seed, u8 randomize -> f32[obs_dim]
               randomize 0: the task's fixed layout (the one the env was made with);
               randomize 1: object/goal layout drawn from the seed (env.seed(seed))
               DMControl: the initial state is always drawn from the seed, exactly as
               suite.load(domain, task, task_kwargs={"random": seed % 2**32}).reset()
  op 3 STEP    payload f32[action_dim] -> f32[obs_dim] obs, f32 reward, u8 success,
               u8 terminated, u8 truncated
  op 4 EXPERT  payload UTF-8 task name -> f32[action_dim]: that task's scripted expert
               acting on the current (full-precision) observation
  op 5 QUIT    -> exits
  op 6 STATE   -> f32[state_dim]: the simulator state now (see below)
  op 7 RENDER  payload u32 width, u32 height, u32 count, u16 n, n bytes camera name (empty:
               the environment's default view), then count * state_dim f32 states
               -> count * height * width * 3 bytes: one RGB frame per state, rows top down
               (no shadows or reflections).
               Needs MUJOCO_GL=egl (or osmesa) in the bridge's environment.

The simulator state (MAKE's "state_layout", a list of [name, length]) is what renders a step
again on a fresh environment: MuJoCo's data.qpos, qvel, act, mocap_pos, mocap_quat, and the
model's body_pos and site_pos (Meta-World moves the task's object and goal in the model at
each reset), plus geom_pos for DeepMind Control (reacher moves its target geom). RENDER
writes each part back (data or model), runs mj_forward and draws the frame; the physics of
the live episode is not touched by STATE.

Actions are in [-1, 1]. A DMControl task whose action spec has another range (quadruped:
[-1, 1.1] and [-0.8, 0.8] joints) gets each action mapped onto it, lo + (a + 1) (hi - lo) / 2,
as dmc2gym does; tasks bounded by [-1, 1] get the action unchanged.

Meta-World success = info["success"]; DMControl has no success (always 0), its flattened
observation is the time step's observation dict in its own key order, a time-limit end is
"truncated" and an end with discount 0 "terminated".

Python writes no store: it only steps the simulator (docs/architecture.md, "The simulator
bridge").
"""
import json
import os
import struct
import sys
import warnings

warnings.filterwarnings("ignore")
os.environ.setdefault("MUJOCO_GL", "disable")  # no GL context unless asked (RENDER needs egl)

DATA_PARTS = ("qpos", "qvel", "act", "mocap_pos", "mocap_quat")


def mj_structs(b):
    """The raw MjModel and MjData of the bridge's environment."""
    if b.dmc is not None:
        return b.dmc.physics.model.ptr, b.dmc.physics.data.ptr
    return b.env.unwrapped.model, b.env.unwrapped.data


def state_parts(b):
    return list(DATA_PARTS) + (["body_pos", "geom_pos", "site_pos"] if b.dmc is not None else ["body_pos", "site_pos"])


def get_state(b):
    import numpy as np

    m, d = mj_structs(b)
    return np.concatenate([np.asarray(getattr(d if p in DATA_PARTS else m, p), dtype=np.float64).ravel() for p in state_parts(b)])


def state_layout(b):
    m, d = mj_structs(b)
    return [[p, int(getattr(d if p in DATA_PARTS else m, p).size)] for p in state_parts(b)]


def no_shadows(renderer):
    """Shadows and reflections off: on Mesa's software rasteriser they take 60 % of a frame
    (256x192 Meta-World: 77 ms with them, 30 ms without, measured 2026-12-24)."""
    import mujoco

    for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
        renderer.scene.flags[flag] = 0


class Frames:
    """Offscreen renderer over the bridge's model (one per size)."""

    def __init__(self):
        self.renderers = {}

    def render(self, b, width, height, camera, states):
        import mujoco
        import numpy as np

        m, d = mj_structs(b)
        key = (width, height)
        if key not in self.renderers:
            self.renderers[key] = mujoco.Renderer(m, height, width)
        r = self.renderers[key]
        if not camera:
            camera = "corner" if b.dmc is None else (0 if m.ncam > 0 else -1)
        layout = state_layout(b)
        out = []
        for s in states:
            off = 0
            for name, n in layout:
                target = getattr(d if name in DATA_PARTS else m, name)
                target[...] = np.asarray(s[off:off + n], dtype=np.float64).reshape(target.shape)
                off += n
            mujoco.mj_forward(m, d)
            r.update_scene(d, camera=camera)
            no_shadows(r)
            img = r.render()
            if b.dmc is None:
                img = img[::-1]  # Meta-World's cameras look at the scene upside down
            out.append(np.ascontiguousarray(img).tobytes())
        return b"".join(out)


class Bridge:
    def __init__(self):
        self.env = None
        self.dmc = None
        self.dmc_range = None
        self.obs = None
        self.policies = {}

    def make(self, spec):
        env_id = spec["env"]
        family, _, task = env_id.partition(":")
        if family == "dmc":
            return self.make_dmc(task, int(spec.get("seed", 0)))
        if family != "metaworld":
            raise ValueError(f"unsupported environment family '{family}' (metaworld:TASK-v3 and dmc:DOMAIN-TASK are supported)")
        self.dmc = None
        import numpy as np  # noqa: F401
        import metaworld
        from metaworld.policies import ENV_POLICY_MAP

        envs = metaworld.env_dict.ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE
        key = f"{task}-goal-observable"
        if key not in envs:
            raise ValueError(f"unknown Meta-World task '{task}' (expected e.g. drawer-open-v3)")
        self.env = envs[key](seed=int(spec.get("seed", 0)))
        self.fixed_rand_vec = self.env._last_rand_vec.copy()
        self.policy_map = ENV_POLICY_MAP
        self.task = task
        return {
            "obs_dim": int(self.env.observation_space.shape[0]),
            "action_dim": int(self.env.action_space.shape[0]),
            "max_steps": int(self.env.max_path_length),
            "tasks": sorted(ENV_POLICY_MAP.keys()),
            "state_kind": "mujoco-metaworld",
            "state_layout": state_layout(self),
        }

    def make_dmc(self, name, seed):
        import numpy as np
        from dm_control import suite

        domain, _, task = name.partition("-")
        if (domain, task) not in suite.ALL_TASKS:
            raise ValueError(f"unknown DeepMind Control task '{name}' (expected DOMAIN-TASK, e.g. cheetah-run)")
        self.dmc = suite.load(domain, task, task_kwargs={"random": seed})
        spec = self.dmc.action_spec()
        lo, hi = np.broadcast_to(spec.minimum, spec.shape).astype(np.float64), np.broadcast_to(spec.maximum, spec.shape).astype(np.float64)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise ValueError(f"{name}: its actions have no finite range ({spec.minimum} .. {spec.maximum})")
        # the agents act in [-1, 1]; another range (quadruped: [-1, 1.1], [-0.8, 0.8]) is
        # reached by the affine map dmc2gym uses, and [-1, 1] itself is left untouched
        self.dmc_range = None if (np.all(lo == -1.0) and np.all(hi == 1.0)) else (lo, hi)
        ts = self.dmc.reset()
        self.policy_map = {}
        return {
            "obs_dim": int(self.flat(ts.observation).shape[0]),
            "action_dim": int(spec.shape[0]),
            "max_steps": int(round(self.dmc._step_limit)),
            "tasks": [],
            "state_kind": "mujoco-dm_control",
            "state_layout": state_layout(self),
        }

    @staticmethod
    def flat(observation):
        import numpy as np

        return np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in observation.values()])

    def reset(self, seed, randomize):
        if self.dmc is not None:
            import numpy as np

            self.dmc.task._random = np.random.RandomState(seed % 2**32)
            self.obs = self.flat(self.dmc.reset().observation)
            return self.obs
        # Meta-World ignores reset(seed=); the layout comes from its frozen or seeded rand_vec.
        if randomize:
            self.env._freeze_rand_vec = False
            self.env.seeded_rand_vec = True
            self.env.seed(seed)
        else:
            self.env._freeze_rand_vec = True
            self.env._last_rand_vec = self.fixed_rand_vec.copy()
        self.obs, _ = self.env.reset()
        return self.obs

    def step(self, action):
        import numpy as np

        if self.dmc is not None:
            action = np.asarray(action, dtype=np.float64)
            if self.dmc_range is not None:
                lo, hi = self.dmc_range
                action = lo + (action + 1.0) * 0.5 * (hi - lo)
            ts = self.dmc.step(action)
            self.obs = self.flat(ts.observation)
            end = ts.last()
            terminated = bool(end and ts.discount == 0.0)
            return self.obs, float(ts.reward or 0.0), False, terminated, bool(end and not terminated)

        obs, reward, terminated, truncated, info = self.env.step(np.asarray(action, dtype=np.float32))
        self.obs = obs
        return obs, float(reward), bool(info.get("success", 0.0) >= 1.0), bool(terminated), bool(truncated)

    def expert(self, task):
        if task not in self.policies:
            if self.dmc is not None:
                raise ValueError("DeepMind Control tasks have no scripted expert")
            if task not in self.policy_map:
                raise ValueError(f"no scripted expert for '{task}'")
            self.policies[task] = self.policy_map[task]()
        return self.policies[task].get_action(self.obs)


def main():
    inp = sys.stdin.buffer
    out = sys.stdout.buffer
    b = Bridge()
    frames = Frames()

    def reply(status, payload):
        out.write(struct.pack("<BI", status, len(payload)))
        out.write(payload)
        out.flush()

    def f32(a):
        import numpy as np

        return np.asarray(a, dtype="<f4").tobytes()

    while True:
        head = inp.read(5)
        if len(head) < 5:
            return
        op, n = struct.unpack("<BI", head)
        payload = inp.read(n)
        try:
            if op == 1:
                reply(0, json.dumps(b.make(json.loads(payload))).encode())
            elif op == 2:
                seed, randomize = struct.unpack("<QB", payload)
                reply(0, f32(b.reset(seed, bool(randomize))))
            elif op == 3:
                import numpy as np

                obs, r, s, te, tr = b.step(np.frombuffer(payload, dtype="<f4"))
                reply(0, f32(obs) + struct.pack("<fBBB", r, s, te, tr))
            elif op == 4:
                reply(0, f32(b.expert(payload.decode())))
            elif op == 5:
                reply(0, b"")
                return
            elif op == 6:
                reply(0, f32(get_state(b)))
            elif op == 7:
                import numpy as np

                width, height, count, n = struct.unpack("<IIIH", payload[:14])
                camera = payload[14:14 + n].decode()
                dim = sum(k for _, k in state_layout(b))
                states = np.frombuffer(payload[14 + n:], dtype="<f4")
                if states.size != count * dim:
                    raise ValueError(f"RENDER: {states.size} state values for {count} states of {dim}")
                if not (16 <= width <= 4096 and 16 <= height <= 4096):
                    raise ValueError(f"RENDER: frame size {width}x{height} outside 16..4096")
                reply(0, frames.render(b, width, height, camera, states.reshape(count, dim)))
            else:
                reply(1, f"unknown op {op}".encode())
        except ModuleNotFoundError as e:
            reply(1, f"Python package missing in the bridge's environment: {e.name} (run tools/setup.sh)".encode())
        except Exception as e:  # the Rust side turns this into a one-line error
            reply(1, f"{type(e).__name__}: {e}".encode())


if __name__ == "__main__":
    main()
