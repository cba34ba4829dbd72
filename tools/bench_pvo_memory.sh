#!/usr/bin/env bash
# Peak RSS of `pbrl train pvo --memory BUDGET` on stores of 1M and 10M transitions
# (synthetic Meta-World-shaped D4RL HDF5: obs 39, action 4, 500-step episodes, written in
# chunks by h5py so the generator itself stays small), paper-sized networks.
#   bash tools/bench_pvo_memory.sh [BUDGET] [SIZES...]      (default: 256MiB 1000000 10000000)
# Needs ~2 GB of disk per 10M transitions under ${BENCH_DIR:-out/bench-memory}.
set -euo pipefail
. "$(dirname "$0")/help.sh" "${1:-}"
cd "$(dirname "$0")/.."
bash tools/setup.sh
budget="${1:-256MiB}"; shift || true
sizes=("${@:-1000000 10000000}"); sizes=(${sizes[*]})
dir="${BENCH_DIR:-out/bench-memory}"
mkdir -p "$dir"
py=tools/.venv/bin/python
for n in "${sizes[@]}"; do
  if [ ! -e "$dir/s$n" ]; then
    "$py" - "$dir/d$n.hdf5" "$n" <<'PY'
import sys, h5py, numpy as np
path, n, T, B = sys.argv[1], int(sys.argv[2]), 500, 500_000
rng = np.random.default_rng(0)
with h5py.File(path, "w") as f:
    obs = f.create_dataset("observations", (n, 39), "f4", chunks=(10_000, 39))
    act = f.create_dataset("actions", (n, 4), "f4", chunks=(10_000, 4))
    rew = f.create_dataset("rewards", (n,), "f4")
    term = f.create_dataset("terminals", (n,), "?")
    tout = f.create_dataset("timeouts", (n,), "?")
    for a in range(0, n, B):
        b = min(n, a + B)
        k = b - a
        walk = np.cumsum(rng.normal(0, 0.01, (k // T, T, 39)).astype(np.float32), 1).reshape(k, 39)
        obs[a:b] = walk
        act[a:b] = rng.uniform(-1, 1, (k, 4)).astype(np.float32)
        rew[a:b] = rng.uniform(0, 1, k).astype(np.float32)
        t = np.zeros(k, bool); t[T - 1::T] = True
        term[a:b] = False
        tout[a:b] = t
PY
    target/release/pbrl-data convert "$dir/d$n.hdf5" -o "$dir/s$n" --env metaworld:drawer-open-v3 -q
    rm -f "$dir/d$n.hdf5"
  fi
done
small="$dir/s${sizes[0]}"
[ -e "$dir/r.safetensors" ] || {
  target/release/pbrl-data pairs "$small" -n 200 --seed 0 -o "$dir/p.parquet" -q --force
  target/release/pbrl train reward --store "$small" --prefs "$dir/p.parquet" -o "$dir/r.safetensors" --epochs 1 --hidden 32,32 -q
}
for n in "${sizes[@]}"; do
  du -sh "$dir/s$n" | sed 's/^/store size: /'
  target/release/pbrl train pvo --store "$dir/s$n" --reward "$dir/r.safetensors" -o "$dir/run$n" --steps 300 \
    --memory "$budget" --threads 2 --force --json -q > "$dir/run$n.json"
  python3 -c "import json,sys; j=json.load(open(sys.argv[1])); print(f'{sys.argv[2]} transitions, --memory {sys.argv[3]}: peak RSS {j[\"peak_rss_bytes\"]/2**20:.0f} MiB, {j[\"steps_per_second\"]:.1f} steps/s')" "$dir/run$n.json" "$n" "$budget"
done
