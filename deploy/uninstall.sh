#!/usr/bin/env bash
# Removes what deploy/install.sh installed, from its manifest (DESTDIR honoured).
#
#   deploy/uninstall.sh [--prefix /usr/local] [--keep-user]
#
# The learning checkpoint and logs in /var/lib/puma-ilc are left alone. Without
# DESTDIR the service user puma-ilc is removed too (unless --keep-user); its
# files keep their numeric owner.
set -euo pipefail
PREFIX=/usr/local
KEEP_USER=
while [ $# -gt 0 ]; do
  case "$1" in
    --prefix) PREFIX=$2; shift 2 ;;
    --keep-user) KEEP_USER=1; shift ;;
    *) echo "uninstall.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
D=${DESTDIR:-}
MANIFEST="$PREFIX/share/puma-ilc/install-manifest.txt"
[ -f "$D$MANIFEST" ] || { echo "uninstall.sh: no manifest at $D$MANIFEST" >&2; exit 1; }
n=0
while IFS= read -r f; do
  [ -n "$f" ] || continue
  if [ -e "$D$f" ] || [ -L "$D$f" ]; then rm -f "$D$f"; n=$((n + 1)); fi
  d=$(dirname "$D$f")
  while [ "$d" != "$D" ] && [ "$d" != "/" ] && rmdir "$d" 2>/dev/null; do d=$(dirname "$d"); done
done <"$D$MANIFEST"
echo "removed $n files"
if [ -z "$D" ] && [ -z "$KEEP_USER" ] && id puma-ilc >/dev/null 2>&1; then
  userdel puma-ilc && echo "removed the user puma-ilc"
  getent group puma-ilc >/dev/null && groupdel puma-ilc || true
fi
