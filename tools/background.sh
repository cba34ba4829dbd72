#!/usr/bin/env bash
# Runs a long job (an experiment grid, a long benchmark) detached and at low priority, so
# that builds and interactive work keep the cores:
#   bash tools/background.sh LOG COMMAND [ARGS...]      (prints the job's PID)
# The job gets its own session (it survives the shell that started it), `nice 10`, one
# torch/BLAS thread, and nice 19 for its scheduler autogroup: with autogroups on (Linux's
# default, /proc/sys/kernel/sched_autogroup_enabled), a new session is a group of its own
# and `nice` alone only ranks processes inside it, so a niced grid still took half the cores
# from a build (measured: a convert ran 10x slower beside two niced trainings until their
# group was niced).
set -euo pipefail
[ $# -ge 2 ] || { sed -n '2,3p' "$0" >&2; exit 2; }
log="$1"; shift
setsid bash -c 'echo 19 > /proc/self/autogroup 2>/dev/null || true
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
exec nice -n 10 "$@"' job "$@" >>"$log" 2>&1 </dev/null &
echo $!
