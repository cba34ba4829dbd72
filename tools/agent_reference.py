#!/usr/bin/env python3
"""References of one gradient step of XQL and TD3+BC (and of APPO and PAC, see appo(), of IPL, see ipl(), and of DPPO's policy, see dppo()), each with its TD critic loss and with the
value alignment loss (paper §5.3), computed with numpy in float64 with hand-written backward
passes and written to fixtures/learn/{xql,td3bc,appo}_step.json for the parity tests of pbrl-learn
(crates/pbrl-learn/tests/agent_parity.rs).

    tools/.venv/bin/python tools/agent_reference.py

XQL (Garg et al. 2023): V by the rescaled Gumbel loss of u = min(Q1', Q2')(s, a) - V(s),
z = min(u / T, clip), m = max(max z, -1), L = mean(e^(z-m) - z e^-m - e^-m); Q by TD towards
r + g (1 - d) V'(s') with the updated V, or by Eq. 6 on segment pairs; pi by AWR as PVO.

TD3+BC (Fujimoto & Gu 2021): target action clip(tanh(mu'(s')) + noise, -1, 1) with the noise
given; critics by TD towards r + g (1 - d) min(Q1', Q2')(s', a'), or by Eq. 6 with
Q(s, a) - g (1 - d) min(Q1', Q2')(s', a') in place of Q - gV; the actor (policy_freq 1 here, so
the first step has one) by -lam mean Q1(s, pi(s)) + mean (pi(s) - a)^2, lam = alpha / mean|Q1|,
with the updated critic; then both Polyak updates. Adam (PyTorch's formula), first step.
"""
import json
from pathlib import Path

import numpy as np

import numpy_nets as nets
from numpy_nets import backward, f32, forward

ROOT = Path(__file__).resolve().parent.parent
OD, AD, H, B, P, L = 3, 2, [5, 5], 4, 2, 3
GAMMA, LR, TAU_T = 0.9, 1e-3, 0.05
EPS = 1e-4  # see tools/pvo_reference.py: tests the maths, not float32 rounding of tiny gradients


def adam1(p, g):
    return nets.adam1(p, g, LR, EPS)


def polyak(target, online):
    return {k: (1 - TAU_T) * target[k] + TAU_T * online[k] for k in target}


def twin_json(q1, q2):
    return {**{f"q1.{k}": x for k, x in nets.lst(q1).items()}, **{f"q2.{k}": x for k, x in nets.lst(q2).items()}}


def batch(rng):
    s, a = f32(rng.normal(size=(B, OD))), f32(rng.uniform(-0.9, 0.9, (B, AD)))
    sn, r = f32(rng.normal(size=(B, OD))), f32(rng.uniform(0, 1, B))
    d = np.ones(B); d[1] = 0.0  # (1 - terminated)
    ps, pa, pn = f32(rng.normal(size=(P, 2, L, OD))), f32(rng.uniform(-1, 1, (P, 2, L, AD))), f32(rng.normal(size=(P, 2, L, OD)))
    nd = np.ones((P, 2, L)); nd[1, 0, 2] = 0.0
    rh = f32(rng.uniform(0, 1, (P, 2, L)))
    return dict(s=s, a=a, sn=sn, r=r, d=d, ps=ps, pa=pa, pn=pn, nd=nd, rh=rh)


def batch_json(b):
    return {"batch_obs": b["s"].ravel().tolist(), "batch_action": b["a"].ravel().tolist(), "batch_next_obs": b["sn"].ravel().tolist(),
            "batch_reward_hat": b["r"].tolist(), "batch_not_done": b["d"].tolist(),
            "pair_obs": b["ps"].ravel().tolist(), "pair_action": b["pa"].ravel().tolist(), "pair_next_obs": b["pn"].ravel().tolist(),
            "pair_not_done": b["nd"].ravel().tolist(), "pair_reward_hat": b["rh"].ravel().tolist()}


def critic_step(q, x, target=None, boot=None, b=None):
    """One Adam step of one critic: TD towards `target` [B], or Eq. 6 with the bootstrap
    term `boot` [P, 2, L] on the pairs of `b`. Returns (loss, new params)."""
    qq, qc = forward(q, x)
    if target is not None:
        diff = qq[:, 0] - target
        return np.mean(diff ** 2), adam1(q, backward(q, qc, (2 * diff / len(diff))[:, None]))
    qq = qq.reshape(P, 2, L)
    rf = (qq - GAMMA * boot * b["nd"]).sum(-1)
    rh = b["rh"].sum(-1)
    dd = (rf[:, 0] - rf[:, 1]) - (rh[:, 0] - rh[:, 1])
    dq = np.zeros((P, 2, L))
    dq[:, 0, :] = (2 * dd / P)[:, None]
    dq[:, 1, :] = (-2 * dd / P)[:, None]
    return np.mean(dd ** 2), adam1(q, backward(q, qc, dq.reshape(-1, 1)))


def awr_step(mu, log_std, s, a, adv, beta):
    """One Adam step of the tanh-Gaussian policy by AWR: w = min(exp(beta adv), 100), loss
    -mean(w log pi(a|s)); returns (loss, new mean network, new log std)."""
    n = len(s)
    wt = np.minimum(np.exp(beta * adv), 100.0)
    f, fc = forward(mu, s)
    mm = np.tanh(f)
    sig = np.exp(log_std)
    zz = (a - mm) / sig
    logp = (-0.5 * zz ** 2 - log_std - 0.5 * np.log(2 * np.pi)).sum(-1)
    pi_loss = -np.mean(wt * logp)
    df = (-(wt / n)[:, None]) * (zz / sig) * (1 - mm ** 2)
    g_log_std = -((wt / n)[:, None] * (zz ** 2 - 1)).sum(0)
    mu = adam1(mu, backward(mu, fc, df))
    return pi_loss, mu, log_std - LR * g_log_std / (np.abs(g_log_std) + EPS)


def xql(va, seed):
    rng = np.random.default_rng(seed)
    # A clip below 0 so that one u/T of the TD case is clipped (gradient 0), while the VA case's
    # largest z is below -1 (the max-normalisation's floor): both branches are exercised.
    TEMP, CLIP, BETA = 0.5, -0.1, 2.0
    dims_q, dims_v, dims_pi = [OD + AD] + H + [1], [OD] + H + [1], [OD] + H + [AD]
    q1, q2, v, mu = nets.init(rng, dims_q), nets.init(rng, dims_q), nets.init(rng, dims_v), nets.init(rng, dims_pi)
    log_std = f32(rng.normal(0, 0.1, AD))
    b = batch(rng)
    init = {"q": twin_json(q1, q2), "v": nets.lst(v), "pi": {**{f"mean.{k}": x for k, x in nets.lst(mu).items()}, "log_std": log_std.tolist()}}
    qt1, qt2 = q1, q2
    s, a = b["s"], b["a"]
    sa = np.concatenate([s, a], 1)
    q_t = np.minimum(forward(qt1, sa)[0], forward(qt2, sa)[0])[:, 0]
    # V: rescaled Gumbel regression
    vv, vc = forward(v, s)
    u = q_t - vv[:, 0]
    z = np.minimum(u / TEMP, CLIP)
    m = max(z.max(), -1.0)
    v_loss = np.mean(np.exp(z - m) - z * np.exp(-m) - np.exp(-m))
    dldu = (np.exp(z - m) - np.exp(-m)) * (u / TEMP < CLIP) / (TEMP * B)
    v = adam1(v, backward(v, vc, (-dldu)[:, None]))
    clipped = int((u / TEMP >= CLIP).sum())
    # Q, with the updated V
    if va:
        boot = forward(v, b["pn"].reshape(-1, OD))[0].reshape(P, 2, L)
        x = np.concatenate([b["ps"], b["pa"]], -1).reshape(-1, OD + AD)
        (l1, q1n), (l2, q2n) = critic_step(q1, x, boot=boot, b=b), critic_step(q2, x, boot=boot, b=b)
    else:
        target = b["r"] + GAMMA * b["d"] * forward(v, b["sn"])[0][:, 0]
        (l1, q1n), (l2, q2n) = critic_step(q1, sa, target=target), critic_step(q2, sa, target=target)
    q_loss = l1 + l2
    # pi: AWR with the updated V
    adv = q_t - forward(v, s)[0][:, 0]
    pi_loss, mu, log_std = awr_step(mu, log_std, s, a, adv, BETA)
    qt1, qt2 = polyak(qt1, q1n), polyak(qt2, q2n)
    return {"obs_dim": OD, "action_dim": AD, "hidden": H, "batch": B, "pairs": P, "segment_len": L, "va": va,
            "gamma": GAMMA, "temperature": TEMP, "max_clip": CLIP, "beta": BETA, "lr": LR, "target_tau": TAU_T, "adam_eps": EPS,
            **batch_json(b), "init": init, "clipped": clipped,
            "losses": {"v": v_loss, "q": q_loss, "pi": pi_loss},
            "after": {"q": twin_json(q1n, q2n), "q_target": twin_json(qt1, qt2), "v": nets.lst(v),
                      "pi": {**{f"mean.{k}": x for k, x in nets.lst(mu).items()}, "log_std": log_std.tolist()}}}


def td3bc(va, seed):
    rng = np.random.default_rng(seed)
    ALPHA, NOISE = 2.5, 0.2
    dims_q, dims_pi = [OD + AD] + H + [1], [OD] + H + [AD]
    q1, q2, mu = nets.init(rng, dims_q), nets.init(rng, dims_q), nets.init(rng, dims_pi)
    b = batch(rng)
    # the smoothing noise, given to the Rust step as it is (its own generator is tested apart)
    noise = f32(np.clip(rng.normal(0, NOISE, (P, 2, L, AD) if va else (B, AD)), -0.5, 0.5))
    init = {"q": twin_json(q1, q2), "pi": {**{f"mean.{k}": x for k, x in nets.lst(mu).items()}, "log_std": [0.0] * AD}}
    qt1, qt2, mut = q1, q2, mu

    def min_target(obs, eps):
        a2 = np.clip(np.tanh(forward(mut, obs)[0]) + eps, -1, 1)
        x = np.concatenate([obs, a2], -1)
        return np.minimum(forward(qt1, x)[0], forward(qt2, x)[0])[:, 0]

    s, a = b["s"], b["a"]
    sa = np.concatenate([s, a], 1)
    q_data = np.minimum(forward(qt1, sa)[0], forward(qt2, sa)[0])[:, 0]
    if va:
        boot = min_target(b["pn"].reshape(-1, OD), noise.reshape(-1, AD)).reshape(P, 2, L)
        x = np.concatenate([b["ps"], b["pa"]], -1).reshape(-1, OD + AD)
        (l1, q1), (l2, q2) = critic_step(q1, x, boot=boot, b=b), critic_step(q2, x, boot=boot, b=b)
    else:
        target = b["r"] + GAMMA * b["d"] * min_target(b["sn"], noise)
        (l1, q1), (l2, q2) = critic_step(q1, sa, target=target), critic_step(q2, sa, target=target)
    q_loss = l1 + l2
    # actor, through the updated Q1
    f, fc = forward(mu, s)
    m = np.tanh(f)
    qa, qc = forward(q1, np.concatenate([s, m], 1))
    lam = ALPHA / np.mean(np.abs(qa[:, 0]))
    bc = np.mean((m - a) ** 2)
    pi_loss = -lam * np.mean(qa[:, 0]) + bc
    _, dx = backward(q1, qc, np.full((B, 1), -lam / B), want_input=True)
    dm = dx[:, OD:] + 2 * (m - a) / (B * AD)
    mu = adam1(mu, backward(mu, fc, dm * (1 - m ** 2)))
    qt1, qt2, mut = polyak(qt1, q1), polyak(qt2, q2), polyak(mut, mu)
    pi_json = lambda p: {**{f"mean.{k}": x for k, x in nets.lst(p).items()}, "log_std": [0.0] * AD}
    return {"obs_dim": OD, "action_dim": AD, "hidden": H, "batch": B, "pairs": P, "segment_len": L, "va": va,
            "gamma": GAMMA, "alpha": ALPHA, "policy_freq": 1, "lr": LR, "target_tau": TAU_T, "adam_eps": EPS,
            **batch_json(b), "noise": noise.ravel().tolist(), "init": init,
            "losses": {"q": q_loss, "pi": pi_loss, "bc": bc, "lambda": lam, "q_mean": float(q_data.mean())},
            "after": {"q": twin_json(q1, q2), "q_target": twin_json(qt1, qt2), "pi": pi_json(mu), "pi_target": pi_json(mut)}}


def appo(squared, seed, bound=None):
    """APPO (l1) or PAC (squared): critics by lam * mean[Q(s, a_pi) - Q(s, a)] + alignment of
    sum_l [Q(s_l, a_l) - g (1 - d) V(s_l+1)] / L on pairs; V towards min Q'(s, a_pi); the SAC actor
    through critic J with the given noise; log alpha; Polyak targets. With bound = (lo, hi) each
    critic (online and target) is lo + (hi - lo) * sigmoid(its network's output)."""
    rng = np.random.default_rng(seed)

    def qf(qi, x):
        """Q(x), the network's cache and dQ/d(output)."""
        y, c = forward(qi, x, SLOPE)
        if bound is None:
            return y, c, np.ones_like(y)
        sg = 1 / (1 + np.exp(-y))
        return bound[0] + (bound[1] - bound[0]) * sg, c, (bound[1] - bound[0]) * sg * (1 - sg)

    LAM, ALPHA0, J, SLOPE = 0.5, 0.2, 1, 0.01
    dims_q, dims_v, dims_pi = [OD + AD] + H + [1], [OD] + H + [1], [OD] + H + [AD]
    q = [nets.init(rng, dims_q), nets.init(rng, dims_q)]
    v, mu = nets.init(rng, dims_v), nets.init(rng, dims_pi)
    log_std = f32(rng.normal(0, 0.1, AD))
    b = batch(rng)
    eps = f32(rng.normal(size=(B, AD)))
    log_alpha = np.log(np.float32(ALPHA0)).astype(np.float64)
    init = {"q": {f"q{i + 1}.{k}": x for i in range(2) for k, x in nets.lst(q[i]).items()}, "v": nets.lst(v),
            "pi": {**{f"mean.{k}": x for k, x in nets.lst(mu).items()}, "log_std": log_std.tolist()}, "alpha": {"log_alpha": [float(log_alpha)]}}
    qt = [dict(x) for x in q]
    s, a = b["s"], b["a"]
    sig = np.exp(log_std)
    a_pi = np.tanh(forward(mu, s)[0] + sig * eps)
    v_next = forward(v, b["pn"].reshape(-1, OD), SLOPE)[0].reshape(P, 2, L) * b["nd"] * GAMMA
    rh = b["rh"].sum(-1)
    drh = rh[:, 0] - rh[:, 1]
    xs_pi, xs_a = np.concatenate([s, a_pi], 1), np.concatenate([s, a], 1)
    xp = np.concatenate([b["ps"], b["pa"]], -1).reshape(-1, OD + AD)
    q_loss, cons_sum, align_sum, new_q = 0.0, 0.0, 0.0, []
    for qi in q:
        (y_pi, c_pi, k_pi), (y_a, c_a, k_a), (y_p, c_p, k_p) = qf(qi, xs_pi), qf(qi, xs_a), qf(qi, xp)
        cons = np.mean(y_pi[:, 0] - y_a[:, 0])
        r = (y_p.reshape(P, 2, L) - v_next).sum(-1)
        d = (r[:, 0] - r[:, 1] - drh) / L  # per step: the alignment normalised by the segment length
        align = np.mean(d ** 2) if squared else np.mean(np.abs(d))
        dd = (2 * d / P if squared else np.sign(d) / P) / L
        dq = np.zeros((P, 2, L)); dq[:, 0, :] = dd[:, None]; dq[:, 1, :] = -dd[:, None]
        g = nets.add(nets.add(backward(qi, c_pi, k_pi * LAM / B), backward(qi, c_a, k_a * -LAM / B)), backward(qi, c_p, k_p * dq.reshape(-1, 1)))
        new_q.append(adam1(qi, g))
        q_loss += LAM * cons + align
        cons_sum += cons
        align_sum += align
    q = new_q
    # V towards the (initial) target critics' min at the policy's action
    target = np.minimum(qf(qt[0], xs_pi)[0], qf(qt[1], xs_pi)[0])[:, 0]
    vv, vc = forward(v, s, SLOPE)
    v_loss = np.mean((vv[:, 0] - target) ** 2)
    v = adam1(v, backward(v, vc, (2 * (vv[:, 0] - target) / B)[:, None]))
    # actor through the updated critic J
    alpha = np.exp(log_alpha)
    f, fc = forward(mu, s)
    u = f + sig * eps
    act = np.tanh(u)
    log_n = (-0.5 * eps ** 2 - log_std - 0.5 * np.log(2 * np.pi)).sum(-1)
    log_pi = log_n - np.log(1 - act ** 2 + 1e-6).sum(-1)
    yq, cq, kq = qf(q[J], np.concatenate([s, act], 1))
    pi_loss = np.mean(alpha * log_pi - yq[:, 0])
    _, dx = backward(q[J], cq, kq * -1.0 / B, want_input=True)
    d_act = dx[:, OD:] + (alpha / B) * 2 * act / (1 - act ** 2 + 1e-6)
    d_u = d_act * (1 - act ** 2)
    g_log_std = (d_u * sig * eps).sum(0) - alpha  # -log sigma in log_n, B terms of alpha / B
    mu = adam1(mu, backward(mu, fc, d_u))
    log_std = log_std - LR * g_log_std / (np.abs(g_log_std) + EPS)
    # alpha: -log alpha * mean(log pi - dim A)
    g_alpha = -np.mean(log_pi - AD)
    alpha_loss = -log_alpha * np.mean(log_pi - AD)
    log_alpha = log_alpha - LR * g_alpha / (abs(g_alpha) + EPS)
    qt = [polyak(qt[i], q[i]) for i in range(2)]
    return {"obs_dim": OD, "action_dim": AD, "hidden": H, "batch": B, "pairs": P, "segment_len": L, "squared": squared,
            "gamma": GAMMA, "lambda": LAM, "alpha_init": ALPHA0, "critic": J, "lr": LR, "target_tau": TAU_T, "adam_eps": EPS, "q_bounds": bound,
            **batch_json(b), "noise": eps.ravel().tolist(), "init": init,
            "losses": {"q": q_loss, "conservatism": cons_sum, "alignment": align_sum, "v": v_loss, "pi": pi_loss, "alpha_loss": alpha_loss},
            "after": {"q": {f"q{i + 1}.{k}": x for i in range(2) for k, x in nets.lst(q[i]).items()},
                      "q_target": {f"q{i + 1}.{k}": x for i in range(2) for k, x in nets.lst(qt[i]).items()},
                      "v": nets.lst(v), "pi": {**{f"mean.{k}": x for k, x in nets.lst(mu).items()}, "log_std": log_std.tolist()},
                      "alpha": {"log_alpha": [float(log_alpha)]}}}


def ipl(seed):
    """One IPL step (Hejna & Sadigh 2023, the authors' IQL variant) on a batch of labelled
    segment pairs only: V by expectile regression towards min of the twin target Q; each Q_i by
    mean BCE(z_i, y) + CHI2 mean r_i^2 with r_i = Q_i(s, a) - g (1 - d) V(s') (V updated,
    detached), z_i = sum_l r_i(seg 1) - sum_l r_i(seg 0); pi by AWR with min target Q - V."""
    rng = np.random.default_rng(seed)
    TAU_E, BETA, CHI2, PL = 0.75, 3.0, 0.7, 3
    dims_q, dims_v, dims_pi = [OD + AD] + H + [1], [OD] + H + [1], [OD] + H + [AD]
    q1, q2, v, mu = nets.init(rng, dims_q), nets.init(rng, dims_q), nets.init(rng, dims_v), nets.init(rng, dims_pi)
    log_std = f32(rng.normal(0, 0.1, AD))
    ps, pa, pn = f32(rng.normal(size=(PL, 2, L, OD))), f32(rng.uniform(-0.9, 0.9, (PL, 2, L, AD))), f32(rng.normal(size=(PL, 2, L, OD)))
    nd = np.ones((PL, 2, L)); nd[2, 1, 1] = 0.0
    y = np.array([1.0, 0.0, 0.5])
    init = {"q": twin_json(q1, q2), "v": nets.lst(v), "pi": {**{f"mean.{k}": x for k, x in nets.lst(mu).items()}, "log_std": log_std.tolist()}}
    s, a, sn, ndf = ps.reshape(-1, OD), pa.reshape(-1, AD), pn.reshape(-1, OD), nd.reshape(-1)
    n = len(s)
    sa = np.concatenate([s, a], 1)
    q_t = np.minimum(forward(q1, sa)[0], forward(q2, sa)[0])[:, 0]  # the targets are the online Q at the first step
    # V: expectile regression
    vv, vc = forward(v, s)
    u = q_t - vv[:, 0]
    w = np.where(u < 0, 1 - TAU_E, TAU_E)
    v_loss = np.mean(w * u ** 2)
    v = adam1(v, backward(v, vc, (-2 * w * u / n)[:, None]))
    vn = forward(v, sn)[0][:, 0]
    # Q: the preference loss through the implicit reward, and the chi^2 regulariser
    prefs, r2s, new = [], [], []
    for q in (q1, q2):
        qq, qc = forward(q, sa)
        r = (qq[:, 0] - GAMMA * ndf * vn).reshape(PL, 2, L)
        sums = r.sum(-1)
        z = sums[:, 1] - sums[:, 0]
        prefs.append(np.mean(np.maximum(z, 0) - z * y + np.log1p(np.exp(-np.abs(z)))))
        r2s.append(np.mean(r ** 2))
        dz = (1 / (1 + np.exp(-z)) - y) / (2 * PL)  # the mean runs over both members and the pairs
        dr = np.zeros((PL, 2, L))
        dr[:, 1, :] = dz[:, None]
        dr[:, 0, :] = -dz[:, None]
        dr += 2 * CHI2 * r / (2 * r.size)
        new.append(adam1(q, backward(q, qc, dr.reshape(-1, 1))))
    pref, r2 = np.mean(prefs), np.mean(r2s)
    q1n, q2n = new
    # pi: AWR with the updated V
    adv = q_t - forward(v, s)[0][:, 0]
    pi_loss, mu, log_std = awr_step(mu, log_std, s, a, adv, BETA)
    qt1, qt2 = polyak(q1, q1n), polyak(q2, q2n)
    return {"obs_dim": OD, "action_dim": AD, "hidden": H, "pairs": PL, "segment_len": L,
            "gamma": GAMMA, "expectile": TAU_E, "beta": BETA, "chi2": CHI2, "lr": LR, "target_tau": TAU_T, "adam_eps": EPS,
            "labelled_obs": ps.ravel().tolist(), "labelled_action": pa.ravel().tolist(), "labelled_next_obs": pn.ravel().tolist(),
            "labelled_not_done": nd.ravel().tolist(), "label": y.tolist(), "init": init,
            "losses": {"v": v_loss, "q": pref + CHI2 * r2, "preference": pref, "chi2": r2, "pi": pi_loss},
            "after": {"q": twin_json(q1n, q2n), "q_target": twin_json(qt1, qt2), "v": nets.lst(v),
                      "pi": {**{f"mean.{k}": x for k, x in nets.lst(mu).items()}, "log_std": log_std.tolist()}}}


def dppo(seed):
    """One DPPO policy step (An et al. 2023; docs/agents/dppo.md §5) on 2P windows of L steps:
    a_hat = tanh(mu(s)); D_b = mean_t ||(a_hat - a) / 2||; windows ranked by score (the last
    step's reward_hat), best first; x = D / tau; loss = -mean_{k<l} log sigmoid(lam x_l - x_k);
    the gradient by hand (step 7 of §5), then Adam's first step."""
    rng = np.random.default_rng(seed)
    LAM, TAU_D, PD = 0.8, 0.1, 3
    dims_pi = [OD] + H + [AD]
    mu = nets.init(rng, dims_pi)
    log_std = np.zeros(AD)
    init = {"pi": {**{f"mean.{k}": x for k, x in nets.lst(mu).items()}, "log_std": log_std.tolist()}}
    ps, pa = f32(rng.normal(size=(PD, 2, L, OD))), f32(rng.uniform(-0.9, 0.9, (PD, 2, L, AD)))
    rh = f32(rng.permutation(PD * 2 * L).reshape(PD, 2, L) / (PD * 2 * L))  # distinct scores: no ties
    n = 2 * PD
    s, a = ps.reshape(-1, OD), pa.reshape(-1, AD)
    score = rh.reshape(n, L)[:, -1]
    f, fc = forward(mu, s)
    ah = np.tanh(f)
    diff = (ah - a) / 2
    d = np.sqrt(np.maximum((diff ** 2).sum(-1), 1e-12))  # [n L]
    D = d.reshape(n, L).mean(1)
    order = np.argsort(-score, kind="stable")
    x = D[order] / TAU_D
    z = LAM * x[None, :] - x[:, None]  # [k, l]
    upper = np.triu(np.ones((n, n)), 1)
    logp = -np.log1p(np.exp(-z))
    K = upper.sum()
    loss = -(logp * upper).sum() / K
    one_minus_p = (1 - 1 / (1 + np.exp(-z))) * upper
    dx = (one_minus_p.sum(1) - LAM * one_minus_p.sum(0)) / K  # d loss / d x_k
    dD = np.zeros(n)
    dD[order] = dx / TAU_D
    dd = np.repeat(dD / L, L)  # [n L]
    dah = dd[:, None] * (ah - a) / (4 * d[:, None])
    df = dah * (1 - ah ** 2)
    mu = adam1(mu, backward(mu, fc, df))
    return {"obs_dim": OD, "action_dim": AD, "hidden": H, "pairs": PD, "segment_len": L, "lambda": LAM, "dist_temperature": TAU_D, "lr": LR, "adam_eps": EPS,
            "pair_obs": ps.ravel().tolist(), "pair_action": pa.ravel().tolist(), "pair_reward_hat": rh.ravel().tolist(), "init": init,
            "losses": {"pi": loss, "distance_mean": float(D.mean())},
            "after": {"pi": {**{f"mean.{k}": x for k, x in nets.lst(mu).items()}, "log_std": log_std.tolist()}}}


path = ROOT / "fixtures" / "learn" / "dppo_step.json"
path.write_text(json.dumps({"dppo": dppo(28)}))
print(f"wrote {path}")

path = ROOT / "fixtures" / "learn" / "ipl_step.json"
path.write_text(json.dumps({"ipl": ipl(27)}))
print(f"wrote {path}")

for name, make in [("xql", xql), ("td3bc", td3bc), ("appo", appo)]:
    # xql, td3bc: the TD and the value alignment critic; appo: APPO (l1) and PAC (squared), each also with bounded critics
    cases = {"td": make(False, 21), "va": make(True, 22)} if name != "appo" else {
        "appo": make(False, 23), "pac": make(True, 24), "appo-bounded": make(False, 25, (-0.5, 2.0)), "pac-bounded": make(True, 26, (-0.5, 2.0))}
    path = ROOT / "fixtures" / "learn" / f"{name}_step.json"
    path.write_text(json.dumps(cases))
    print(f"wrote {path}: " + "; ".join(f"{k}: " + " ".join(f"{n} {v:.6f}" for n, v in c["losses"].items()) for k, c in cases.items()))
