#!/usr/bin/env bash
# The order in which Table 3's other columns are run (PT + IQL, IPL, DPPO, and PT + PVO;
# docs/results/preference-baselines.md): seed 0 of every column on the drawer-open
# medium-replay buffer of experiments/metaworld-medium-replay.toml (the first row that sets
# them beside the paper's; its SAC collection 1.2–2.6 h of a core, resumable from its
# checkpoint), then seeds 1–2 of the medium-expert dial-turn cell
# (experiments/metaworld-medium-expert.toml, whose seed 0 is done), then seed 0 on the other
# medium-replay buffers, then their seeds 1–2. Each
# cell goes through its plan's resumable runner (tools/experiment_queue.sh), so finished
# ones are skipped and an interrupted one resumes. Run it detached:
#   cp target/release/pbrl data/bin/pbrl     # a copy: a rebuild replaces target/release/pbrl
#   bash tools/background.sh data/queue-baselines.log bash experiments/queues/baselines.sh
set -euo pipefail
. "$(dirname "$0")/../../tools/help.sh" "${1:-}"
pbrl="${PBRL:-data/bin/pbrl}"
e() { bash tools/experiment_queue.sh "$pbrl" experiments/metaworld-medium-expert.toml data/experiments/metaworld-medium-expert docs/results/metaworld-medium-expert-50k dial-turn "$@" || true; }
r() { bash tools/experiment_queue.sh "$pbrl" experiments/metaworld-medium-replay.toml data/experiments/metaworld-medium-replay docs/results/metaworld-medium-replay "$@" || true; }
r drawer-open 0:pt-iql:1000 0:ipl:1000 0:dppo:1000 0:pt-pvo:1000
e 0:ipl:1000 0:pt-iql:1000 0:dppo:1000 0:pt-pvo:1000 1:ipl:1000
e 1:pt-iql:1000 1:dppo:1000 1:pt-pvo:1000 2:ipl:1000 2:pt-iql:1000 2:dppo:1000 2:pt-pvo:1000
for t in sweep-into button-press-topdown-100k; do
  r "$t" 0:pt-iql:1000 0:ipl:1000 0:dppo:1000 0:pt-pvo:1000
done
for s in 1 2; do
  for t in drawer-open sweep-into button-press-topdown-100k; do
    r "$t" "$s:pt-iql:1000" "$s:ipl:1000" "$s:dppo:1000" "$s:pt-pvo:1000"
  done
done
