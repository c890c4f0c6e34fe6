#!/usr/bin/env bash
# The speed levers of the detector, one `grasp bench detector` per lever, each alternating with
# a baseline `grasp` binary in the same invocation. Every row runs this build, so every row has
# the ReLU fused into the convolutions (BENCHMARKS.md, "Speed"); that lever is measured against the
# build before it with `grasp bench detector --baseline OLD_BUILD` (the machines are shared and noisy: only
# ratios measured side by side mean anything). The CV accuracy of each lever comes from
# scripts/cv_levers.sh. Usage: scripts/speed_levers.sh PATH_TO_BASELINE_GRASP [ROUNDS]
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
BASE=${1:?usage: scripts/speed_levers.sh PATH_TO_BASELINE_GRASP [ROUNDS]}
ROUNDS=${2:-3}
# The search as a7a73f7 ran it: full budget, NMS 12 px / 20 deg, no re-ranking.
OLD=$(mktemp --suffix=.toml)
sed -e 's/^nms_center_px = .*/nms_center_px = 12.0/' -e 's/^nms_angle_deg = .*/nms_angle_deg = 20.0/' -e 's/^patience = .*/patience = 0/' -e 's/^rerank = .*/rerank = 0/' configs/grasp.toml > "$OLD"
lever() {
  echo "== $1"
  shift
  "$GRASP_BIN" bench detector --baseline "$BASE" --rounds "$ROUNDS" "${@/#/--eval-arg=}" | grep -E "^(cpu|binary|baseline  |this  |this binary|baseline: median|time split)"
}
lever "folded BatchNorm + fast patch cutting (f32, one image at a time, old search)" --config "$OLD" --precision f32 --workers 1 --in-flight 1
lever "+ two workers x 8 images in flight, merged forward passes" --config "$OLD" --precision f32
lever "+ bf16 where the CPU has bf16 units (--precision auto)" --config "$OLD"
lever "+ NMS 20 px / 30 deg" --rerank 0
lever "+ re-ranking the best 5: the defaults"
lever "+ --patience 2: the fast setting (not the default: ~3 points of category-wise CV top-1)" --patience 2
rm -f "$OLD"
