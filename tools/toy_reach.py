#!/usr/bin/env python3
"""A 1-D reaching task with a known optimum, for the "PVO learns" test.

    toy_reach.py data OUT.pkl [--episodes N] [--seed S]   # LiRE-format pickle of mixed-policy data
    toy_reach.py eval RUN_DIR [--episodes N]             # mean return of the exported policy
    toy_reach.py optimal                                 # mean return of the optimal policy

State s in [-1, 1] (obs = [s, 1]), action a in [-1, 1], s' = clip(s + 0.1 a, -1, 1),
reward r = 1 - |s' - 0.6| / 1.6 in [0, 1], 40 steps from s0 ~ U[-1, 0]. The optimal policy
moves at full speed towards 0.6 and stops there. The data mixes a noisy expert (30 %) with
uniform random actions (70 %), so behaviour cloning learns a poor average while a method that
weights actions by their value can recover the expert.
"""
import argparse
import json
import pickle
import sys

import numpy as np

from numpy_nets import forward, load_safetensors, sub_network

T, GOAL, STEP = 40, 0.6, 0.1


def step(s, a):
    s2 = np.clip(s + STEP * np.clip(a, -1, 1), -1, 1)
    return s2, 1.0 - abs(s2 - GOAL) / 1.6


def expert(s):
    return float(np.clip((GOAL - s) / STEP, -1, 1))


def starts(n, seed):
    return np.random.default_rng(seed).uniform(-1, 0, n)


def rollout(policy, s0):
    s, ret = s0, 0.0
    for _ in range(T):
        s, r = step(s, policy(s))
        ret += r
    return ret


def data(out, episodes, seed):
    rng = np.random.default_rng(seed)
    obs, act, nxt, rew = [], [], [], []
    for e in range(episodes):
        s = rng.uniform(-1, 0)
        good = rng.uniform() < 0.3
        for t in range(T):
            a = np.clip(expert(s) + rng.normal(0, 0.3), -1, 1) if good else rng.uniform(-1, 1)
            s2, r = step(s, a)
            obs.append([s, 1.0]); act.append([a]); nxt.append([s2, 1.0]); rew.append(r)
            s = s2
    d = dict(observations=np.array(obs, np.float32), actions=np.array(act, np.float32),
             next_observations=np.array(nxt, np.float32), rewards=np.array(rew, np.float32),
             dones=np.zeros(len(rew), np.float32))
    d["dones"][T - 1::T] = 1
    pickle.dump(d, open(out, "wb"), protocol=4)


def load_policy(run):
    spec = json.load(open(f"{run}/policy.json"))
    mean = sub_network(load_safetensors(f"{run}/policy.safetensors"), "mean")
    mu, sd = np.array(spec["obs_mean"]), np.array(spec["obs_std"]) + spec["obs_std_eps"]

    def pi(s):
        h = ((np.array([s, 1.0]) - mu) / sd).astype(np.float32)
        return float(np.tanh(forward(mean, h)[0][0]))
    return pi


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("cmd", choices=["data", "eval", "optimal"])
    ap.add_argument("path", nargs="?")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    if a.cmd == "data":
        data(a.path, a.episodes, a.seed)
    elif a.cmd == "eval":
        pi = load_policy(a.path)
        print(np.mean([rollout(pi, s0) for s0 in starts(a.episodes, 12345)]))
    else:
        print(np.mean([rollout(expert, s0) for s0 in starts(a.episodes, 12345)]))


if __name__ == "__main__":
    main()
