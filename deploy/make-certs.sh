#!/usr/bin/env bash
# Makes a test certificate authority and two certificates signed by it: one
# for the coordinator (its TLS listener) and one for workers (mutual TLS),
# into DIR (default deploy/certs). For real sites use your own CA.
#   deploy/make-certs.sh [DIR] [COORDINATOR_NAME_OR_IP ...]
set -euo pipefail
dir="${1:-$(dirname "$0")/certs}"
shift || true
names=("localhost" "127.0.0.1" "$@")
mkdir -p "$dir"
cd "$dir"
san="subjectAltName="
for n in "${names[@]}"; do
  if [[ "$n" =~ ^[0-9.]+$ ]]; then san+="IP:$n,"; else san+="DNS:$n,"; fi
done
san="${san%,}"
openssl req -x509 -newkey rsa:2048 -nodes -days 365 -subj "/CN=ata test CA" \
  -keyout ca.key -out ca.pem 2>/dev/null
for who in coordinator worker; do
  openssl req -newkey rsa:2048 -nodes -subj "/CN=ata $who" \
    -keyout "$who.key" -out "$who.csr" 2>/dev/null
  openssl x509 -req -in "$who.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -days 365 \
    -extfile <(echo "$san") -out "$who.pem" 2>/dev/null
  rm "$who.csr"
done
echo "CA, coordinator and worker certificates in $(pwd) (names: ${names[*]})"
