#!/usr/bin/env bash
# The issue-10 queue of session 7 (run with tools/background.sh; resumable: every stage
# skips what is finished and resumes interrupted runs from their 5k checkpoints):
#   bash tools/background.sh data/experiments/queue.log bash experiments/queue-issue10.sh
# 1. dial-turn at the new defaults (PVO beta 3 + cosine, IQL + cosine), 3 seeds, 50k steps;
# 2. the same on drawer-open. Finished runs are copied into docs/results/pvo-stability/stage4/.
set -uo pipefail
cd "$(dirname "$0")/.."
bin=${PBRL_BIN:-data/bin/pbrl}
out=data/experiments/pvo-cosine
archive() {
  for d in "$out"/runs/*; do
    [ -f "$d/result.json" ] || continue
    dst=docs/results/pvo-stability/stage4/$(basename "$d")
    [ -f "$dst/result.json" ] && continue
    mkdir -p "$dst" && cp "$d"/{config.json,metrics.jsonl,result.json} "$dst"/
    echo "$(date +%H:%M) archived $(basename "$d")"
  done
}
for ds in dial-turn drawer-open; do
  echo "$(date +%H:%M) start $ds"
  "$bin" experiment experiments/pvo-cosine.toml -o "$out" --datasets "$ds"
  echo "$(date +%H:%M) exit $? $ds"
  archive
done
