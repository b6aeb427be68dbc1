#!/usr/bin/env bash
# Chaos run of the deployment: stages the installed units under a temporary
# root, runs them with `unit-run` (as systemd would: service user, ambient
# capabilities, notify, watchdog, Restart=), kills a process with SIGKILL every
# KILL_EVERY seconds (the plant every fourth time, else the controller), then
# checks what must survive: every trial learned once, in order, the
# checkpoint at the last trial, one resume per controller restart, bounded
# trial logs. A benchmark, not a CI test. Needs root (the service user).
#
#   sudo bench/scripts/units-chaos.sh [SECONDS] [KILL_EVERY]    (defaults: 1500 90)
set -euo pipefail
cd "$(dirname "$0")/../.."
DUR=${1:-1500}
EVERY=${2:-90}
R=${ROOT:-/tmp/ck}
cargo build --release --locked -p plant -p controller -p bench -p unit-runner >/dev/null
rm -rf "$R"
DESTDIR=$R bash deploy/install.sh --prefix /usr/local --bin-dir target/release >/dev/null
systemd-sysusers "$R/etc/sysusers.d/puma-ilc.conf" 2>/dev/null || id puma-ilc >/dev/null
chmod -R a+rX "$R"
sed -i 's/prefix = "puma-ilc"/prefix = "chaos"/' "$R/etc/puma-ilc/loop.toml"
sed -i "s|/run/puma-ilc/iceoryx2/|$R/run/puma-ilc/iceoryx2/|" "$R/etc/puma-ilc/iceoryx2.toml"
# Rotation within the run: keep 40 trials per file.
sed -i 's/--metrics-keep 10000/--metrics-keep 40/' "$R/usr/local/lib/systemd/system/puma-ilc-controller.service"
./target/release/unit-run --root "$R" --journal "$R/journal" --duration "$DUR" >"$R/units.log" 2>&1 &
UNITS=$!
sleep 20
i=0
while kill -0 $UNITS 2>/dev/null && [ $((20 + (i + 1) * EVERY)) -lt "$DUR" ]; do
  sleep "$EVERY"
  i=$((i + 1))
  if [ $((i % 4)) -eq 0 ]; then who=plant; else who=controller; fi
  pid=$(pgrep -f "$R/usr/local/bin/$who " | head -1 || true)
  echo "$(date -u +%T) kill -9 $who ${pid:-none}" | tee -a "$R/kills.log"
  [ -n "$pid" ] && kill -9 "$pid"
done
wait $UNITS
S=$R/var/lib/puma-ilc
tail -2 "$R/units.log"
echo "kills: $(grep -c kill "$R/kills.log")"
echo "controller restarts: $(grep -cE 'controller.service +restarting' "$R/units.log"), resumes: $(grep -c 'resuming from' "$R/journal/puma-ilc-controller.service.log")"
python3 - "$S" <<'PY'
import json, sys
S = sys.argv[1]
ts = [json.loads(l)['trial'] for f in ('trials.jsonl.1', 'trials.jsonl') for l in open(f'{S}/{f}')]
ck = json.load(open(f'{S}/checkpoint.json'))
def find(d, k):
    if isinstance(d, dict):
        if k in d:
            return d[k]
        for v in d.values():
            r = find(v, k)
            if r is not None:
                return r
    return None
done = find(ck, 'completed_trials')
ok = ts == list(range(ts[0], ts[-1] + 1)) and done == ts[-1] and len(ts) <= 80
print(f'trials on disk {len(ts)} ({ts[0]}..{ts[-1]}), consecutive and unique: {ts == list(range(ts[0], ts[-1] + 1))}; checkpoint completed_trials {done}')
print('chaos: PASS' if ok else 'chaos: FAIL')
sys.exit(0 if ok else 1)
PY
