#!/usr/bin/env python3
"""numpy reference of the Preference Transformer (docs/agents/preference-transformer.md §6),
written from the spec, not from the Rust code: a tiny model's weights (named as pbrl's
VarStore names them), a batch of pairs, and what one training step must give, into
fixtures/learn/pt_step.json, which crates/pbrl-learn/tests/pt_parity.rs checks:

  python tools/pt_reference.py [OUT]

* the segment scores S and the Bradley-Terry loss (float64 here);
* every parameter's gradient, by central finite differences of that loss;
* the weights after one AdamW step (torch's decoupled form, bias-corrected moments, at the
  schedule's first learning rate);
* the relabelled r̂ of every step of a short episode: r̂ at the last position of the
  left-padded window ending at that step (timestep 0 and masked for padding).
"""
import json
import sys

import numpy as np

D, H, P, T, DS, DA, B, MAXT, WINDOW = 8, 2, 4, 5, 3, 2, 3, 8, 4
LR, WD, EPS = 1e-4, 1e-4, 1e-8
MASKED = -1e4


def init(rng):
    w = {}
    dense = lambda name, i, o: w.update({f"{name}.weight": rng.normal(0, 1 / np.sqrt(i), (o, i)), f"{name}.bias": rng.normal(0, 0.1, o)})
    norm = lambda name: w.update({f"{name}.weight": 1 + rng.normal(0, 0.1, D), f"{name}.bias": rng.normal(0, 0.1, D)})
    dense("embed_state", DS, D)
    dense("embed_action", DA, D)
    w["embed_timestep.weight"] = rng.normal(0, 1 / np.sqrt(D), (MAXT + 1, D))
    norm("ln_in")
    norm("block0.ln1")
    dense("block0.qkv", D, 3 * D)
    dense("block0.proj", D, D)
    norm("block0.ln2")
    dense("block0.fc1", D, 4 * D)
    dense("block0.fc2", 4 * D, D)
    norm("ln_f")
    dense("pref", D, 2 * P + 1)
    return w


def layer_norm(x, g, b):
    mu = x.mean(-1, keepdims=True)
    var = ((x - mu) ** 2).mean(-1, keepdims=True)
    return (x - mu) / np.sqrt(var + 1e-5) * g + b


def softmax(x):
    x = x - x.max(-1, keepdims=True)
    e = np.exp(x)
    return e / e.sum(-1, keepdims=True)


def forward(w, s, a, tau, m):
    """One segment: s [T, DS], a [T, DA], tau [T] int, m [T] -> (z [T], r [T])."""
    lin = lambda name, x: x @ w[f"{name}.weight"].T + w[f"{name}.bias"]
    e_s = lin("embed_state", s) + w["embed_timestep.weight"][tau]
    e_a = lin("embed_action", a) + w["embed_timestep.weight"][tau]
    t = len(s)
    x = np.zeros((2 * t, D))
    x[0::2], x[1::2] = e_a, e_s  # (a_1, s_1, ..., a_T, s_T)
    x = layer_norm(x, w["ln_in.weight"], w["ln_in.bias"])
    tok = np.repeat(m, 2)
    c = np.where(np.tril(np.ones((2 * t, 2 * t))) > 0, 0.0, MASKED) + (1 - tok)[None, :] * MASKED
    u = layer_norm(x, w["block0.ln1.weight"], w["block0.ln1.bias"])
    qkv = lin("block0.qkv", u)
    dh = D // H
    heads = []
    for h in range(H):
        q = qkv[:, h * dh:(h + 1) * dh]
        k = qkv[:, D + h * dh:D + (h + 1) * dh]
        v = qkv[:, 2 * D + h * dh:2 * D + (h + 1) * dh]
        heads.append(softmax(q @ k.T / np.sqrt(dh) + c) @ v)
    x = x + lin("block0.proj", np.concatenate(heads, -1))
    x = x + lin("block0.fc2", np.maximum(lin("block0.fc1", layer_norm(x, w["block0.ln2.weight"], w["block0.ln2.bias"])), 0))
    x = layer_norm(x, w["ln_f.weight"], w["ln_f.bias"])
    hs = x[1::2]  # state tokens
    out = lin("pref", hs)
    q, k, r = out[:, :P], out[:, P:2 * P], out[:, 2 * P]
    A = softmax(q @ k.T + (1 - m)[None, :] * MASKED)
    return A @ r, r


def score(w, s, a):
    tau, m = np.arange(1, T + 1), np.ones(T)
    z, _ = forward(w, s, a, tau, m)
    return z.mean()


def loss(w, batch):
    total = 0.0
    for s0, a0, s1, a1, y in batch:
        S0, S1 = score(w, s0, a0), score(w, s1, a1)
        lse = np.logaddexp(S0, S1)
        total += -((1 - y) * (S0 - lse) + y * (S1 - lse))
    return total / len(batch)


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "fixtures/learn/pt_step.json"
    rng = np.random.default_rng(7)
    w = init(rng)
    batch = [(rng.normal(0, 1, (T, DS)), np.clip(rng.uniform(-1, 1, (T, DA)), -0.999, 0.999),
              rng.normal(0, 1, (T, DS)), np.clip(rng.uniform(-1, 1, (T, DA)), -0.999, 0.999), y)
             for y in (1.0, 0.0, 0.5)]
    L = loss(w, batch)
    grads = {}
    h = 1e-6
    for name, v in w.items():
        g = np.zeros_like(v)
        flat, gf = v.reshape(-1), g.reshape(-1)
        for i in range(flat.size):
            old = flat[i]
            flat[i] = old + h
            up = loss(w, batch)
            flat[i] = old - h
            down = loss(w, batch)
            flat[i] = old
            gf[i] = (up - down) / (2 * h)
        grads[name] = g
    # AdamW, step 1: m̂ = g, v̂ = g², p ← p (1 − lr wd) − lr m̂ / (√v̂ + ε)
    updated = {n: v * (1 - LR * WD) - LR * grads[n] / (np.abs(grads[n]) + EPS) for n, v in w.items()}
    # relabelling: an episode of 6 steps, window 4
    ep_s, ep_a = rng.normal(0, 1, (6, DS)), np.clip(rng.uniform(-1, 1, (6, DA)), -0.999, 0.999)
    relabel = []
    for k in range(6):
        first = max(0, k + 1 - WINDOW)
        n = k + 1 - first
        s = np.zeros((WINDOW, DS)); a = np.zeros((WINDOW, DA)); tau = np.zeros(WINDOW, int); m = np.zeros(WINDOW)
        s[WINDOW - n:], a[WINDOW - n:] = ep_s[first:k + 1], ep_a[first:k + 1]
        tau[WINDOW - n:], m[WINDOW - n:] = np.arange(1, n + 1), 1
        relabel.append(forward(w, s, a, tau, m)[1][-1])
    scores = [[score(w, s0, a0), score(w, s1, a1)] for s0, a0, s1, a1, _ in batch]
    f = {
        "config": {"embd": D, "heads": H, "pref_dim": P, "layers": 1, "max_timestep": MAXT, "window": WINDOW, "lr": LR, "weight_decay": WD, "dropout": 0.0},
        "dims": {"obs": DS, "action": DA, "segment_len": T, "pairs": B},
        "weights": {n: v.tolist() for n, v in w.items()},
        "batch": {"obs_0": [b[0].tolist() for b in batch], "action_0": [b[1].tolist() for b in batch], "obs_1": [b[2].tolist() for b in batch], "action_1": [b[3].tolist() for b in batch], "y": [b[4] for b in batch]},
        "scores": scores,
        "loss": L,
        "grads": {n: g.tolist() for n, g in grads.items()},
        "updated": {n: v.tolist() for n, v in updated.items()},
        "episode": {"obs": ep_s.tolist(), "action": ep_a.tolist(), "reward": relabel},
    }
    with open(out, "w") as fh:
        json.dump(f, fh)
    print(f"wrote {out}: loss {L:.6f}, {sum(v.size for v in w.values())} parameters")


if __name__ == "__main__":
    main()
