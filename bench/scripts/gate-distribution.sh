#!/usr/bin/env bash
# The evidence behind bench ci's timing limits (docs/ci-gate.md): N clean
# single-attempt gate runs, then M under the stall generator, then the
# distribution of every check over them.
#
#   bench/scripts/gate-distribution.sh [N=30] [M=10] [OUT=out/gate-distribution]
#
# Run it on the gate's machine, otherwise idle; it takes about 30 s per run.
# The instruction counts are deterministic and left out (--no-icount).
set -euo pipefail
cd "$(dirname "$0")/../.."
n=${1:-30}
m=${2:-10}
out=${3:-out/gate-distribution}
cargo build --release -p bench
bin=target/release/bench
mkdir -p "$out"
run() { # name, extra args...
  local name=$1
  shift
  local rc=0
  "$bin" ci --no-icount --attempts 1 --out "$out/$name" "$@" >"$out/$name.log" 2>&1 || rc=$?
  echo "$name: exit $rc"
  [ "$rc" -le 1 ] || { echo "gate error, see $out/$name.log" >&2; exit 2; }
}
for i in $(seq 1 "$n"); do run "clean-$i"; done
for i in $(seq 1 "$m"); do run "stalls-$i" --load stalls; done
echo "== clean runs"
"$bin" gate-stats "$out"/clean-*/
if [ "$m" -gt 0 ]; then
  echo "== clean and stall runs"
  "$bin" gate-stats "$out"/clean-*/ "$out"/stalls-*/
fi
