#!/bin/bash
# zenoh over mutual TLS beside zenoh over TCP and iceoryx2, in one invocation of
# `grasp bench pipeline` (each config in turn, in-process eval first as the reference): the
# cost of encrypting a cell's traffic. Certificates are made here with openssl (EC P-256, one
# CA, one certificate for the router and every member, CN/SAN localhost) and removed after.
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
ssl() { openssl "$@" > /dev/null 2>&1 || { echo "openssl $*: failed" >&2; exit 1; }; }
key=(-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes)
ssl req -x509 "${key[@]}" -keyout "$work/ca.key" -out "$work/ca.pem" -days 2 -subj /CN=bench-ca
printf 'subjectAltName=DNS:localhost\nbasicConstraints=CA:FALSE\n' > "$work/san.ext"
ssl req "${key[@]}" -keyout "$work/cell.key" -out "$work/cell.csr" -subj /CN=localhost
ssl x509 -req -in "$work/cell.csr" -CA "$work/ca.pem" -CAkey "$work/ca.key" -CAcreateserial -out "$work/cell.pem" -days 2 -extfile "$work/san.ext"
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
# configs/zenoh-local.toml with TLS endpoints and the certificates ([zenoh] is its last table).
sed -e 's|^cell = "zlocal"|cell = "zlocaltls"|' -e "s|tcp/127.0.0.1:7447|tls/localhost:$port|g" configs/zenoh-local.toml > "$work/zenoh-tls.toml"
cat >> "$work/zenoh-tls.toml" <<TOML
tls_ca_file = "$work/ca.pem"
tls_cert_file = "$work/cell.pem"
tls_key_file = "$work/cell.key"
tls_mtls = true
TOML
echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores"
"$GRASP_BIN" bench pipeline --dataset "$DATA" --scorers "$SCORERS" --config "configs/local.toml,configs/zenoh-local.toml,$work/zenoh-tls.toml"
