#!/usr/bin/env bash
# Checks a built package without installing it (any architecture, any host):
# its architecture field, the ELF machine of each binary, that the binaries
# are stripped, its conffiles and its file list.
#
#   deploy/debian/check-contents.sh target/debian/puma-ilc_<v>_<arch>.deb
set -euo pipefail
deb=${1:?usage: check-contents.sh PACKAGE.deb}
fail() { echo "check-contents.sh: FAIL: $*" >&2; exit 1; }
arch=$(dpkg-deb -f "$deb" Architecture)
case "$arch" in
  amd64) machine="Advanced Micro Devices X86-64" ;;
  arm64) machine="AArch64" ;;
  armhf) machine="ARM" ;;
  *) fail "unexpected architecture $arch" ;;
esac
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
dpkg-deb -x "$deb" "$tmp"
expected="etc/default/puma-ilc
etc/puma-ilc/cross-host/controller-host.toml
etc/puma-ilc/cross-host/plant-host.toml
etc/puma-ilc/iceoryx2.toml
etc/puma-ilc/loop.toml
lib/systemd/system/puma-ilc-bridge-controller-side.service
lib/systemd/system/puma-ilc-bridge-plant-side.service
lib/systemd/system/puma-ilc-controller-host.target
lib/systemd/system/puma-ilc-controller.service
lib/systemd/system/puma-ilc-plant-host.target
lib/systemd/system/puma-ilc-plant.service
lib/systemd/system/puma-ilc.target
lib/udev/rules.d/60-puma-ilc.rules
usr/bin/puma-ilc-bench
usr/lib/puma-ilc/controller
usr/lib/puma-ilc/loop-bridge
usr/lib/puma-ilc/plant
usr/lib/sysusers.d/puma-ilc.conf
usr/share/doc/puma-ilc/CROSS-HOST.md
usr/share/doc/puma-ilc/DEPLOY.md
usr/share/doc/puma-ilc/README.md
usr/share/doc/puma-ilc/changelog.Debian.gz
usr/share/doc/puma-ilc/copyright
usr/share/lintian/overrides/puma-ilc"
files=$(cd "$tmp" && find . -type f | sed 's|^\./||' | sort)
[ "$files" = "$expected" ] || fail "file list differs:
$(diff <(echo "$expected") <(echo "$files"))"
for b in usr/bin/puma-ilc-bench usr/lib/puma-ilc/plant usr/lib/puma-ilc/controller usr/lib/puma-ilc/loop-bridge; do
  got=$(readelf -h "$tmp/$b" | sed -n 's/^ *Machine: *//p')
  [ "$got" = "$machine" ] || fail "$b is built for $got, the package says $arch"
  if readelf -S "$tmp/$b" | grep -q '\.symtab\|\.debug_info'; then fail "$b is not stripped"; fi
done
conffiles=$(dpkg-deb -I "$deb" conffiles)
[ "$conffiles" = "/etc/puma-ilc/loop.toml
/etc/puma-ilc/iceoryx2.toml
/etc/puma-ilc/cross-host/plant-host.toml
/etc/puma-ilc/cross-host/controller-host.toml
/etc/default/puma-ilc" ] || fail "conffiles: $conffiles"
for u in plant:plant controller:controller bridge-plant-side:"loop-bridge plant-side" \
  bridge-controller-side:"loop-bridge controller-side"; do
  grep -q "^ExecStart=/usr/lib/puma-ilc/${u#*:} --config \${PUMA_ILC_CONFIG}" \
    "$tmp/lib/systemd/system/puma-ilc-${u%%:*}.service" || fail "puma-ilc-${u%%:*}.service does not start the packaged ${u#*:}"
done
grep -qx "PUMA_ILC_CONFIG=/etc/puma-ilc/loop.toml" "$tmp/etc/default/puma-ilc" ||
  fail "/etc/default/puma-ilc does not name loop.toml"
grep -q "@[A-Z]*@" -r "$tmp/lib/systemd" && fail "a unit keeps a placeholder"
size=$(stat -c %s "$deb")
echo "$deb: $arch, $(echo "$files" | wc -l) files, $((size / 1024)) KiB; binaries $machine, stripped; $(wc -l <<<"$conffiles") conffiles"
