#!/usr/bin/env bash
# `grasp run` on the Cornell sample with `[orchestrator] frames_in_flight` set to each K in
# turn (configs/local.toml otherwise), alternating within each round, so the figures of one
# invocation compare like with like on a noisy machine.
# Usage: scripts/frames_in_flight.sh SCORERS ROUNDS K...     (K = 0: the default rule)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
n=${1:?usage: scripts/frames_in_flight.sh SCORERS ROUNDS K...}
rounds=${2:?rounds}
shift 2
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT
echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $n scorer(s)"
for k in "$@"; do
  sed -e "s/^frames_in_flight = 0/frames_in_flight = $k/" -e "s/^cell = \"local\"/cell = \"fif$k\"/" configs/local.toml > "$T/fif$k.toml"
done
for r in $(seq "$rounds"); do
  for k in "$@"; do
    rm -rf "$T/run"
    "$GRASP_BIN" run --config "$T/fif$k.toml" --scorers "$n" --out "$T/run" --json "$T/r.json" --quiet > /dev/null 2>&1
    python3 -c "import json; r = json.load(open('$T/r.json')); print(f\"frames_in_flight {$k:>3} round {$r}: {r['images_per_second']:6.2f} images/s  top-1 {100*r['accuracy_top1']:.1f}%\")"
  done
done
