#!/usr/bin/env bash
# Builds the Debian package puma-ilc for one architecture and checks it with
# lintian (docs/deploying.md, "On the build host").
#
#   deploy/debian/build.sh [--target aarch64-unknown-linux-gnu]
#
# Without --target it packages for this machine (amd64 here). The package is
# written to target/debian/ and its path printed last. Needs cargo-deb
# (cargo install cargo-deb --locked) and lintian; --target needs the cross
# toolchain of deploy/cross/setup.sh.
set -euo pipefail
cd "$(dirname "$0")/../.."
TARGET=
while [ $# -gt 0 ]; do
  case "$1" in
    --target) TARGET=$2; shift 2 ;;
    -h|--help) sed -n '2,10p' "$0"; exit 0 ;;
    *) echo "build.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
for tool in cargo-deb lintian; do
  command -v "$tool" >/dev/null || { echo "build.sh: $tool is missing (see docs/deploying.md)" >&2; exit 1; }
done
target_args=()
if [ -n "$TARGET" ]; then
  target_args=(--target "$TARGET")
  # As deploy/cross/test-emulated.sh builds, in its folder, so that this
  # reuses its build; the package strips debug info anyway.
  export CARGO_PROFILE_RELEASE_DEBUG=false
  export CARGO_TARGET_DIR=${CROSS_TARGET_DIR:-target/cross}
fi

# The units name where the package puts things: plant and controller in
# /usr/lib/puma-ilc (not on PATH), configuration in /etc/puma-ilc.
bash deploy/systemd/render.sh /usr/lib/puma-ilc /usr /etc target/debian-stage

cargo build --release --locked "${target_args[@]}" -p plant -p controller -p bench
deb=$(cargo deb -p bench --no-build --strip --no-dbgsym "${target_args[@]}" --output target/debian/)
echo "== lintian $deb" >&2
lintian --fail-on error --info "$deb" >&2
echo "$deb"
