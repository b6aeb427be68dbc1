#!/usr/bin/env bash
# The installed package as the two hosts of a cross-host loop
# (docs/cross-host.md), on this machine: each host a network and mount
# namespace with its own /dev/shm, /run/puma-ilc and /var/lib/puma-ilc, and
# its own /etc/default/puma-ilc naming its side of the installed pair
# (/etc/puma-ilc/cross-host/*.toml), joined by a veth pair at the pair's
# addresses. Each host runs its target's units with `unit-run`, the way
# systemd would; the certificates are in /etc/puma-ilc/certs, owned and
# moded as docs/cross-host.md says.
#
# It checks that
#  1. a private key readable by others stops the bridge's unit with exit 2,
#     the key, the path and the rule in its journal, and no restart;
#  2. both hosts' units come up (READY) and the loop runs trials;
#  3. each bridge, killed with SIGKILL mid-run, is restarted (Restart=) and
#     READY again, and trials go on after it;
#  4. the plant never counted the controller lost: no outage ran longer
#     than plant.peer-lost-misses ticks in a row.
#
#   deploy/debian/check-two-hosts.sh WORKDIR [SECONDS]
#
# Run by check-installed.sh with the package installed (root). SECONDS is
# how long the loop runs between the kills.
set -euo pipefail
work=$(realpath "${1:?usage: check-two-hosts.sh WORKDIR [SECONDS]}")
seconds=${2:-10}
cd "$(dirname "$0")/../.."
fail() { echo "check-two-hosts.sh: FAIL: $*" >&2; exit 1; }
pair=/etc/puma-ilc/cross-host
[ -f $pair/plant-host.toml ] && [ -f $pair/controller-host.toml ] || fail "the package installed no $pair"
# The addresses are the installed pair's: the plant's host listens, the
# controller's host connects from the next address on the link.
plant_ip=$(sed -n 's|^listen = \["quic/\([0-9.]*\):.*|\1|p' $pair/plant-host.toml)
grep -q "connect = \[\"quic/$plant_ip:" $pair/controller-host.toml || fail "the pair's endpoints do not meet"
ctrl_ip=${plant_ip%.*}.$((${plant_ip##*.} + 1))
lost_after=$(sed -n 's/^peer-lost-misses = \([0-9]*\)/\1/p' $pair/plant-host.toml)
[ -n "$plant_ip" ] && [ -n "$lost_after" ] || fail "cannot read the plant's listen address and peer-lost-misses"
certs=/etc/puma-ilc/certs
[ ! -e $certs ] || fail "$certs exists already; this check would replace it"
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  ip link del pz-plant 2>/dev/null || true
  rm -rf $certs
}
trap cleanup EXIT

echo "== the certificates, in $certs (root:puma-ilc, key 0640, folder 0750)"
bash deploy/cross-host/make-certs.sh "$work/certs" "plant=$plant_ip" "controller=$ctrl_ip" >/dev/null
install -d -m 0750 -o root -g puma-ilc $certs
install -m 0644 -o root -g root "$work/certs/ca.pem" "$work/certs/plant.pem" "$work/certs/controller.pem" $certs/
install -m 0640 -o root -g puma-ilc "$work/certs/plant-key.pem" "$work/certs/controller-key.pem" $certs/

# host NAME CONFIG: a namespace host; its holder's pid in $work/NAME/pid.
host() {
  local d=$work/$1
  mkdir -p "$d/state" && printf 'PUMA_ILC_CONFIG=%s\n' "$2" >"$d/default"
  chmod 755 "$d" && chmod 644 "$d/default"
  mkdir -p /run/puma-ilc /var/lib/puma-ilc
  unshare --net --mount --propagation private -- sh -c "set -e
    mount -t tmpfs -o size=256m,mode=1777 pz-shm /dev/shm
    mount -t tmpfs -o mode=0755 pz-run /run/puma-ilc
    mount --bind '$d/state' /var/lib/puma-ilc
    mount --bind '$d/default' /etc/default/puma-ilc
    ip link set lo up
    echo up
    exec sleep 86400" >"$d/holder.log" 2>&1 &
  echo $! >"$d/pid"
  pids+=($!)
  for _ in $(seq 100); do grep -q '^up$' "$d/holder.log" && return 0; sleep 0.05; done
  fail "cannot make the $1 host: $(cat "$d/holder.log")"
}
host plant $pair/plant-host.toml
host controller $pair/controller-host.toml
P=$(cat "$work/plant/pid") C=$(cat "$work/controller/pid")
ip link add pz-plant type veth peer name pz-controller
ip link set pz-plant netns "$P" && ip link set pz-controller netns "$C"
nsenter -t "$P" -n ip addr add "$plant_ip/24" dev pz-plant
nsenter -t "$C" -n ip addr add "$ctrl_ip/24" dev pz-controller
nsenter -t "$P" -n ip link set pz-plant up
nsenter -t "$C" -n ip link set pz-controller up
echo "   plant's host $plant_ip, controller's host $ctrl_ip (veth), each with its own shm, run and state"

[ -x target/release/unit-run ] || cargo build --release --locked -q -p unit-runner
# units HOST LOG UNIT...: unit-run on HOST, in the background; its pid in $last.
last=
units() {
  local h=$1 log=$2
  shift 2
  nsenter -t "$(cat "$work/$h/pid")" -n -m -- "$PWD/target/release/unit-run" --root / \
    --unit-dir /lib/systemd/system --journal "$work/$h/journal-$log" "$@" >"$work/$h/$log.log" 2>&1 &
  last=$!
  pids+=($!)
}
# until FILE PATTERN [COUNT] [SECONDS]: waits for COUNT lines of PATTERN.
until_seen() {
  local n=${3:-1} t=${4:-90}
  for _ in $(seq $((t * 10))); do
    [ "$(grep -c -- "$1" "$2" 2>/dev/null || true)" -ge "$n" ] && return 0
    sleep 0.1
  done
  fail "no $n x '$1' in $2 after $t s: $(tail -5 "$2")"
}

echo "== 1. a private key readable by others: refused by name, not restarted"
chmod 0644 $certs/plant-key.pem
units plant bad --duration 5 puma-ilc-bridge-plant-side.service
wait "$last" || true
chmod 0640 $certs/plant-key.pem
bad=$work/plant/journal-bad/puma-ilc-bridge-plant-side.service.log
grep -q "exited with 2" "$work/plant/bad.log" || fail "the bridge did not exit with 2: $(cat "$work/plant/bad.log")"
grep -q "restarting" "$work/plant/bad.log" && fail "a configuration error was restarted"
for part in bridge.tls-key plant-key.pem "mode 0644" "readable by others"; do
  grep -q -- "$part" "$bad" || fail "the journal does not say '$part': $(cat "$bad")"
done
echo "   $(grep -o 'error: .*' "$bad" | head -1)"

echo "== 2. both hosts' units, the plant's host first"
units plant run puma-ilc-plant.service puma-ilc-bridge-plant-side.service
pu=$last
until_seen "puma-ilc-bridge-plant-side.service *READY" "$work/plant/run.log"
units controller run puma-ilc-bridge-controller-side.service puma-ilc-controller.service
cu=$last
until_seen "puma-ilc-controller.service *READY" "$work/controller/run.log"
done_re="puma-ilc-plant.service *status: trial [0-9]* done"
until_seen "$done_re" "$work/plant/run.log" 1 60
echo "   READY on both hosts; $(grep -c "$done_re" "$work/plant/run.log") trial(s) done"

# kill_bridge HOST SIDE: SIGKILL, then READY again and two more trials.
kill_bridge() {
  local log=$work/$1/run.log unit=puma-ilc-bridge-$2.service
  sleep "$seconds"
  local pid trials
  pid=$(pgrep -f "/usr/lib/puma-ilc/loop-bridge $2 " | head -1) || fail "no $unit process"
  trials=$(grep -c "$done_re" "$work/plant/run.log")
  kill -KILL "$pid"
  echo "   killed $unit (pid $pid) with SIGKILL after trial $trials"
  until_seen "$unit *restarting" "$log" 1 30
  until_seen "$unit *READY" "$log" 2 60
  until_seen "$done_re" "$work/plant/run.log" $((trials + 2)) 60
  echo "   $unit restarted and READY; trials went on to $(grep -c "$done_re" "$work/plant/run.log")"
}
echo "== 3. each bridge killed with SIGKILL, $seconds s apart"
kill_bridge plant plant-side
kill_bridge controller controller-side
sleep 2
# The plant's host first, as an operator stops a loop: the plant ends its
# trial and reports, then the controller's host.
kill -TERM "$pu"
wait "$pu" || true
kill -TERM "$cu"
wait "$cu" || true
sed 's/^/   plant host: /' "$work/plant/run.log" | grep -v "status: trial" | tail -12
sed 's/^/   controller host: /' "$work/controller/run.log" | grep -v "status: trial" | tail -8

echo "== 4. the plant never counted the controller lost"
report=$work/plant/state/plant.json
[ -s "$report" ] || fail "the plant wrote no report: $(tail -20 "$work/plant/journal-run/puma-ilc-plant.service.log")"
python3 - "$report" "$lost_after" <<'PY' || fail "the loop lost more than plant.peer-lost-misses in a row"
import json, sys
r = json.load(open(sys.argv[1]))
limit = int(sys.argv[2])
# The longest run of consecutive missed ticks within a trial: an outage's cost.
runs, run, last = [], 0, None
for t in r['missed_ticks']:
    run = run + 1 if last == (t['trial'], t['index'] - 1) else 1
    last = (t['trial'], t['index'])
    runs.append(run)
longest = max(runs, default=0)
print(f"   plant: {r['ticks']} ticks, {r['missed']} missed ({r['misses_by_cause']}); "
      f"longest run of misses {longest}{' (list truncated)' if r['missed_ticks_truncated'] else ''} "
      f"against plant.peer-lost-misses = {limit}; controller lost {r['controller_losses']} times, "
      f"{r['restarts']} trials restarted")
ok = r['controller_losses'] == 0 and r['restarts'] == 0 and 0 < longest <= limit
sys.exit(0 if ok else 1)
PY
for hu in plant:plant plant:bridge-plant-side controller:bridge-controller-side controller:controller; do
  grep -q "puma-ilc-${hu#*:}.service *exited with 0" "$work/${hu%%:*}/run.log" ||
    fail "puma-ilc-${hu#*:}.service did not stop cleanly at the end"
done
echo "two hosts check passed"
