#!/bin/bash
# zenoh over mutual TLS beside zenoh over TCP and iceoryx2, in one invocation of
# `grasp bench pipeline` (each config in turn, in-process eval first as the reference): the
# cost of encrypting a cell's traffic. Certificates are made here with openssl (EC P-256, one
# CA, one certificate for the router and every member, SAN localhost; scripts/tls_certs.sh) and removed after.
# TLS is grasp's own (grasp-wire-zenoh/src/tls.rs: a terminator before the router, a forwarder
# per member), with zenoh on loopback TCP behind it: zenoh 1.10's TLS link reads and writes one
# rustls stream from two tasks at once (eclipse-zenoh/zenoh#2557) and failed this bench.
# usage: scripts/bench_tls.sh [DATASET]   (env: SCORERS=2)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
DATA="${1:-../shared/datasets/cornell-sample}"
SCORERS="${SCORERS:-2}"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
source scripts/tls_certs.sh
make_cell_certs "$work" DNS:localhost
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
# configs/zenoh-local.toml with TLS endpoints and the certificates ([zenoh] is its last table).
sed -e 's|^cell = "zlocal"|cell = "zlocaltls"|' -e "s|tcp/127.0.0.1:7447|tls/localhost:$port|g" configs/zenoh-local.toml > "$work/zenoh-tls.toml"
append_tls_config "$work/zenoh-tls.toml" "$work"
echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores"
"$GRASP_BIN" bench pipeline --dataset "$DATA" --scorers "$SCORERS" --config "configs/local.toml,configs/zenoh-local.toml,$work/zenoh-tls.toml"
