#!/usr/bin/env python3
"""Reference of one reward-model training step, computed with numpy in float64, written to
fixtures/learn/reward_step.json for the parity test of pbrl-learn (tests/reward_parity.rs).

    tools/.venv/bin/python tools/reward_reference.py

A member is x -> relu(W0 x + b0) -> relu(W1 x + b1) -> W2 x + b2 -> tanh, summed over a
segment's steps; the loss is Bradley-Terry with soft labels (paper Eq. 1, Table 7), the
step is Adam (lr 1e-3, betas 0.9/0.999, eps 1e-8, PyTorch's formula). The forward and
backward passes are written out by hand here, independently of libtorch's autograd.
"""
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
rng = np.random.default_rng(7)
B, L, D, H = 4, 3, 5, 8
dims = [D, H, H, 1]
W = [rng.normal(0, 0.5, size=(o, i)) for i, o in zip(dims[:-1], dims[1:])]
b = [rng.normal(0, 0.1, size=o) for o in dims[1:]]
W = [w.astype(np.float32).astype(np.float64) for w in W]
b = [v.astype(np.float32).astype(np.float64) for v in b]
x = rng.normal(0, 1, size=(B, 2, L, D)).astype(np.float32).astype(np.float64)
y = np.array([1.0, 0.0, 0.5, 1.0])

# forward
h = x.reshape(-1, D)
acts, pre = [h], []
for k in range(3):
    z = h @ W[k].T + b[k]
    pre.append(z)
    h = np.maximum(z, 0) if k < 2 else z
    acts.append(h)
r = np.tanh(h[:, 0])
S = r.reshape(B, 2, L).sum(-1)
m = S.max(-1, keepdims=True)
logp = S - m - np.log(np.exp(S - m).sum(-1, keepdims=True))
t = np.stack([1 - y, y], -1)
loss = -(t * logp).sum(-1).mean()

# backward
dS = (np.exp(logp) - t) / B
dr = np.repeat(dS[:, :, None], L, axis=2).reshape(-1)
dz = (dr * (1 - r ** 2))[:, None]
gW, gb = [None] * 3, [None] * 3
for k in (2, 1, 0):
    gW[k] = dz.T @ acts[k]
    gb[k] = dz.sum(0)
    if k > 0:
        dz = (dz @ W[k]) * (pre[k - 1] > 0)

# Adam, first step: m_hat = g, v_hat = g^2
lr, eps = 1e-3, 1e-8
newW = [w - lr * g / (np.abs(g) + eps) for w, g in zip(W, gW)]
newb = [v - lr * g / (np.abs(g) + eps) for v, g in zip(b, gb)]

out = {
    "dims": dims, "segment_len": L, "pairs": B, "lr": lr,
    "x": x.reshape(-1).tolist(), "y": y.tolist(),
    "weights": {f"l{k}.weight": W[k].tolist() for k in range(3)} | {f"l{k}.bias": b[k].tolist() for k in range(3)},
    "loss": float(loss),
    "updated": {f"l{k}.weight": newW[k].tolist() for k in range(3)} | {f"l{k}.bias": newb[k].tolist() for k in range(3)},
}
path = ROOT / "fixtures" / "learn" / "reward_step.json"
path.write_text(json.dumps(out))
print(f"wrote {path}: loss {loss:.6f}")
