#!/usr/bin/env bash
# Fills the placeholders of every unit, and of puma-ilc.default (the
# configuration they load), and writes them into a folder.
# The one place that knows @BINDIR@, @PREFIX@ and @SYSCONFDIR@; install.sh
# and deploy/debian/build.sh both call it.
#
#   deploy/systemd/render.sh BINDIR PREFIX SYSCONFDIR OUTDIR
set -euo pipefail
[ $# -eq 4 ] || { echo "usage: render.sh BINDIR PREFIX SYSCONFDIR OUTDIR" >&2; exit 2; }
here=$(dirname "$0")
mkdir -p "$4"
for u in $(cd "$here" && ls puma-ilc*.service puma-ilc*.target puma-ilc.default); do
  sed -e "s|@BINDIR@|$1|g" -e "s|@PREFIX@|$2|g" -e "s|@SYSCONFDIR@|$3|g" "$here/$u" >"$4/$u"
done
