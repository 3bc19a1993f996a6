#!/usr/bin/env bash
# A certificate authority and one certificate per principal, for mutual TLS between every process
# and its router and between the routers: deploy/make-certs.sh [DIR]   (default deploy/pki/)
#
# Principals (the certificate's common name is what the routers' ACLs match, deploy/acl.py):
#   one per process of deploy/system.toml (vision, detect, refine, motion, orchestrator, sim: the
#   camera and arm drivers), one per router (router-gpu-box, router-wheelchair), the operator (the
#   person's CLI and GUI, the only one who may read the routers' admin space) and a viewer (reads
#   events, images and health, nothing else).
# Idempotent: what exists and is still valid for 30 days is kept; run again to add what is missing.
# Routers' certificates name the hosts they are reached by: HITL_ROUTER_HOSTS (space-separated DNS
# names or IPs, default "localhost 127.0.0.1 gpu-box.local wheelchair.local 10.14.0.1 10.14.0.2").
# Keys are 0600 in a 0700 folder; deploy/pki/ is git-ignored. Keep ca.key off the robot once the
# certificates are made (it signs new principals).
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
dir=${1:-${HITL_PKI:-$repo/deploy/pki}}
days=${HITL_CERT_DAYS:-825}
hosts=${HITL_ROUTER_HOSTS:-localhost 127.0.0.1 gpu-box.local wheelchair.local 10.14.0.1 10.14.0.2}
principals=(vision detect refine motion orchestrator sim operator viewer router-gpu-box router-wheelchair)
umask 077
mkdir -p "$dir"
chmod 700 "$dir"

fresh() {  # a certificate that exists, verifies against our CA and lives for 30 more days
  [ -f "$1.crt" ] && [ -f "$1.key" ] && openssl x509 -in "$1.crt" -noout -checkend 2592000 >/dev/null 2>&1 &&
    { [ "$1" = "$dir/ca" ] || openssl verify -CAfile "$dir/ca.crt" "$1.crt" >/dev/null 2>&1; }
}

if ! fresh "$dir/ca"; then
  openssl req -x509 -new -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -sha256 \
    -days "$((days + 365))" -subj "/O=hitl/CN=hitl-ca" -keyout "$dir/ca.key" -out "$dir/ca.crt" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
  echo "made CA $dir/ca.crt"
  for p in "${principals[@]}"; do rm -f "$dir/$p.crt"; done  # re-sign everything
fi

for p in "${principals[@]}"; do
  fresh "$dir/$p" && continue
  # Every certificate names localhost (a service's own router may verify it); routers add their hosts.
  san="DNS:localhost,IP:127.0.0.1"
  if [[ $p == router-* ]]; then
    for h in $hosts; do
      if [[ $h =~ ^[0-9.]+$ ]]; then entry="IP:$h"; else entry="DNS:$h"; fi
      [[ ",$san," == *",$entry,"* ]] || san+=",$entry"
    done
  fi
  ext=$(mktemp)
  printf 'basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=%s\n' "$san" >"$ext"
  openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -sha256 \
    -subj "/O=hitl/CN=$p" -keyout "$dir/$p.key" -out "$dir/$p.csr" 2>/dev/null
  openssl x509 -req -in "$dir/$p.csr" -CA "$dir/ca.crt" -CAkey "$dir/ca.key" -CAcreateserial \
    -days "$days" -sha256 -extfile "$ext" -out "$dir/$p.crt" 2>/dev/null
  rm -f "$dir/$p.csr" "$ext"
  echo "made $dir/$p.crt (CN=$p)"
done
chmod 600 "$dir"/*.key
chmod 644 "$dir"/*.crt
