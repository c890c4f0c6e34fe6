#!/usr/bin/env bash
# Live-cell latency beside in-process single-image latency, in one run on this machine:
#   1. `grasp eval --workers 1 --in-flight 1` over the sample (one image at a time, every core);
#   2. `grasp live` with a Python camera (eclipse-zenoh) putting FRAMES frames at RATE Hz:
#      publish-to-grasps-received p50 / p99; then 2 and 4 cameras above capacity;
#   3. the same camera through a batch cell's 2 scorers (`grasp live --cell-config`).
# All with configs/live.toml and the RGB model. Usage: scripts/bench_live.sh [FRAMES] [RATE]
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
FRAMES="${1:-200}"
RATE="${2:-2}"
DATA=../shared/datasets/cornell-sample
MODEL=models/graspnet-rgb.gnet
CONFIG=configs/live.toml
OUT="$(mktemp -d)"
trap 'kill "$LIVE" 2>/dev/null || true; rm -rf "$OUT"' EXIT
echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores; commit $(git rev-parse --short HEAD); $(date -u +%F)"
"$GRASP_BIN" eval --dataset "$DATA" --model "$MODEL" --config "$CONFIG" --workers 1 --in-flight 1 --json "$OUT/eval.json" --quiet >/dev/null
"$GRASP_PYTHON" -c "
import json
r = json.load(open('$OUT/eval.json'))
ms = sorted(p['ms'] for p in r['per_image'])
q = lambda f: ms[min(len(ms) - 1, int(f * len(ms)))]
print('in-process single image: p50 %.1f ms, p99 %.1f ms, mean %.1f ms over %d images (%s)' % (q(0.5), q(0.99), r['ms_per_image_mean'], r['images'], r['engine']['precision']))"
PORT=$("$GRASP_PYTHON" -c "import socket; s = socket.socket(); s.bind(('127.0.0.1', 0)); print(s.getsockname()[1])")
"$GRASP_BIN" live --cell bench-live --listen "tcp/127.0.0.1:$PORT" --model "$MODEL" --config "$CONFIG" 2>"$OUT/live.log" &
LIVE=$!
until grep -q "Ctrl-C stops it" "$OUT/live.log"; do sleep 0.1; done
"$GRASP_PYTHON" scripts/live_latency.py "tcp/127.0.0.1:$PORT" bench-live "$FRAMES" "$RATE" "$DATA"/pcd01*r.png
# Several cameras at once, each far above what the cell serves: every camera's share of the
# served frames, its drops and the age of what it is served.
for CAMERAS in 2 4; do
  echo "cameras: $CAMERAS at 30 Hz each for 10 s"
  "$GRASP_PYTHON" scripts/live_cameras.py "tcp/127.0.0.1:$PORT" bench-live "$CAMERAS" 30 10 "$DATA"/pcd01*r.png
done
# The same camera through a batch cell's two scorers (`grasp live --cell-config`, a shared-memory
# cell of its own): the latency of the scaled-out path.
kill "$LIVE" 2>/dev/null || true
wait "$LIVE" 2>/dev/null || true
sed 's/^cell = "local"/cell = "bench-live-scorers"/' configs/local.toml > "$OUT/cell.toml"
PORT=$("$GRASP_PYTHON" -c "import socket; s = socket.socket(); s.bind(('127.0.0.1', 0)); print(s.getsockname()[1])")
"$GRASP_BIN" live --cell bench-live-cell --listen "tcp/127.0.0.1:$PORT" --model "$MODEL" --config "$CONFIG" \
  --cell-config "$OUT/cell.toml" --scorers 2 --record "$OUT/runs" 2>"$OUT/live-cell.log" &
LIVE=$!
until grep -q "Ctrl-C stops it" "$OUT/live-cell.log"; do sleep 0.1; done
echo "through a cell with 2 scorers:"
"$GRASP_PYTHON" scripts/live_latency.py "tcp/127.0.0.1:$PORT" bench-live-cell "$FRAMES" "$RATE" "$DATA"/pcd01*r.png
kill "$LIVE"
wait "$LIVE" || true
