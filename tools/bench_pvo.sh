#!/usr/bin/env bash
# PVO gradient steps per second at the paper's batch (256 transitions + 16 pairs x 2 x 25,
# Q/V/pi 3x256): pbrl (crates/pbrl-learn/examples/bench_pvo.rs) against the same step in
# PyTorch (tools/bench_pvo_torch.py), interleaved chunk by chunk in the same run with the same
# thread count, with the fp32 matmul bound and the step's matrix products alone measured
# between the chunks (tools/bench_pvo.py).
#   bash tools/bench_pvo.sh [ROUNDS] [THREADS]
set -euo pipefail
. "$(dirname "$0")/help.sh" "${1:-}"
cd "$(dirname "$0")/.."
BENCH=1 bash tools/setup.sh
rounds="${1:-40}" threads="${2:-2}"
cargo build --release -q -p pbrl-learn --example bench_pvo
python3 tools/bench_pvo.py "$rounds" "$threads"
