#!/usr/bin/env bash
# The main job on a small real default: the whole pipeline on Meta-World drawer-open.
#   1. collect a small real dataset in the simulator (the paper's medium-expert recipe
#      scaled to 60 episodes of 500 steps: expert, goal-expert, cross-expert, random and
#      eps-greedy behaviour with N(0, 1) action noise);
#   2. round-trip it through the MCAP flavour of the store (bit-identical) and inspect it;
#   3. sample 500 segment pairs of 25 steps labelled by the oracle teacher;
#   4. train the reward-model ensemble (Bradley-Terry, paper Table 7) on them;
#   5. train PVO (paper §3.4) for 3000 steps on the store with the learned reward;
#   6. evaluate the policy in the simulator and print its success rate.
# Outputs go to out/demo/ (replaced on each run); a few minutes on 2 cores. Everything it
# needs is installed by tools/setup.sh first.
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup.sh
data=target/release/pbrl-data
pbrl=target/release/pbrl
out=out/demo
env=metaworld:drawer-open-v3
mkdir -p "$out"
"$data" collect --env "$env" --recipe medium-expert --episodes 60 --seed 0 -o "$out/drawer-open.parquet" --force
"$data" convert "$out/drawer-open.parquet" -o "$out/drawer-open.mcap" --force
"$data" convert "$out/drawer-open.mcap" -o "$out/roundtrip.parquet" --force
if cmp -s "$out/drawer-open.parquet/transitions/part-00000.parquet" "$out/roundtrip.parquet/transitions/part-00000.parquet"; then
  echo "Parquet -> MCAP -> Parquet: bit-identical"
else
  echo "Parquet -> MCAP -> Parquet: DIFFERS" >&2; exit 1
fi
"$data" inspect "$out/drawer-open.mcap"
"$data" pairs "$out/drawer-open.parquet" -n 500 --teacher oracle --seed 0 -o "$out/prefs.parquet" --force
"$pbrl" train reward --store "$out/drawer-open.parquet" --prefs "$out/prefs.parquet" -o "$out/reward.safetensors" --epochs 100 --force
"$pbrl" train pvo --store "$out/drawer-open.parquet" --reward "$out/reward.safetensors" -o "$out/pvo" --steps 3000 \
  --eval "$env" --eval-every 1000 --eval-episodes 5 --force
"$pbrl" eval --policy "$out/pvo" --env "$env" --episodes 10 --seed 100
