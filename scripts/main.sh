#!/usr/bin/env bash
# The main job on the bundled defaults: set-up (idempotent), release build, then one batch
# job through a local pipeline cell (camera-ingest, preprocess, swarm-orchestrator and two
# cnn-scorers over iceoryx2) on the Cornell sample with the shipped GraspingNet model. Writes
# the evaluation table, the JSON report and the Parquet run (candidates, results, run.json) to
# out/main/, and annotated images from the in-process detector (same grasps) to
# out/main/annotated/. Extra arguments go to `grasp run`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
cargo build --release --workspace --bins
mkdir -p out/main
"$GRASP_BIN" run --scorers 2 --top-k 5 --out out/main/run --json out/main/report.json "$@"
"$GRASP_BIN" eval --top-k 5 --quiet --json out/main/eval.json --annotate out/main/annotated > /dev/null
echo "report: out/main/report.json, run: out/main/run/ (Parquet), annotated images: out/main/annotated/"
