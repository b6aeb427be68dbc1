#!/usr/bin/env bash
# Installs the release binaries, the configuration and the systemd units.
#
#   deploy/install.sh [--prefix /usr/local] [--sysconfdir /etc] [--bin-dir DIR]
#
# DESTDIR is honoured (staged installs, packaging). Without --bin-dir it builds
# the release binaries first. An existing configuration is kept; the new one
# is written beside it as loop.toml.new. Every installed file is listed in
# $PREFIX/share/puma-ilc/install-manifest.txt, which deploy/uninstall.sh reads.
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
    -h|--help) sed -n '2,10p' "$0"; exit 0 ;;
    *) echo "install.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
D=${DESTDIR:-}
if [ -z "$BIN_DIR" ]; then
  cargo build --release -p plant -p controller -p bench
  BIN_DIR=target/release
fi
for b in plant controller bench; do
  [ -x "$BIN_DIR/$b" ] || { echo "install.sh: $BIN_DIR/$b is missing (build with cargo build --release)" >&2; exit 1; }
done
MANIFEST_DIR="$PREFIX/share/puma-ilc"
MANIFEST="$MANIFEST_DIR/install-manifest.txt"
UNITDIR="$PREFIX/lib/systemd/system"
installed=()
put() { # mode src dst
  install -D -m "$1" "$2" "$D$3"
  installed+=("$3")
}
for b in plant controller bench; do put 755 "$BIN_DIR/$b" "$PREFIX/bin/$b"; done
conf="$SYSCONFDIR/puma-ilc/loop.toml"
if [ -e "$D$conf" ]; then
  put 644 deploy/config/two-core-box.toml "$conf.new"
  echo "install.sh: kept $conf; the new default is $conf.new"
else
  put 644 deploy/config/two-core-box.toml "$conf"
fi
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for u in puma-ilc-plant.service puma-ilc-controller.service puma-ilc.target; do
  sed -e "s|@PREFIX@|$PREFIX|g" -e "s|@SYSCONFDIR@|$SYSCONFDIR|g" "deploy/systemd/$u" >"$tmp/$u"
  put 644 "$tmp/$u" "$UNITDIR/$u"
done
put 644 README.md "$PREFIX/share/doc/puma-ilc/README.md"
put 644 deploy/README.md "$PREFIX/share/doc/puma-ilc/DEPLOY.md"
mkdir -p "$D$MANIFEST_DIR"
printf '%s\n' "${installed[@]}" "$MANIFEST" >"$D$MANIFEST"
echo "installed ${#installed[@]} files under ${D:-/} (manifest: $MANIFEST)"
if [ -z "$D" ] && command -v systemctl >/dev/null; then
  echo "next: systemctl daemon-reload && systemctl enable --now puma-ilc.target"
fi
