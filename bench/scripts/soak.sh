#!/usr/bin/env bash
# Soak: run the loop for a long time under CPU load (default 10 min) and check
# that the resident memory of both processes stays flat after start-up, that
# misses stay within what the same-run floor shows, and that files grow only
# by what the run records. A benchmark, not a CI test.
#
#   bench/scripts/soak.sh [SECONDS] [LOAD]        (defaults: 600 cpu)
#
# Writes into out/soak-<UTC time>/: the jitter report, rss.csv (one row per
# 10 s: plant and controller VmRSS, bytes in the output folder) and soak.txt.
set -euo pipefail
cd "$(dirname "$0")/../.."
DUR=${1:-600}
LOAD=${2:-cpu}
OUT=${OUT:-out/soak-$(date -u +%Y%m%d-%H%M%S)}
PREFIX=soak-$$
cargo build --release -p bench >/dev/null
mkdir -p "$OUT"
./target/release/bench jitter --duration "$DUR" --load "$LOAD" --floor-seconds 10 \
  --set "services.prefix=$PREFIX" --out "$OUT" >"$OUT/jitter.txt" 2>&1 &
JPID=$!
echo "t_s,plant_rss_kb,controller_rss_kb,out_bytes" >"$OUT/rss.csv"
rss() { awk '/^VmRSS/{print $2}' "/proc/$1/status" 2>/dev/null || true; }
start=$(date +%s)
while kill -0 "$JPID" 2>/dev/null; do
  p=$(pgrep -f "bench plant .*services.prefix=$PREFIX" | head -n 1 || true)
  c=$(pgrep -f "bench controller .*services.prefix=$PREFIX" | head -n 1 || true)
  if [ -n "$p" ] && [ -n "$c" ]; then
    echo "$(( $(date +%s) - start )),$(rss "$p"),$(rss "$c"),$(du -sb "$OUT" | cut -f1)" >>"$OUT/rss.csv"
  fi
  sleep 10
done
wait "$JPID" || echo "bench jitter exited with $?" >>"$OUT/soak.txt"
python3 - "$OUT" >>"$OUT/soak.txt" <<'PY'
import csv, json, sys, os
out = sys.argv[1]
rows = [r for r in csv.DictReader(open(f"{out}/rss.csv")) if r["plant_rss_kb"] and r["controller_rss_kb"]]
steady = [r for r in rows if int(r["t_s"]) >= 30] or rows
for k in ("plant_rss_kb", "controller_rss_kb"):
    v = [int(r[k]) for r in steady]
    print(f"{k}: first {v[0]} kB, last {v[-1]} kB, min {min(v)}, max {max(v)}, growth {v[-1]-v[0]} kB over {steady[-1]['t_s']} s")
b = [int(r["out_bytes"]) for r in steady]
print(f"output folder: {b[0]} -> {b[-1]} bytes (the observer's sample logs grow by design)")
rep = json.load(open(f"{out}/report.json"))
p = rep["run"]["plant"]
fl = rep["floor"]["summary"]
print(f"plant: {p['trial_ticks']} trial ticks, {p['missed']} missed {p['misses_by_cause']}")
print(f"floor over deadline: {[t for t in rep['thresholds'] if t['name']=='floor_wake_latency'][0]['over_deadline']} of {fl['count']}; plant wake over deadline: {[t for t in rep['thresholds'] if t['name']=='plant_wake_latency'][0]['over_deadline']} of {p['ticks']}")
r = rep["ratios"]
print(f"plant wake vs floor: p99 {r['plant_wake_p99_over_floor']:.2f}x, median 1 s window p99 {r.get('plant_wake_window_p99_over_floor', float('nan')):.2f}x")
for f in sorted(os.listdir(out)):
    print(f"  {f}: {os.path.getsize(os.path.join(out, f))} bytes")
PY
cat "$OUT/soak.txt"
