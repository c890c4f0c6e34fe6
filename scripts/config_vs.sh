#!/usr/bin/env bash
# `grasp run` on the Cornell sample with cell settings changed per variant, alternating the
# variants within each round, so the figures of one invocation compare like with like on a
# noisy machine. Each variant is KEY=VALUE[,KEY=VALUE...]: every `KEY = ...` line of the base
# config gets VALUE (so `frames_in_flight=0` is the shipped default rule, `threads=1` one
# scorer core). The base is configs/local.toml, or $BASE.
# Usage: [BASE=CONFIG] scripts/config_vs.sh SCORERS ROUNDS VARIANT...
#   e.g. scripts/config_vs.sh 2 2 frames_in_flight=12 frames_in_flight=0 frames_in_flight=66
#        scripts/config_vs.sh 1 3 threads=0 threads=1
#        BASE=configs/zenoh-local.toml scripts/config_vs.sh 2 2 frames_in_flight=0 frames_in_flight=64,cache_frames=128
#        BASE=configs/zenoh-local.toml scripts/config_vs.sh 2 6 'peer_listen=["tcp/127.0.0.1:0"]' \
#          'peer_listen=["tcp/127.0.0.1:0"],coalesce=false'
# Ends with each variant's median images/s over the rounds.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
n=${1:?usage: scripts/config_vs.sh SCORERS ROUNDS KEY=VALUE...}
rounds=${2:?rounds}
shift 2
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT
echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $n scorer(s)"
base=${BASE:-configs/local.toml}
echo "base: $base"
i=0
for v in "$@"; do
  sed -e "s/^cell = .*/cell = \"vs$i\"/" "$base" > "$T/v$i.toml"
  IFS=, read -ra settings <<< "$v"
  for kv in "${settings[@]}"; do
    key=${kv%%=*} value=${kv#*=}
    grep -q "^$key = " "$base" || { echo "$base has no '$key = ...' line" >&2; exit 2; }
    sed -i -e "s|^$key = .*|$key = $value|" "$T/v$i.toml"
  done
  i=$((i + 1))
done
for r in $(seq "$rounds"); do
  i=0
  for v in "$@"; do
    rm -rf "$T/run"
    "$GRASP_BIN" run --config "$T/v$i.toml" --scorers "$n" --out "$T/run" --json "$T/r.json" --quiet > /dev/null 2>&1
    python3 -c 'import json, sys; r = json.load(open(sys.argv[1])); ips, top = r["images_per_second"], 100 * r["accuracy_top1"]; print(f"{sys.argv[2]:<36} round {sys.argv[3]}: {ips:6.2f} images/s  top-1 {top:.1f}%")' \
      "$T/r.json" "$v" "$r" | tee -a "$T/rounds"
    i=$((i + 1))
  done
done
python3 - "$T/rounds" <<'EOF'
import re, statistics, sys
by = {}
for line in open(sys.argv[1]):
    m = re.match(r"(.*?)\s+round \d+:\s+([\d.]+) images/s", line)
    by.setdefault(m.group(1), []).append(float(m.group(2)))
for v, xs in by.items():
    print(f"{v:<36} median {statistics.median(xs):6.2f} images/s over {len(xs)} rounds")
EOF
