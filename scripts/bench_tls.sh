#!/bin/bash
# zenoh over mutual TLS beside zenoh over TCP and iceoryx2, in one invocation of
# `grasp bench pipeline` (each config in turn, in-process eval first as the reference): the
# cost of encrypting a cell's traffic. Certificates are made here (scripts/tls_certs.sh: one
# CA, one certificate for the router and every member, SAN localhost) and removed after.
# TLS is grasp's own (grasp-wire-zenoh/src/tls.rs: a terminator before the router, a forwarder
# per member), with zenoh on loopback TCP behind it: zenoh 1.10's TLS link reads and writes one
# rustls stream from two tasks at once (eclipse-zenoh/zenoh#2557) and failed this bench.
# SHARED_MEMORY=false runs both zenoh cells without shared memory, as across hosts, so that
# every frame crosses the TLS tunnels.
# usage: scripts/bench_tls.sh [DATASET]
#   (env: SCORERS=2, SHARED_MEMORY=true, GRASP=path/to/grasp for another build's binaries)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
GRASP_BIN=${GRASP:-$GRASP_BIN}
DATA="${1:-../shared/datasets/cornell-sample}"
SCORERS="${SCORERS:-2}"
SHARED_MEMORY="${SHARED_MEMORY:-true}"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
source scripts/tls_certs.sh
make_cell_certs "$work" DNS:localhost
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
# configs/zenoh-local.toml as it is or without shared memory, and the same with TLS endpoints
# and the certificates ([zenoh] is its last table).
tcp="configs/zenoh-local.toml"
if [ "$SHARED_MEMORY" = false ]; then
  tcp="$work/zenoh-noshm.toml"
  sed -e 's|^cell = "zlocal"|cell = "zlocalnoshm"|' -e 's/^shared_memory = true/shared_memory = false/' configs/zenoh-local.toml > "$tcp"
  grep -q '^shared_memory = false' "$tcp"
fi
sed -e 's|^cell = "zlocal.*"|cell = "zlocaltls"|' -e "s|tcp/127.0.0.1:7447|tls/localhost:$port|g" "$tcp" > "$work/zenoh-tls.toml"
append_tls_config "$work/zenoh-tls.toml" "$work"
echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores; shared memory: $SHARED_MEMORY; $GRASP_BIN"
"$GRASP_BIN" bench pipeline --dataset "$DATA" --scorers "$SCORERS" --config "configs/local.toml,$tcp,$work/zenoh-tls.toml"
