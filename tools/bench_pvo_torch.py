#!/usr/bin/env python3
"""The PyTorch baseline of the PVO step benchmark: the same step as pbrl-learn's
`Pvo::train_step` (paper §3.4, Eqs. 5-7; V -> twin Q by the value alignment loss -> pi by AWR
-> Polyak), written the way a CORL-style PyTorch implementation writes it (nn.Sequential per
network, torch.optim.Adam, one forward per twin), at the paper's batch: 256 transitions +
16 pairs x 2 x 25 steps, Q/V/pi 3x256, obs 39, action 4.

    tools/.venv-torch/bin/python tools/bench_pvo_torch.py [STEPS] [THREADS]
    tools/.venv-torch/bin/python tools/bench_pvo_torch.py serve [THREADS]

Prints one JSON line: {"steps_per_second": ..., "ms_per_step": ..., "threads": ...}.
`serve` prints `ready` after the warm-up, then answers each `step` read from stdin with the
seconds per step over 10 steps (tools/bench_pvo.py interleaves it with the Rust bench).
"""
import json
import sys
import time

import torch
from torch import nn

SERVE = len(sys.argv) > 1 and sys.argv[1] == "serve"
STEPS = 0 if SERVE else int(sys.argv[1]) if len(sys.argv) > 1 else 300
THREADS = int(sys.argv[2]) if len(sys.argv) > 2 else 2
torch.set_num_threads(THREADS)
torch.manual_seed(0)
OD, AD, H, B, P, L = 39, 4, [256, 256, 256], 256, 16, 25
GAMMA, EXPECTILE, BETA, LR, TAU = 0.99, 0.7, 10.0, 3e-4, 0.005


def mlp(i, o):
    dims, layers = [i] + H, []
    for a, b in zip(dims[:-1], dims[1:]):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers, nn.Linear(dims[-1], o))


q1, q2, v, mean = mlp(OD + AD, 1), mlp(OD + AD, 1), mlp(OD, 1), mlp(OD, AD)
qt1, qt2 = mlp(OD + AD, 1), mlp(OD + AD, 1)
qt1.load_state_dict(q1.state_dict())
qt2.load_state_dict(q2.state_dict())
for p in list(qt1.parameters()) + list(qt2.parameters()):
    p.requires_grad_(False)
log_std = nn.Parameter(torch.zeros(AD))
opt_q = torch.optim.Adam(list(q1.parameters()) + list(q2.parameters()), lr=LR)
opt_v = torch.optim.Adam(v.parameters(), lr=LR)
opt_pi = torch.optim.Adam(list(mean.parameters()) + [log_std], lr=LR)

s, a = torch.randn(B, OD), torch.rand(B, AD) * 2 - 1
ps, pa, pn = torch.randn(P, 2, L, OD), torch.rand(P, 2, L, AD) * 2 - 1, torch.randn(P, 2, L, OD)
nd, rh = torch.ones(P, 2, L), torch.rand(P, 2, L)


def step():
    sa = torch.cat([s, a], -1)
    with torch.no_grad():
        q_t = torch.minimum(qt1(sa), qt2(sa)).squeeze(-1)
    u = q_t - v(s).squeeze(-1)
    v_loss = (torch.abs(EXPECTILE - (u < 0).float()) * u ** 2).mean()
    opt_v.zero_grad()
    v_loss.backward()
    opt_v.step()

    with torch.no_grad():
        v_next = v(pn).squeeze(-1)
    x = torch.cat([ps, pa], -1)
    ret_gap = rh.sum(-1)[:, 0] - rh.sum(-1)[:, 1]
    q_loss = 0.0
    for q in (q1, q2):
        rqv = (q(x).squeeze(-1) - GAMMA * v_next * nd).sum(-1)
        q_loss = q_loss + (((rqv[:, 0] - rqv[:, 1]) - ret_gap) ** 2).mean()
    opt_q.zero_grad()
    q_loss.backward()
    opt_q.step()

    with torch.no_grad():
        w = torch.exp(BETA * (q_t - v(s).squeeze(-1))).clamp(max=100.0)
    logp = torch.distributions.Normal(torch.tanh(mean(s)), log_std.exp()).log_prob(a).sum(-1)
    pi_loss = -(w * logp).mean()
    opt_pi.zero_grad()
    pi_loss.backward()
    opt_pi.step()

    with torch.no_grad():
        for t, q in ((qt1, q1), (qt2, q2)):
            for pt, pq in zip(t.parameters(), q.parameters()):
                pt.mul_(1 - TAU).add_(pq, alpha=TAU)
    return v_loss.item(), q_loss.item(), pi_loss.item()


for _ in range(20):
    step()
def chunk():
    t0 = time.perf_counter()
    for _ in range(10):
        step()
    return (time.perf_counter() - t0) / 10


if SERVE:
    print("ready", flush=True)
    for line in sys.stdin:
        if line.strip() != "step":
            sys.exit(f"bench_pvo_torch serve: unknown command {line.strip()!r} (step)")
        print(chunk(), flush=True)
    sys.exit(0)

# Timed in chunks of 10 steps; the median chunk is the figure, as in the Rust bench.
chunks = [chunk() for _ in range((STEPS + 9) // 10)]
dt = sorted(chunks)[len(chunks) // 2]
print(json.dumps({"steps_per_second": 1 / dt, "ms_per_step": dt * 1e3, "threads": THREADS, "torch": torch.__version__}))
