# Sourced by the streaming benchmarks (bench_stream.sh, bench_s3.sh): the synthetic
# 1M-transition Meta-World-shaped store of bench_pvo_memory.sh and a reward model of the
# paper's size (3 x 128, ensemble of 3) on it, made once under $BENCH_DIR (out/bench-memory);
# sets $dir and $store.
dir="${BENCH_DIR:-out/bench-memory}"
store="$dir/s1000000"
[ -e "$store" ] || bash tools/bench_pvo_memory.sh 256MiB 1000000
[ -e "$dir/r-paper.safetensors" ] || {
  [ -e "$dir/p.parquet" ] || target/release/pbrl-data pairs "$store" -n 200 --seed 0 -o "$dir/p.parquet" -q --force
  target/release/pbrl train reward --store "$store" --prefs "$dir/p.parquet" -o "$dir/r-paper.safetensors" --epochs 1 -q
}
