#!/usr/bin/env bash
# PVO gradient steps per second at the paper's batch (256 transitions + 16 pairs x 2 x 25,
# Q/V/pi 3x256), pbrl (crates/pbrl-learn/examples/bench_pvo.rs, which also measures the fp32
# matmul throughput and the fraction of the FLOP bound the step reaches) against the same step
# in PyTorch (tools/bench_pvo_torch.py), in the same run, alternating, same thread count.
#   bash tools/bench_pvo.sh [STEPS] [THREADS] [ROUNDS]
set -euo pipefail
cd "$(dirname "$0")/.."
BENCH=1 bash tools/setup.sh
steps="${1:-300}" threads="${2:-2}" rounds="${3:-3}"
cargo build --release -q -p pbrl-learn --example bench_pvo
for r in $(seq "$rounds"); do
  target/release/examples/bench_pvo "$steps" "$threads" | tee /dev/stderr | tail -1 > "${TMPDIR:-/tmp}/bench_pvo_rust.json"
  tools/.venv-torch/bin/python tools/bench_pvo_torch.py "$steps" "$threads" | tee /dev/stderr > "${TMPDIR:-/tmp}/bench_pvo_torch.json"
  python3 - "${TMPDIR:-/tmp}/bench_pvo_rust.json" "${TMPDIR:-/tmp}/bench_pvo_torch.json" "$r" <<'PY'
import json, sys
ours, theirs = (json.load(open(p)) for p in sys.argv[1:3])
print(f"round {sys.argv[3]}: pbrl {ours['steps_per_second']:.1f} steps/s, PyTorch {theirs['steps_per_second']:.1f} steps/s: "
      f"{ours['steps_per_second'] / theirs['steps_per_second']:.2f}x; {100 * ours['flop_bound_fraction']:.0f} % of the FLOP bound")
PY
done
