#!/usr/bin/env bash
# The labelling page's latency, in a real headless Chromium: from a key press to the next
# pair painted, with clips rendered ahead from the store's simulator states, over N answers
# given at a person's pace (THINK_MS before each key), against the same run with the
# observations plotted instead of clips (--no-clips), measured in the same run:
#   bash tools/bench_label.sh [N] [THINK_MS]        (defaults 40 and 2500)
# Goal: p95 at most 200 ms with clips. Needs a release build and Chromium (BROWSER=1 bash
# tools/setup.sh).
set -euo pipefail
. "$(dirname "$0")/help.sh" "${1:-}"
cd "$(dirname "$0")/.."
n="${1:-40}" think="${2:-2500}"
bin=target/release/pbrl-data py=tools/.venv/bin/python
w=$(mktemp -d); trap 'rm -rf "$w"' EXIT
"$bin" collect --env metaworld:dial-turn-v3 --recipe medium-expert --episodes 6 --seed 11 -o "$w/store" -q
"$bin" pairs "$w/store" -n "$n" --seed 12 -o "$w/cand.parquet" >/dev/null
for mode in clips plots; do
  mkdir -p "$w/$mode"
  extra=(); [ "$mode" = plots ] && extra=(--server-arg=--no-clips)
  r=$("$py" tools/label_browser.py --pbrl-data "$bin" --store "$w/store" --pairs "$w/cand.parquet" --gold-rate 0 \
        --workdir "$w/$mode" --bench "$n" --think-ms "$think" "${extra[@]}")
  echo "$mode $r"
  eval "p95_$mode=$(echo "$r" | "$py" -c 'import json,sys; print(json.load(sys.stdin)["p95_ms"])')"
done
"$py" - "$p95_clips" "$p95_plots" <<'PY'
import sys
c, p = map(float, sys.argv[1:])
print(f"p95 key press to next pair: clips {c:.1f} ms, plots {p:.1f} ms (ratio {c / max(p, 1e-9):.2f}); goal with clips <= 200 ms: {'met' if c <= 200 else 'NOT met'}")
PY
