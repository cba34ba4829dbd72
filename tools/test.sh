#!/usr/bin/env bash
# The whole test suite, from a fresh clone: set-up (idempotent), then every Rust unit,
# doc and end-to-end test (the end-to-end tests call tools/check_store.py in tools/.venv;
# the labelling test drives Debian's Chromium and the LeRobot tests load exports with
# lerobot-dataset, which set-up installs here).
set -euo pipefail
. "$(dirname "$0")/help.sh" "${1:-}"
cd "$(dirname "$0")/.."
BROWSER=1 LEROBOT=1 bash tools/setup.sh
t0=$SECONDS
cargo test --release --workspace
echo "[test] set-up $t0 s, tests (their build included) $((SECONDS - t0)) s" >&2
