#!/usr/bin/env bash
# Makes this Debian x86-64 machine a build host for the ARM boards: it can
# cross-build for aarch64 and run the results under qemu user-mode emulation
# (docs/deploying.md, "On the build host"). Run as root; what is already
# there is left alone.
#
#   deploy/cross/setup.sh [--armv7]
#
# aarch64: the Rust target, Debian's cross gcc and libc, qemu-user-static,
# and qemu registered with binfmt_misc, so that an emulated program can start
# another (bench run starts the plant and the controller as children).
# --armv7 adds armv7-unknown-linux-gnueabihf (32-bit boards) the same way.
set -euo pipefail
triples=(aarch64-unknown-linux-gnu)
packages=(gcc-aarch64-linux-gnu libc6-dev-arm64-cross qemu-user-static)
qemu=(aarch64)
if [ "${1:-}" = --armv7 ]; then
  triples+=(armv7-unknown-linux-gnueabihf)
  packages+=(gcc-arm-linux-gnueabihf libc6-dev-armhf-cross)
  qemu+=(arm)
fi

installed=$(rustup target list --installed)
for t in "${triples[@]}"; do
  grep -qx "$t" <<<"$installed" || rustup target add "$t"
done

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  [ "$(id -u)" = 0 ] || { echo "setup.sh: installing ${missing[*]} needs root" >&2; exit 1; }
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
fi

# binfmt_misc: the kernel hands an ARM executable to qemu, whoever starts it.
binfmt=/proc/sys/fs/binfmt_misc
if [ ! -e "$binfmt/register" ]; then
  mount -t binfmt_misc binfmt_misc "$binfmt" ||
    { echo "setup.sh: cannot mount $binfmt: emulated programs cannot start emulated children" >&2; exit 1; }
fi
for q in "${qemu[@]}"; do
  if [ ! -e "$binfmt/qemu-$q" ]; then
    conf=/usr/lib/binfmt.d/qemu-$q.conf
    [ -r "$conf" ] || { echo "setup.sh: $conf is missing (qemu-user-static)" >&2; exit 1; }
    cat "$conf" >"$binfmt/register"
  fi
  grep -qx enabled "$binfmt/qemu-$q" || { echo "setup.sh: qemu-$q is registered but disabled in $binfmt" >&2; exit 1; }
done
echo "cross set-up ready: ${triples[*]} (binfmt: ${qemu[*]/#/qemu-})"
