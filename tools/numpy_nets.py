"""The numpy pieces of the agent references (tools/pvo_reference.py, tools/agent_reference.py):
ReLU MLPs in float64 with hand-written backward passes, and Adam's first step.

Layers are named as pbrl-learn's Mlp names them (`l{i}.weight` [out, in], `l{i}.bias`).
Also the readers of what pbrl writes (tools/rhat_correlation.py, tools/toy_reach.py): a
safetensors parser and the sub-network of one prefix."""
import json
import struct
from pathlib import Path

import numpy as np

SAFETENSORS_DTYPES = {"F32": "<f4", "F64": "<f8"}


def load_safetensors(path):
    """The tensors of a safetensors file (8-byte little-endian header length, a JSON header of
    dtype/shape/data_offsets per name, then the data), read with numpy alone."""
    blob = Path(path).read_bytes()
    if len(blob) < 8:
        raise ValueError(f"{path}: too short for a safetensors file")
    n = struct.unpack("<Q", blob[:8])[0]
    header = json.loads(blob[8:8 + n])
    out = {}
    for name, v in header.items():
        if name == "__metadata__":
            continue
        start, end = v["data_offsets"]
        out[name] = np.frombuffer(blob[8 + n + start:8 + n + end], SAFETENSORS_DTYPES[v["dtype"]]).reshape(v["shape"])
    return out


def sub_network(weights, prefix):
    """The layers named `PREFIX.l{i}.*`, renamed `l{i}.*` for forward()."""
    return {k[len(prefix) + 1:]: v for k, v in weights.items() if k.startswith(prefix + ".")}


def f32(a):
    """Rounded to float32 (what the Rust side can hold), computed on in float64."""
    return np.asarray(a, np.float32).astype(np.float64)


def init(rng, dims):
    return {f"l{i}.weight": f32(rng.normal(0, 0.5, (o, n))) for i, (n, o) in enumerate(zip(dims[:-1], dims[1:]))} | {
        f"l{i}.bias": f32(rng.normal(0, 0.1, o)) for i, o in enumerate(dims[1:])}


def forward(p, x, slope=0.0):
    """ReLU between layers (LeakyReLU with `slope` > 0), none after the last."""
    n = len([k for k in p if k.endswith(".weight")])
    acts, pre, h = [x], [], x
    for i in range(n):
        z = h @ p[f"l{i}.weight"].T + p[f"l{i}.bias"]
        pre.append(z)
        h = np.where(z > 0, z, slope * z) if i < n - 1 else z
        acts.append(h)
    return h, (acts, pre, slope)


def backward(p, cache, dout, want_input=False):
    """Parameter gradients from dL/d(output); with want_input also dL/d(input)."""
    acts, pre, slope = cache
    n = len(pre)
    g, dz = {}, dout
    for i in reversed(range(n)):
        g[f"l{i}.weight"] = dz.T @ acts[i]
        g[f"l{i}.bias"] = dz.sum(0)
        if i > 0:
            dz = (dz @ p[f"l{i}.weight"]) * np.where(pre[i - 1] > 0, 1.0, slope)
    if want_input:
        return g, dz @ p["l0.weight"]
    return g


def add(g1, g2):
    return {k: g1[k] + g2[k] for k in g1}


def adam1(p, g, lr, eps):
    """Adam's first step from zero moments: p − lr · g / (|g| + eps)."""
    return {k: p[k] - lr * g[k] / (np.abs(g[k]) + eps) for k in p}


def lst(d):
    return {k: x.tolist() for k, x in d.items()}
