#!/usr/bin/env bash
# Steps per second of every pbrl agent at the paper's batch, each as a ratio to PVO measured
# in the same rounds (crates/pbrl-learn/examples/bench_agents.rs).
#   bash tools/bench_agents.sh [ROUNDS] [THREADS] [--json]
set -euo pipefail
. "$(dirname "$0")/help.sh" "${1:-}"
cd "$(dirname "$0")/.."
bash tools/setup.sh >/dev/null
cargo build --release -q -p pbrl-learn --example bench_agents
exec target/release/examples/bench_agents "$@"
