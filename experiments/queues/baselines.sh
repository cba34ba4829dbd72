#!/usr/bin/env bash
# The order in which Table 3's other columns are run (PT + IQL, IPL, DPPO, and PT + PVO;
# docs/results/preference-baselines.md): the medium-expert dial-turn cell
# (experiments/metaworld-medium-expert.toml), then the medium-replay buffers of
# experiments/metaworld-medium-replay.toml (each SAC collection 1.2–2.6 h of a core,
# resumable from its checkpoint) and seed 0 of every column on each before seeds 1–2. Each
# cell goes through its plan's resumable runner (tools/experiment_queue.sh), so finished
# ones are skipped and an interrupted one resumes. Run it detached:
#   cp target/release/pbrl data/bin/pbrl     # a copy: a rebuild replaces target/release/pbrl
#   bash tools/background.sh data/queue-baselines.log bash experiments/queues/baselines.sh
set -euo pipefail
. "$(dirname "$0")/../../tools/help.sh" "${1:-}"
pbrl="${PBRL:-data/bin/pbrl}"
e() { bash tools/experiment_queue.sh "$pbrl" experiments/metaworld-medium-expert.toml data/experiments/metaworld-medium-expert docs/results/metaworld-medium-expert-50k dial-turn "$@"; }
r() { bash tools/experiment_queue.sh "$pbrl" experiments/metaworld-medium-replay.toml data/experiments/metaworld-medium-replay docs/results/metaworld-medium-replay "$@"; }
e 0:ipl:1000 0:pt-iql:1000 0:dppo:1000 0:pt-pvo:1000 1:ipl:1000
e 1:pt-iql:1000 1:dppo:1000 1:pt-pvo:1000 2:ipl:1000 2:pt-iql:1000 2:dppo:1000 2:pt-pvo:1000
for t in drawer-open sweep-into button-press-topdown-100k; do
  r "$t" 0:pt-iql:1000 0:ipl:1000 0:dppo:1000 0:pt-pvo:1000
done
for s in 1 2; do
  for t in drawer-open sweep-into button-press-topdown-100k; do
    r "$t" "$s:pt-iql:1000" "$s:ipl:1000" "$s:dppo:1000" "$s:pt-pvo:1000"
  done
done
