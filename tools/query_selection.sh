#!/usr/bin/env bash
# Does choosing queries by the reward ensemble's disagreement pay off offline? For each task
# and seed: 100 uniform oracle labels and a reward model on them; then 300 labels two ways,
# 200 chosen by disagreement (`pbrl select`, from a pool of 2000 uniform pairs) on top of the
# 100, against 300 uniform; a reward model on each (held-out accuracy from its report) and a
# PVO run on each at the plans' budget (30000 steps, 25 evaluation episodes every 5000).
#   bash tools/query_selection.sh OUT [TASK...]        (default tasks: dial-turn drawer-open)
# Resumable: every output that exists is skipped. Writes OUT/summary.csv (one line per task,
# seed and arm: the reward model's accuracy on 1000 uniform test pairs none of them saw
# (`pbrl eval-reward`), PVO's final and best success). Runs one thing at a time on one torch thread (run it under
# tools/background.sh). PVO=0 leaves the PVO runs out (the reward models' accuracies only; their
# columns stay empty), for a first reading at a tenth of the cost.
set -euo pipefail
. "$(dirname "$0")/help.sh" "${1:-}"
[ $# -ge 1 ] || { sed -n '2,12p' "$0" >&2; exit 2; }
cd "$(dirname "$0")/.."
out="$1"; shift
tasks=("$@"); [ ${#tasks[@]} -gt 0 ] || tasks=(dial-turn drawer-open)
pbrl="${PBRL:-target/release/pbrl}" data="${PBRL_DATA:-target/release/pbrl-data}"
mkdir -p "$out"
step() { local target="$1"; shift; [ -e "$target" ] && return 0; echo "[query-selection] $(date -u +%FT%TZ) $*" >&2; "$@"; }
for task in "${tasks[@]}"; do
  env="metaworld:$task-v3" d="$out/$task"
  mkdir -p "$d"
  step "$d/store" "$data" collect --env "$env" --recipe medium-expert --episodes 600 --seed 0 -o "$d/store" -q
  step "$d/test.parquet" "$data" pairs "$d/store" -n 1000 --seed 999 -o "$d/test.parquet" -q
  for seed in 0 1 2; do
    s="$d/s$seed"; mkdir -p "$s"
    step "$s/u100.parquet" "$data" pairs "$d/store" -n 100 --seed "$seed" -o "$s/u100.parquet" -q
    step "$s/r100.safetensors" "$pbrl" train reward --store "$d/store" --prefs "$s/u100.parquet" -o "$s/r100.safetensors" --seed "$seed" --threads 1 -q
    step "$s/select300.parquet" "$pbrl" select --store "$d/store" --reward "$s/r100.safetensors" -n 200 --pool 2000 --add-to "$s/u100.parquet" --seed "$((seed + 100))" --threads 1 -o "$s/select300.parquet"
    step "$s/uniform300.parquet" "$pbrl" select --store "$d/store" --reward "$s/r100.safetensors" -n 200 --pool 2000 --by uniform --add-to "$s/u100.parquet" --seed "$((seed + 100))" --threads 1 -o "$s/uniform300.parquet"
    for arm in select300 uniform300; do
      step "$s/$arm.safetensors" "$pbrl" train reward --store "$d/store" --prefs "$s/$arm.parquet" -o "$s/$arm.safetensors" --seed "$seed" --threads 1 -q
      step "$s/$arm.test.json" sh -c "'$pbrl' eval-reward --store '$d/store' --reward '$s/$arm.safetensors' --prefs '$d/test.parquet' --threads 1 --json > '$s/$arm.test.json.tmp' && mv '$s/$arm.test.json.tmp' '$s/$arm.test.json'"
      [ "${PVO:-1}" = 0 ] && continue
      step "$s/$arm-pvo/policy.json" "$pbrl" train pvo --store "$d/store" --reward "$s/$arm.safetensors" -o "$s/$arm-pvo" --steps 30000 --seed "$seed" --threads 1 \
        --eval "$env" --eval-every 5000 --eval-episodes 25 --checkpoint-every 5000 --log-every 1000 -q $([ -e "$s/$arm-pvo/checkpoint.json" ] && echo --resume || true)
    done
  done
done
python3 tools/query_selection_summary.py "$out"
