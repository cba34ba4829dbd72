#!/usr/bin/env bash
# Runs a long job (an experiment grid, a long benchmark) detached and at low priority, so
# that builds and interactive work keep the cores:
#   bash tools/background.sh [--filler] LOG COMMAND [ARGS...]      (prints the job's PID)
# Stop it with everything it started: kill -TERM -- -PID (the job leads its own process
# group; a training then removes what it had half written and keeps its last checkpoint).
# The job gets its own session (it survives the shell that started it), `nice 10`, one
# torch/BLAS thread, and nice 10 for its scheduler autogroup: with autogroups on (Linux's
# default, /proc/sys/kernel/sched_autogroup_enabled), a new session is a group of its own
# and `nice` alone only ranks processes inside it, so a niced grid still took half the cores
# from a build (measured: a convert ran 10x slower beside two niced trainings until their
# group was niced).
# --filler: a job that should only use what the other jobs leave idle (e.g. a resumable SAC
# collection beside a grid whose runs end at different times): autogroup nice 19 and
# SCHED_IDLE. Its group must rank below the others', since SCHED_IDLE only ranks it inside
# its own group (measured: a SCHED_IDLE collection in its own group at nice 19 took 94 % of
# a core from two grid runs whose group was also at 19; with their group at 0, 3.8 %).
set -euo pipefail
. "$(dirname "$0")/help.sh" "${1:-}"
group_nice=10 idle=()
if [ "${1:-}" = --filler ]; then group_nice=19 idle=(chrt --idle 0); shift; fi
[ $# -ge 2 ] || { sed -n '2,4p' "$0" >&2; exit 2; }
log="$1"; shift
setsid bash -c 'echo "$0" > /proc/self/autogroup 2>/dev/null || true
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
exec nice -n 10 "$@"' "$group_nice" "${idle[@]}" "$@" >>"$log" 2>&1 </dev/null &
echo $!
