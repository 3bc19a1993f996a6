#!/usr/bin/env bash
# Start, stop or show one machine's supervisor: deploy/supervise.sh MACHINE up|down|status [--loopback]
#   MACHINE    gpu-box or wheelchair
#   --loopback both machines on this one (what `make up` does): the GPU box router listens on
#              127.0.0.1:${HITL_GPU_BOX_PORT:-7447}, the wheelchair router on :${HITL_WHEELCHAIR_PORT:-7448}
#              and connects to the GPU box's.
# Every link is mutual TLS with the certificates in HITL_PKI (machine.env; made by deploy/make-certs.sh
# on the first `up` if missing) and the routers enforce the ACL of deploy/system.toml.
# Settings come from deploy/MACHINE/machine.env; a variable already set in the environment wins.
set -euo pipefail
usage() { echo "usage: $0 gpu-box|wheelchair up|down|status [--loopback]" >&2; exit 2; }
[ $# -ge 2 ] || usage
machine=$1 action=$2 loopback=${3:-}
case $machine in gpu-box|wheelchair) ;; *) usage ;; esac
repo=$(cd "$(dirname "$0")/.." && pwd)

if [ "$loopback" = "--loopback" ]; then
  gpu=tls/localhost:${HITL_GPU_BOX_PORT:-7447} wc=tls/localhost:${HITL_WHEELCHAIR_PORT:-7448}
  export HITL_GPU_BOX_LISTEN=$gpu HITL_GPU_BOX_ENDPOINT=$gpu HITL_WHEELCHAIR_LISTEN=$wc
  if [ "$machine" = gpu-box ]; then export HITL_ROUTER=$gpu; else export HITL_ROUTER=$wc; fi
fi
while IFS='=' read -r key value; do
  case $key in ''|\#*) continue ;; esac
  [ -n "${!key+x}" ] || export "$key=$value"
done < "$repo/deploy/$machine/machine.env"
export HITL_REPO=$repo HITL_BIN=${HITL_BIN:-$repo/.venv/bin}
case $HITL_PKI in /*) ;; *) HITL_PKI=$repo/$HITL_PKI ;; esac
export HITL_PKI
export HITL_RUN_DIR=${HITL_RUN_ROOT:-$repo/run}/$machine
conf=$repo/deploy/$machine/supervisord.conf
ctl() { "$HITL_BIN/supervisorctl" -c "$conf" "$@"; }
# Wait until this machine's router accepts TCP connections (RUNNING only means "started").
router_ready() {
  local hostport=${HITL_ROUTER#*/}
  for _ in $(seq 100); do
    (exec 3<>"/dev/tcp/${hostport%:*}/${hostport##*:}") 2>/dev/null && return 0
    sleep 0.3
  done
  echo "$machine: router at $HITL_ROUTER does not accept connections" >&2; return 1
}
running() { [ -f "$HITL_RUN_DIR/supervisord.pid" ] && kill -0 "$(cat "$HITL_RUN_DIR/supervisord.pid")" 2>/dev/null; }

case $action in
  up)
    mkdir -p "$HITL_RUN_DIR"
    [ -f "$HITL_PKI/ca.crt" ] || bash "$repo/deploy/make-certs.sh" "$HITL_PKI" >/dev/null
    running || "$HITL_BIN/supervisord" -c "$conf"
    for _ in $(seq 100); do  # up to 30 s for every program to reach RUNNING
      states=$(ctl status 2>/dev/null || true)
      if [ -n "$states" ] && ! grep -qv " RUNNING " <<<"$states"; then echo "$states"; router_ready; exit; fi
      sleep 0.3
    done
    ctl status || true
    echo "$machine: not every program is running; logs in $HITL_RUN_DIR" >&2; exit 1 ;;
  down)
    running || { echo "$machine: not running"; exit 0; }
    pid=$(cat "$HITL_RUN_DIR/supervisord.pid")
    ctl shutdown >/dev/null
    for _ in $(seq 100); do kill -0 "$pid" 2>/dev/null || { echo "$machine: stopped"; exit 0; }; sleep 0.2; done
    echo "$machine: supervisord $pid did not stop within 20 s" >&2; exit 1 ;;
  status) ctl status ;;
  *) usage ;;
esac
