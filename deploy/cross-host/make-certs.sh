#!/usr/bin/env bash
# Makes the certificates of a two-host loop (docs/cross-host.md): one
# certificate authority, and for each host a key and a certificate signed
# by it, valid for the host's addresses (a router on two links has two).
# Both bridges trust the authority and show their own certificate (mutual
# TLS).
#
#   deploy/cross-host/make-certs.sh DIR NAME=IP[,IP...] [NAME=IP[,IP...] ...]
#
# DIR/ca.pem (give it to every host), DIR/ca-key.pem (keep it off the
# hosts), DIR/NAME.pem and DIR/NAME-key.pem (to host NAME only). An
# authority already in DIR is reused, so a host added later joins the same
# loop.
set -euo pipefail
[ $# -ge 2 ] || { echo "usage: $0 DIR NAME=IP[,IP...] [NAME=IP[,IP...] ...]" >&2; exit 2; }
command -v openssl >/dev/null || { echo "$0: needs openssl (apt-get install openssl)" >&2; exit 1; }
out=$1
shift
mkdir -p "$out"
umask 077
ec=(-newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes)
if [ ! -f "$out/ca.pem" ]; then
  openssl req -x509 "${ec[@]}" -keyout "$out/ca-key.pem" -out "$out/ca.pem" -days 3650 \
    -subj "/CN=puma-ilc bridge authority" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
fi
for pair in "$@"; do
  name=${pair%%=*}
  ip=${pair#*=}
  [ -n "$name" ] && [ "$name" != "$pair" ] || { echo "$0: $pair: expected NAME=IP[,IP...]" >&2; exit 2; }
  ext=$(mktemp)
  printf 'subjectAltName=IP:%s,DNS:%s\nextendedKeyUsage=serverAuth,clientAuth\nbasicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\n' "${ip//,/,IP:}" "$name" >"$ext"
  openssl req "${ec[@]}" -keyout "$out/$name-key.pem" -out "$out/$name.csr" -subj "/CN=$name" 2>/dev/null
  openssl x509 -req -in "$out/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca-key.pem" -CAcreateserial \
    -out "$out/$name.pem" -days 825 -extfile "$ext" 2>/dev/null
  rm -f "$out/$name.csr" "$ext"
done
chmod 644 "$out/ca.pem" "$out"/*.pem
chmod 600 "$out"/*-key.pem
echo "certificates in $out: ca.pem, and for each host NAME.pem with NAME-key.pem"
