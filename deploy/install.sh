#!/usr/bin/env bash
# Installs the release binaries (stripped), the configuration (one box's,
# and the pair of a two-host loop), the systemd units, the service user and
# the device rule.
#
#   deploy/install.sh [--prefix /usr/local] [--sysconfdir /etc] [--bin-dir DIR]
#
# DESTDIR is honoured (staged installs, packaging): files are staged under it
# and nothing on the running system changes (no user, no udev reload). Without
# --bin-dir it builds the release binaries first, with the committed
# Cargo.lock (--locked). An existing configuration that differs from the
# new one is kept, and the new one written beside it as <name>.new. Every
# installed file is listed in $PREFIX/share/puma-ilc/install-manifest.txt,
# which deploy/uninstall.sh reads.
set -euo pipefail
cd "$(dirname "$0")/.."
PREFIX=/usr/local
SYSCONFDIR=/etc
BIN_DIR=
while [ $# -gt 0 ]; do
  case "$1" in
    --prefix) PREFIX=$2; shift 2 ;;
    --sysconfdir) SYSCONFDIR=$2; shift 2 ;;
    --bin-dir) BIN_DIR=$2; shift 2 ;;
    -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
    *) echo "install.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
D=${DESTDIR:-}
if [ -z "$BIN_DIR" ]; then
  cargo build --release --locked -p plant -p controller -p bench -p bridge
  BIN_DIR=target/release
fi
for b in plant controller bench loop-bridge; do
  [ -x "$BIN_DIR/$b" ] || { echo "install.sh: $BIN_DIR/$b is missing (build with cargo build --release --locked)" >&2; exit 1; }
done
command -v strip >/dev/null || { echo "install.sh: strip (binutils) is needed to install stripped binaries" >&2; exit 1; }
MANIFEST_DIR="$PREFIX/share/puma-ilc"
MANIFEST="$MANIFEST_DIR/install-manifest.txt"
UNITDIR="$PREFIX/lib/systemd/system"
installed=()
put() { # mode src dst
  install -D -m "$1" "$2" "$D$3"
  installed+=("$3")
}
keep_or_put() { # src dst: an existing file that differs (edited) is kept
  if [ -e "$D$2" ] && ! cmp -s "$1" "$D$2"; then
    put 644 "$1" "$2.new"
    echo "install.sh: kept $2; the new default is $2.new"
  else
    put 644 "$1" "$2"
  fi
}
for b in plant controller bench loop-bridge; do
  install -D -m 755 -s "$BIN_DIR/$b" "$D$PREFIX/bin/$b"
  installed+=("$PREFIX/bin/$b")
done
keep_or_put deploy/config/two-core-box.toml "$SYSCONFDIR/puma-ilc/loop.toml"
keep_or_put deploy/config/iceoryx2.toml "$SYSCONFDIR/puma-ilc/iceoryx2.toml"
for side in plant-host controller-host; do
  keep_or_put "deploy/config/cross-host/$side.toml" "$SYSCONFDIR/puma-ilc/cross-host/$side.toml"
done
put 644 deploy/sysusers.d/puma-ilc.conf "$SYSCONFDIR/sysusers.d/puma-ilc.conf"
put 644 deploy/udev/60-puma-ilc.rules "$SYSCONFDIR/udev/rules.d/60-puma-ilc.rules"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
bash deploy/systemd/render.sh "$PREFIX/bin" "$PREFIX" "$SYSCONFDIR" "$tmp"
for u in $(cd "$tmp" && ls -- *.service *.target); do
  put 644 "$tmp/$u" "$UNITDIR/$u"
done
keep_or_put "$tmp/puma-ilc.default" "$SYSCONFDIR/default/puma-ilc"
put 644 docs/cross-host.md "$PREFIX/share/doc/puma-ilc/CROSS-HOST.md"
put 644 README.md "$PREFIX/share/doc/puma-ilc/README.md"
put 644 deploy/README.md "$PREFIX/share/doc/puma-ilc/DEPLOY.md"
mkdir -p "$D$MANIFEST_DIR"
printf '%s\n' "${installed[@]}" "$MANIFEST" >"$D$MANIFEST"
echo "installed ${#installed[@]} files under ${D:-/} (manifest: $MANIFEST)"
if [ -n "$D" ]; then
  echo "staged only (DESTDIR): create the user with systemd-sysusers $SYSCONFDIR/sysusers.d/puma-ilc.conf on the target"
  exit 0
fi
# The service user, then the device rule (now, and at every boot through udev).
if command -v systemd-sysusers >/dev/null; then
  systemd-sysusers "$SYSCONFDIR/sysusers.d/puma-ilc.conf"
elif ! id puma-ilc >/dev/null 2>&1; then
  useradd --system --user-group --home-dir /var/lib/puma-ilc --shell /usr/sbin/nologin puma-ilc
fi
if command -v udevadm >/dev/null && udevadm control --reload 2>/dev/null; then
  udevadm trigger --sysname-match=cpu_dma_latency 2>/dev/null || true
fi
if [ -e /dev/cpu_dma_latency ]; then
  chgrp puma-ilc /dev/cpu_dma_latency && chmod 0660 /dev/cpu_dma_latency
fi
if command -v systemctl >/dev/null; then
  echo "next: systemctl daemon-reload && systemctl enable --now puma-ilc.target"
fi
