#!/usr/bin/env bash
# What `--flush-denormals` buys a long SAC collection, measured from its own state: continues
# a collection's checkpoint (OUT.sac-checkpoint of `pbrl collect ... -o OUT`) for STEPS more
# steps without and with FTZ/DAZ, from copies (the original is not touched), ROUNDS times in
# alternating order, and prints each round's rates and ratio, the median ratio, the share of
# Adam state that is denormal in the checkpoint, and whether the two continuations wrote the
# same transitions.
#   bash tools/bench_sac_denormals.sh CHECKPOINT_DIR [STEPS (5000)] [ROUNDS (3)] [PBRL (target/release/pbrl)]
# The copies' recorded flags are rewritten (steps, and flush_denormals for the second), which
# is what a real `--resume` refuses; this is a measurement, not a way to continue a run.
set -euo pipefail
. "$(dirname "$0")/help.sh" "${1:-}"
cd "$(dirname "$0")/.."
[ $# -ge 1 ] || { sed -n '2,7p' "$0" >&2; exit 2; }
ckpt="$1"; steps="${2:-5000}"; rounds="${3:-3}"; pbrl="${4:-target/release/pbrl}"
[ -f "$ckpt/state.json" ] || { echo "bench_sac_denormals: $ckpt: no state.json (not a collection checkpoint)" >&2; exit 1; }
py=tools/.venv/bin/python
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
for mode in plain flushed; do
  cp -r "$ckpt" "$tmp/$mode.sac-checkpoint"
  "$py" - "$tmp/$mode.sac-checkpoint/state.json" "$steps" "$mode" <<'PY'
import json, sys
path, steps, mode = sys.argv[1], int(sys.argv[2]), sys.argv[3]
s = json.load(open(path))
s["flags"]["steps"] = s["step"] + steps
if mode == "flushed":
    s["flags"]["flush_denormals"] = True
json.dump(s, open(path, "w"))
PY
  cp -r "$tmp/$mode.sac-checkpoint" "$tmp/$mode.keep"
done
args() { "$py" - "$tmp/$1.sac-checkpoint/state.json" <<'PY'
import json, sys
f = json.load(open(sys.argv[1]))["flags"]
out = ["--env", f["env"], "--seed", f["seed"], "--steps", f["steps"], "--warmup", f["warmup"], "--batch", f["batch"],
       "--hidden", ",".join(map(str, f["hidden"])), "--lr", f["lr"], "--gamma", f["gamma"], "--eval-every", f["eval_every"],
       "--eval-episodes", f["eval_episodes"], "--phase-steps", f["phase_steps"], "--checkpoint-every", f["checkpoint_every"], "--threads", f["threads"]]
if f.get("flush_denormals"):
    out.append("--flush-denormals")
print(" ".join(map(str, out)))
PY
}
"$py" - "$ckpt/state.safetensors" <<'PY'
import json, struct, sys
import numpy as np
raw = open(sys.argv[1], "rb").read()
(size,) = struct.unpack("<Q", raw[:8])
header, body = json.loads(raw[8:8 + size]), raw[8 + size:]
tiny = np.finfo(np.float32).tiny
d = n = 0
for k, meta in header.items():
    if k.startswith("adam_") and meta["dtype"] == "F32":
        lo, hi = meta["data_offsets"]
        v = np.frombuffer(body[lo:hi], dtype="<f4")
        d += int(((v != 0) & (np.abs(v) < tiny)).sum()); n += v.size
print(f"checkpoint: {100 * d / n:.1f} % of the Adam state denormal ({d} of {n})")
PY
rates=()
for ((r = 0; r < rounds; r++)); do
  order=(plain flushed); [ $((r % 2)) = 1 ] && order=(flushed plain)
  declare -A wall
  for mode in "${order[@]}"; do
    rm -rf "${tmp:?}/$mode"
    # shellcheck disable=SC2046
    wall[$mode]=$("$pbrl" collect $(args $mode) -o "$tmp/$mode" --resume --json -q | "$py" -c "import json,sys; print(json.load(sys.stdin)['wall_seconds'])")
    # --resume consumed the copy's checkpoint on success: put it back for the next round
    [ -d "$tmp/$mode.sac-checkpoint" ] || cp -r "$tmp/$mode.keep" "$tmp/$mode.sac-checkpoint"
  done
  echo "round $((r + 1)) (${order[0]} first): $(python3 -c "print(f'{$steps / ${wall[plain]}:.1f} steps/s plain, {$steps / ${wall[flushed]}:.1f} flushed, ratio {${wall[plain]} / ${wall[flushed]}:.3f}')")"
  rates+=("$(python3 -c "print(${wall[plain]} / ${wall[flushed]})")")
done
"$py" - "$tmp/plain" "$tmp/flushed" "${rates[@]}" <<'PY'
import statistics, sys
import pyarrow.dataset as ds
a, b, ratios = sys.argv[1], sys.argv[2], [float(x) for x in sys.argv[3:]]
ta, tb = ds.dataset(f"{a}/transitions", format="parquet").to_table(), ds.dataset(f"{b}/transitions", format="parquet").to_table()
same = ta.num_rows == tb.num_rows and all(ta.column(c).equals(tb.column(c)) for c in ta.column_names)
print(f"median speed ratio flushed / plain over {len(ratios)} rounds: {statistics.median(ratios):.3f}x; "
      f"the two stores are {'identical' if same else 'different'}")
PY
