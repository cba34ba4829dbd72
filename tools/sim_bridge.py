#!/usr/bin/env python3
"""Simulator bridge: owns one environment and the scripted experts, driven by the Rust side
over stdin/stdout with a compact binary protocol (all integers and floats little-endian).

Request:  u8 op, u32 n, n payload bytes.
Response: u8 status (0 ok, 1 error), u32 n, n payload bytes (an error's payload is UTF-8).

  op 1 MAKE    payload JSON {"env": "metaworld:TASK-v3", "seed": int}
               -> JSON {"obs_dim", "action_dim", "max_steps", "tasks": [expert task names]}
  op 2 RESET   payload u64 seed, u8 randomize -> f32[obs_dim]
               randomize 0: the task's fixed layout (the one the env was made with);
               randomize 1: object/goal layout drawn from the seed (env.seed(seed))
  op 3 STEP    payload f32[action_dim] -> f32[obs_dim] obs, f32 reward, u8 success,
               u8 terminated, u8 truncated
  op 4 EXPERT  payload UTF-8 task name -> f32[action_dim]: that task's scripted expert
               acting on the current (full-precision) observation
  op 5 QUIT    -> exits

Python writes no store: it only steps the simulator (DESIGN.md, "one bridge, two users").
"""
import json
import os
import struct
import sys
import warnings

warnings.filterwarnings("ignore")
os.environ.setdefault("MUJOCO_GL", "egl")


class Bridge:
    def __init__(self):
        self.env = None
        self.obs = None
        self.policies = {}

    def make(self, spec):
        env_id = spec["env"]
        family, _, task = env_id.partition(":")
        if family != "metaworld":
            raise ValueError(f"unsupported environment family '{family}' (metaworld:TASK-v3 is supported)")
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
        }

    def reset(self, seed, randomize):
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

        obs, reward, terminated, truncated, info = self.env.step(np.asarray(action, dtype=np.float32))
        self.obs = obs
        return obs, float(reward), bool(info.get("success", 0.0) >= 1.0), bool(terminated), bool(truncated)

    def expert(self, task):
        if task not in self.policies:
            if task not in self.policy_map:
                raise ValueError(f"no scripted expert for '{task}'")
            self.policies[task] = self.policy_map[task]()
        return self.policies[task].get_action(self.obs)


def main():
    inp = sys.stdin.buffer
    out = sys.stdout.buffer
    b = Bridge()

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
            else:
                reply(1, f"unknown op {op}".encode())
        except ModuleNotFoundError as e:
            reply(1, f"Python package missing in the bridge's environment: {e.name} (run tools/setup.sh)".encode())
        except Exception as e:  # the Rust side turns this into a one-line error
            reply(1, f"{type(e).__name__}: {e}".encode())


if __name__ == "__main__":
    main()
