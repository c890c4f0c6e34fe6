#!/usr/bin/env bash
# `grasp run` (the pipeline: ingest, preprocess, orchestrator, N scorers over iceoryx2) of this
# build beside a baseline build's, alternating, on the Cornell sample with the shipped model.
# The baseline folder must hold its grasp and its four service binaries.
# Usage: scripts/pipeline_vs.sh BASELINE_BIN_DIR [ROUNDS] [extra grasp run flags for this build]
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
BASE=${1:?usage: scripts/pipeline_vs.sh BASELINE_BIN_DIR [ROUNDS] [flags]}
ROUNDS=${2:-2}
shift $(( $# >= 2 ? 2 : 1 ))
T=$(mktemp -d)
echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')"
for n in 1 2; do
  for r in $(seq "$ROUNDS"); do
    for who in baseline this; do
      if [ "$who" = baseline ]; then bin="$BASE/grasp"; extra=(); else bin="$GRASP_BIN"; extra=("$@"); fi
      rm -rf "$T/run"
      "$bin" run --scorers "$n" --cell "vs-$who" --out "$T/run" --json "$T/r.json" --quiet "${extra[@]}" > /dev/null 2>&1
      python3 -c "import json; r = json.load(open('$T/r.json')); print(f\"{'$who':<9} scorers {$n} round {$r}: {r['images_per_second']:6.2f} images/s  top-1 {100*r['accuracy_top1']:.1f}%  evaluations/image {r['evaluations_per_image_mean']:.0f}\")"
    done
  done
done
rm -rf "$T"
