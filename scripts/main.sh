#!/usr/bin/env bash
# The main job on the bundled defaults: set-up (idempotent), release build, then the detector
# (shipped GraspingNet model + PSO) over the Cornell sample, writing the evaluation table,
# the JSON report and annotated images to out/main/. Extra arguments go to `grasp eval`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
cargo build --release -p grasp
mkdir -p out/main
"$GRASP_BIN" eval --top-k 5 --json out/main/report.json --annotate out/main/annotated "$@"
echo "report: out/main/report.json, annotated images: out/main/annotated/"
