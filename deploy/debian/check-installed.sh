#!/usr/bin/env bash
# Installs a built package on this machine for real, runs its units the way
# systemd would (the workspace's test runner `unit-run`, which the package
# does not carry: user, capabilities, affinity, limits, notify socket,
# watchdog), then purges it and checks what is left: only the state
# directory /var/lib/puma-ilc, which purge keeps by design (docs/deploying.md).
#
# The units run twice: on this machine as one box (puma-ilc.target), then as
# the two hosts of docs/cross-host.md, each a network and mount namespace
# with the installed pair of configurations, the bridges' units and mutual
# TLS. There a bridge is killed with SIGKILL mid-run: Restart= brings it
# back, and the plant must never count the controller lost (no more misses
# in a row than plant.peer-lost-misses).
#
#   sudo deploy/debian/check-installed.sh target/debian/puma-ilc_<v>_<arch>.deb [SECONDS]
#
# It refuses to run where puma-ilc is installed or configured already: it
# would replace a real deployment.
set -euo pipefail
deb=$(realpath "${1:?usage: check-installed.sh PACKAGE.deb [SECONDS]}")
cd "$(dirname "$0")/../.."
seconds=${2:-10}
fail() { echo "check-installed.sh: FAIL: $*" >&2; exit 1; }
[ "$(id -u)" = 0 ] || fail "needs root (dpkg -i, the service user)"
if dpkg-query -W -f='${Status}' puma-ilc 2>/dev/null | grep -q installed || [ -e /etc/puma-ilc ]; then
  fail "puma-ilc is installed or configured on this machine already; this check would replace it"
fi
state_existed=; [ -e /var/lib/puma-ilc ] && state_existed=1
work=$(mktemp -d)
# The units run as puma-ilc and reach their notify sockets in here.
chmod 755 "$work"
installed=
cleanup() {
  local rc=$?
  # A failed check leaves nothing installed behind it either, and its
  # units' journals in target/check-installed-failed.
  if [ "$rc" != 0 ]; then
    rm -rf target/check-installed-failed && cp -a "$work" target/check-installed-failed 2>/dev/null &&
      echo "check-installed.sh: the units' journals are in target/check-installed-failed" >&2
  fi
  if [ -n "$installed" ]; then
    dpkg-query -W puma-ilc >/dev/null 2>&1 && { dpkg --purge puma-ilc >/dev/null 2>&1 || true; }
    [ -n "$state_existed" ] || rm -rf /var/lib/puma-ilc
  fi
  rm -rf "$work"
}
trap cleanup EXIT

echo "== dpkg -i $deb"
installed=1
dpkg -i "$deb" >"$work/dpkg-install.log" 2>&1 || { cat "$work/dpkg-install.log"; fail "dpkg -i"; }
dpkg-query -L puma-ilc | sort >"$work/files"
getent passwd puma-ilc >/dev/null || fail "postinst created no user puma-ilc"
getent group puma-ilc >/dev/null || fail "postinst created no group puma-ilc"
for f in /usr/lib/puma-ilc/plant /usr/lib/puma-ilc/controller /usr/lib/puma-ilc/loop-bridge /usr/bin/puma-ilc-bench; do
  [ -x "$f" ] || fail "$f is not installed"
  if readelf -S "$f" | grep -q '\.symtab\|\.debug_info'; then fail "$f is not stripped"; fi
done
conffiles=$(dpkg-query -W -f='${Conffiles}' puma-ilc)
for c in /etc/puma-ilc/loop.toml /etc/puma-ilc/iceoryx2.toml /etc/puma-ilc/cross-host/plant-host.toml \
  /etc/puma-ilc/cross-host/controller-host.toml /etc/default/puma-ilc; do
  grep -q "^ $c " <<<"$conffiles" || fail "$c is not a conffile"
done
if ls /etc/systemd/system/*.wants/puma-ilc* >/dev/null 2>&1; then
  fail "installing enabled a unit: $(ls /etc/systemd/system/*.wants/puma-ilc*)"
fi
echo "   $(wc -l <"$work/files") paths; user puma-ilc (uid $(id -u puma-ilc)); conffiles and stripped binaries as packaged; no unit enabled"

echo "== the installed units, run the way systemd would, for $seconds s"
[ -x target/release/unit-run ] || cargo build --release --locked -q -p unit-runner
target/release/unit-run --root / --unit-dir /lib/systemd/system --journal "$work/journal" \
  --duration "$seconds" | tee "$work/units.log" | sed 's/^/   /'
for u in puma-ilc-plant.service puma-ilc-controller.service; do
  grep -q "$u *READY" "$work/units.log" || fail "$u never sent READY=1"
  grep -q "$u *exited with 0" "$work/units.log" || fail "$u did not stop cleanly"
  if grep -q "$u *\(WATCHDOG EXPIRED\|restarting\|killed by\)" "$work/units.log"; then
    fail "$u was restarted or killed"
  fi
done
grep -q "puma-ilc-plant.service *status: trial [0-9]* done" "$work/units.log" || fail "no trial completed"
if [ -e /dev/cpu_dma_latency ] && ! grep -q "cpu-dma-latency .* granted" "$work/journal/puma-ilc-plant.service.log"; then
  fail "the service user could not hold /dev/cpu_dma_latency: $(grep cpu-dma-latency "$work/journal/puma-ilc-plant.service.log")"
fi
[ -s /var/lib/puma-ilc/checkpoint.json ] || fail "the controller wrote no checkpoint to its state directory"

bash deploy/debian/check-two-hosts.sh "$work" "$seconds"

echo "== dpkg --purge puma-ilc"
dpkg --purge puma-ilc >"$work/dpkg-purge.log" 2>&1 || { cat "$work/dpkg-purge.log"; fail "dpkg --purge"; }
left=()
while IFS= read -r f; do
  # Shared folders (/lib/systemd/system) stay; the package's own may not.
  if [ -d "$f" ]; then
    case "$f" in *puma-ilc*) left+=("$f") ;; esac
    continue
  fi
  if [ -e "$f" ] || [ -L "$f" ]; then left+=("$f"); fi
done <"$work/files"
[ ${#left[@]} -eq 0 ] || fail "purge left packaged paths behind: ${left[*]}"
for p in /etc/puma-ilc /run/puma-ilc; do [ ! -e "$p" ] || fail "purge left $p behind"; done
getent passwd puma-ilc >/dev/null && fail "purge left the user puma-ilc"
getent group puma-ilc >/dev/null && fail "purge left the group puma-ilc"
dpkg-query -W puma-ilc >/dev/null 2>&1 && fail "dpkg still knows puma-ilc"
# Purge gives the device back to the kernel's default (postrm), whoever
# granted it to the group before.
if [ -e /dev/cpu_dma_latency ]; then
  dma=$(stat -c '%u:%g %a' /dev/cpu_dma_latency)
  [ "$dma" = "0:0 600" ] || fail "/dev/cpu_dma_latency is $dma after purge, not root's 0:0 600"
fi
[ -d /var/lib/puma-ilc ] || fail "purge removed the state directory (the learned checkpoint)"
echo "   nothing left but the state directory /var/lib/puma-ilc ($(du -sh /var/lib/puma-ilc | cut -f1), kept by design)"
echo "package check passed"
