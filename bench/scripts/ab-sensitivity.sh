#!/usr/bin/env bash
# The A/B gate's sensitivity on this machine (docs/ci-gate.md).
#
# Runs gates of HEAD against HEAD (one cached build on both sides): A/A
# runs, where every failure is a false one, and runs with a busy wait of
# each LEVEL (us per controller cycle) injected into the candidate, where
# every pass is a miss. The kinds are interleaved, so that a slow hour of
# the machine hits all of them. Then prints each kind's failure rate with
# its 95 % interval (Clopper-Pearson) and what failed.
#
# Usage: bench/scripts/ab-sensitivity.sh OUT A_A_RUNS RUNS_PER_LEVEL LEVEL... [-- BENCH_CI_ARGS...]
# e.g.   bench/scripts/ab-sensitivity.sh out/ab-sens 20 10 1 2 5 10
#        bench/scripts/ab-sensitivity.sh out/ab-seq 5 5 2 -- --ab-mode sequential
set -euo pipefail
cd "$(dirname "$0")/../.."
out=$1 aa=$2 per=$3
shift 3
levels=()
while [ $# -gt 0 ] && [ "$1" != "--" ]; do levels+=("$1"); shift; done
[ "${1:-}" = "--" ] && shift
extra=("$@")
mkdir -p "$out"
cargo build --release -q -p bench
bench=target/release/bench

one() { # NAME [ARGS...]: one gate, its exit code and wall time on one line
  local name=$1
  shift
  local t0 rc
  t0=$(date +%s)
  "$bench" ci --against HEAD --candidate HEAD --no-icount --out "$out/$name" "$@" "${extra[@]}" \
    >"$out/$name.log" 2>&1 && rc=0 || rc=$?
  echo "$name exit $rc in $(($(date +%s) - t0)) s" | tee -a "$out/runs.txt"
}

most=$aa
[ "$per" -gt "$most" ] && most=$per
for i in $(seq 1 "$most"); do
  [ "$i" -le "$aa" ] && one "aa-$i"
  if [ "$i" -le "$per" ]; then
    for l in "${levels[@]}"; do one "busy$l-$i" --fault-busy-us "$l"; done
  fi
done
python3 bench/scripts/ab-sensitivity-summary.py "$out"
