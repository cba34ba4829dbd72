#!/usr/bin/env bash
# Runs a plan's cells one at a time, in the order given, each through `pbrl experiment`'s own
# resumable runner (finished cells, in OUT or the archive, are skipped; an interrupted one
# resumes from its checkpoint):
#   bash tools/experiment_queue.sh PBRL PLAN OUT ARCHIVE DATASET SEED:ALGORITHM[:LABELS]...
# (LABELS: that label count only; without it, every label count of the plan)
# e.g. under tools/background.sh, so that one core runs a grid while the other does something
# else (the plan's `parallel` would start two runs at once):
#   bash tools/background.sh data/queue.log bash tools/experiment_queue.sh data/bin/pbrl \
#       experiments/va-ablation.toml data/experiments/va-ablation docs/results/va-ablation \
#       drawer-open 0:pac 0:pvo-beta10-model 1:xql 1:xql-va
# PBRL is the binary to use: a copy (data/bin/), since a rebuild replaces target/release/pbrl
# under a running queue. The report of the archive is rewritten after every cell. A cell that
# fails is logged and the queue goes on to the next one (a long unattended queue is not
# stopped by one cell, e.g. one whose dataset another runner holds); the next start of the
# queue retries it. The exit status is the number of cells that failed (at most 100).
# Bash reads a running script as it goes: change a queue script that is running only by
# replacing its file (write a copy, then mv it over), never by editing it in place.
set -euo pipefail
. "$(dirname "$0")/help.sh" "${1:-}"
[ $# -ge 6 ] || { sed -n '2,4p' "$0" >&2; exit 2; }
pbrl="$1" plan="$2" out="$3" archive="$4" dataset="$5"; shift 5
failed=0
for cell in "$@"; do
  case "$cell" in *:*) ;; *) echo "error: cell '$cell' is not SEED:ALGORITHM[:LABELS]" >&2; exit 2 ;; esac
  IFS=: read -r seed algorithm labels <<<"$cell"
  what="$dataset $algorithm seed $seed${labels:+ labels $labels}"
  echo "[queue] $(date -u +%FT%TZ) start $what"
  rc=0
  "$pbrl" experiment "$plan" -o "$out" --archive "$archive" --datasets "$dataset" \
    --algorithms "$algorithm" --seeds "$seed" ${labels:+--labels "$labels"} || rc=$?
  if [ "$rc" -eq 0 ]; then
    echo "[queue] $(date -u +%FT%TZ) done $what"
  else
    echo "[queue] $(date -u +%FT%TZ) failed $what (exit $rc); going on, retried at the next start"
    failed=$((failed + 1))
  fi
done
exit $((failed > 100 ? 100 : failed))
