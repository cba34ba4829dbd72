#!/usr/bin/env bash
# The main job on a small real default: convert LiRE-format replay buffers (two seed files,
# bundled in fixtures/) into one trajectory store in both flavours, convert MCAP back to
# Parquet, and inspect the result. Outputs go to out/demo/ (replaced on each run).
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup.sh
bin=target/release/pbrl-data
out=out/demo
mkdir -p "$out"
"$bin" convert fixtures/lire/np2_p4_ends_seed0.pkl fixtures/lire/np2_p3_ends_seed1.pkl \
  --env metaworld:drawer-open-v3 -o "$out/drawer-open.parquet" --force
"$bin" convert "$out/drawer-open.parquet" -o "$out/drawer-open.mcap" --force
"$bin" convert "$out/drawer-open.mcap" -o "$out/roundtrip.parquet" --force
"$bin" inspect "$out/drawer-open.mcap"
if cmp -s "$out/drawer-open.parquet/transitions/part-00000.parquet" "$out/roundtrip.parquet/transitions/part-00000.parquet"; then
  echo "Parquet -> MCAP -> Parquet: bit-identical"
else
  echo "Parquet -> MCAP -> Parquet: DIFFERS" >&2; exit 1
fi
