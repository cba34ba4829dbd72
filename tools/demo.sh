#!/usr/bin/env bash
# The main job on a small real default, end to end as far as the toolkit goes today:
#   1. collect a small real Meta-World dataset (drawer-open, the paper's medium-expert
#      recipe scaled to 24 episodes) in the simulator;
#   2. convert it to the MCAP flavour and back (bit-identical);
#   3. sample 500 segment pairs labelled by the oracle teacher and summarise them;
#   4. convert bundled LiRE-format replay buffers (two seed files) into one store.
# Outputs go to out/demo/ (replaced on each run). Everything it needs is installed by
# tools/setup.sh first.
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup.sh
bin=target/release/pbrl-data
out=out/demo
mkdir -p "$out"
"$bin" collect --env metaworld:drawer-open-v3 --recipe medium-expert --episodes 24 --seed 0 \
  -o "$out/drawer-open-me.parquet" --force
"$bin" convert "$out/drawer-open-me.parquet" -o "$out/drawer-open-me.mcap" --force
"$bin" convert "$out/drawer-open-me.mcap" -o "$out/roundtrip.parquet" --force
if cmp -s "$out/drawer-open-me.parquet/transitions/part-00000.parquet" "$out/roundtrip.parquet/transitions/part-00000.parquet"; then
  echo "Parquet -> MCAP -> Parquet: bit-identical"
else
  echo "Parquet -> MCAP -> Parquet: DIFFERS" >&2; exit 1
fi
"$bin" inspect "$out/drawer-open-me.mcap"
"$bin" pairs "$out/drawer-open-me.parquet" -n 500 --teacher oracle --seed 0 -o "$out/prefs-500.parquet" --force
"$bin" inspect "$out/prefs-500.parquet"
"$bin" convert fixtures/lire/np2_p4_ends_seed0.pkl fixtures/lire/np2_p3_ends_seed1.pkl \
  --env metaworld:drawer-open-v3 -o "$out/lire-fixture.parquet" --force
