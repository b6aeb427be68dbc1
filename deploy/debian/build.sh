#!/usr/bin/env bash
# Builds the Debian package puma-ilc for one architecture and checks it with
# lintian (docs/deploying.md, "On the build host").
#
#   deploy/debian/build.sh [--target aarch64-unknown-linux-gnu]
#
# Without --target it packages for this machine (amd64 here). The package is
# written to target/debian/ and its path printed last. Needs dpkg-deb and
# lintian; --target needs the cross toolchain of deploy/cross/setup.sh.
#
# The package is staged by hand and built with dpkg-deb: its contents are
# the list below, its control file deploy/debian/control.in, its version the
# changelog's. Depends comes from the binaries' ELF version needs, the same
# way for both architectures (dpkg-shlibdeps knows only the host's).
set -euo pipefail
cd "$(dirname "$0")/../.."
TARGET=
while [ $# -gt 0 ]; do
  case "$1" in
    --target) TARGET=$2; shift 2 ;;
    -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
    *) echo "build.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
target_args=() bin=target/release arch=$(dpkg --print-architecture) strip=strip
if [ -n "$TARGET" ]; then
  # The Debian architecture and the binutils prefix of each cross target.
  case "$TARGET" in
    aarch64-unknown-linux-gnu) arch=arm64 strip=aarch64-linux-gnu-strip ;;
    armv7-unknown-linux-gnueabihf) arch=armhf strip=arm-linux-gnueabihf-strip ;;
    *) echo "build.sh: no Debian architecture known for $TARGET" >&2; exit 2 ;;
  esac
  target_args=(--target "$TARGET")
  # As deploy/cross/test-emulated.sh builds, in its folder, so that this
  # reuses its build; the package strips debug info anyway.
  export CARGO_PROFILE_RELEASE_DEBUG=false
  export CARGO_TARGET_DIR=${CROSS_TARGET_DIR:-target/cross}
  bin=$CARGO_TARGET_DIR/$TARGET/release
fi
for tool in dpkg-deb dpkg-parsechangelog lintian readelf "$strip"; do
  command -v "$tool" >/dev/null || { echo "build.sh: $tool is missing (see docs/deploying.md)" >&2; exit 1; }
done

version=$(dpkg-parsechangelog -l deploy/debian/changelog -S Version)
crate=$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -1)
[ "${version%-*}" = "$crate" ] ||
  { echo "build.sh: deploy/debian/changelog is at $version, the workspace at $crate" >&2; exit 1; }
# Every file's time is the changelog entry's: the same tree gives the same
# package. Only dpkg-deb sees it: in cargo's environment it would make the
# C dependencies' build scripts (zstd-sys) run again, and what hangs on them.
epoch=$(dpkg-parsechangelog -l deploy/debian/changelog -S Timestamp)

# The units name where the package puts things: plant, controller and
# loop-bridge in /usr/lib/puma-ilc (not on PATH), configuration in
# /etc/puma-ilc, the host's choice of it in /etc/default/puma-ilc.
bash deploy/systemd/render.sh /usr/lib/puma-ilc /usr /etc target/debian-stage
cargo build --release --locked "${target_args[@]}" -p plant -p controller -p bench -p bridge

root=target/debian-root/$arch
rm -rf "$root" && mkdir -p "$root/DEBIAN"
# put MODE SOURCE DESTINATION (under the package root)
put() { install -D -m "$1" "$2" "$root/$3"; }
put 755 "$bin/plant" usr/lib/puma-ilc/plant
put 755 "$bin/controller" usr/lib/puma-ilc/controller
put 755 "$bin/loop-bridge" usr/lib/puma-ilc/loop-bridge
put 755 "$bin/bench" usr/bin/puma-ilc-bench
for u in $(cd target/debian-stage && ls -- *.service *.target); do
  put 644 "target/debian-stage/$u" "lib/systemd/system/$u"
done
conffiles=(etc/puma-ilc/loop.toml etc/puma-ilc/iceoryx2.toml etc/puma-ilc/cross-host/plant-host.toml
  etc/puma-ilc/cross-host/controller-host.toml etc/default/puma-ilc)
put 644 deploy/config/two-core-box.toml etc/puma-ilc/loop.toml
put 644 deploy/config/iceoryx2.toml etc/puma-ilc/iceoryx2.toml
put 644 deploy/config/cross-host/plant-host.toml etc/puma-ilc/cross-host/plant-host.toml
put 644 deploy/config/cross-host/controller-host.toml etc/puma-ilc/cross-host/controller-host.toml
put 644 target/debian-stage/puma-ilc.default etc/default/puma-ilc
put 644 deploy/sysusers.d/puma-ilc.conf usr/lib/sysusers.d/puma-ilc.conf
put 644 deploy/udev/60-puma-ilc.rules lib/udev/rules.d/60-puma-ilc.rules
put 644 README.md usr/share/doc/puma-ilc/README.md
put 644 deploy/README.md usr/share/doc/puma-ilc/DEPLOY.md
put 644 docs/cross-host.md usr/share/doc/puma-ilc/CROSS-HOST.md
put 644 deploy/debian/copyright usr/share/doc/puma-ilc/copyright
put 644 deploy/debian/lintian-overrides usr/share/lintian/overrides/puma-ilc
gzip -9nc deploy/debian/changelog >"$root/usr/share/doc/puma-ilc/changelog.Debian.gz"
chmod 644 "$root/usr/share/doc/puma-ilc/changelog.Debian.gz"
bins=("$root/usr/bin/puma-ilc-bench" "$root/usr/lib/puma-ilc/plant" "$root/usr/lib/puma-ilc/controller"
  "$root/usr/lib/puma-ilc/loop-bridge")
"$strip" --strip-unneeded --remove-section=.comment --remove-section=.note "${bins[@]}"

# depends BINARY...: libc6 at the newest GLIBC_ version they need, libgcc-s1
# at the newest GCC_ one; any other library is refused (it has no package here).
depends() {
  local needed libs
  needed=$(for b in "$@"; do readelf -d "$b"; done | sed -n 's/.*(NEEDED).*\[\(.*\)\]/\1/p' | sort -u)
  libs=$(grep -vxE 'libc\.so\.6|libm\.so\.6|libgcc_s\.so\.1|ld-linux-.*\.so\.[0-9]+' <<<"$needed" || true)
  [ -z "$libs" ] || { echo "build.sh: no package known for $libs" >&2; return 1; }
  newest() { for b in "${@:2}"; do readelf -V "$b"; done | grep -o "$1[0-9.]*" | sed "s/^$1//" | sort -uV | tail -1; }
  local deps glibc gcc
  glibc=$(newest GLIBC_ "$@")
  deps="libc6 (>= $glibc)"
  if grep -qx 'libgcc_s\.so\.1' <<<"$needed"; then
    gcc=$(newest GCC_ "$@" | cut -d. -f1,2)
    deps="$deps, libgcc-s1 (>= ${gcc:-3.0})"
  fi
  echo "$deps"
}
deps=$(depends "${bins[@]}")

cp deploy/debian/scripts/postinst deploy/debian/scripts/prerm deploy/debian/scripts/postrm "$root/DEBIAN/"
chmod 755 "$root/DEBIAN/postinst" "$root/DEBIAN/prerm" "$root/DEBIAN/postrm"
printf '/%s\n' "${conffiles[@]}" >"$root/DEBIAN/conffiles"
(cd "$root" && find . -path ./DEBIAN -prune -o -type f -printf '%P\0' | sort -z | xargs -0 md5sum) >"$root/DEBIAN/md5sums"
size=$(du -sk --exclude=DEBIAN "$root" | cut -f1)
sed -e "s/@VERSION@/$version/" -e "s/@ARCH@/$arch/" -e "s/@INSTALLED_SIZE@/$size/" \
  -e "s/@DEPENDS@/$deps/" deploy/debian/control.in >"$root/DEBIAN/control"
chmod 644 "$root/DEBIAN/control" "$root/DEBIAN/conffiles" "$root/DEBIAN/md5sums"
find "$root" -type d -exec chmod 755 {} +
find "$root" -exec touch --no-dereference -d "@$epoch" {} +

mkdir -p target/debian
deb=target/debian/puma-ilc_${version}_$arch.deb
SOURCE_DATE_EPOCH=$epoch dpkg-deb --root-owner-group -Zxz --build "$root" "$deb" >&2
echo "== lintian $deb" >&2
lintian --fail-on error --info "$deb" >&2
echo "$deb"
