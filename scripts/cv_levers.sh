#!/usr/bin/env bash
# Cross-validated accuracy of a detector setting on fold models that `grasp crossval` wrote:
# pooled over the 5 folds, mean over PSO seeds 1-3 (one image is 1.5 points of 66).
# Usage: scripts/cv_levers.sh SPLIT FOLD_MODELS_DIR [grasp eval flags...]   (env: SEEDS="1 2 3")
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
split=${1:?usage: scripts/cv_levers.sh object|category FOLD_MODELS_DIR [flags]}
dir=${2:?fold models dir}
shift 2
T=$(mktemp -d)
SEEDS=${SEEDS:-1 2 3}
for s in $SEEDS; do
  "$GRASP_BIN" eval --fold-models "$dir" --folds 5 --split "$split" --seed "$s" "$@" --quiet --json "$T/s$s.json" > /dev/null
done
python3 - "$T" "$split" "$*" $SEEDS <<'PY'
import json, sys
t, split, flags, seeds = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
r = [json.load(open(f"{t}/s{s}.json")) for s in seeds]
m = lambda k: sum(x[k] for x in r) / len(r)
print(f"{split:<9} [{flags or 'defaults'}] top-1 {100*m('accuracy_top1'):.1f}%  top-5 {100*m('accuracy_topk'):.1f}%  evaluations/image {m('evaluations_per_image_mean'):.0f}  ({r[0]['images']} images, seeds {seeds[0]}-{seeds[-1]})")
PY
rm -rf "$T"
