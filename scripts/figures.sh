#!/usr/bin/env bash
# Reproduces the figures of models/MODEL_CARD.md and DESIGN.md (about 45 minutes on 2 cores).
# Every command is a plain `grasp` call; results land in out/figures/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
cargo build --release -p grasp
G="$GRASP_BIN"
O=out/figures
mkdir -p "$O"

# The shipped model: all 66 sample images, the default training config.
"$G" train --out "$O/graspnet-default.gnet" --report "$O/train-report.json"

# Cross-validation, object-wise (unseen objects) and image-wise, image-estimated crop centre.
"$G" crossval --folds 5 --split object --out "$O/cv-object" | tee "$O/cv-object.txt"
"$G" crossval --folds 5 --split image --out "$O/cv-image" | tee "$O/cv-image.txt"
# The same with label-centred crops (as GR-ConvNet's evaluation crops).
"$G" crossval --folds 5 --split object --center labels --out "$O/cv-object-labels" | tee "$O/cv-object-labels.txt"

# Accuracy / latency trade-off of the search on the object-wise fold models.
for s in "16 6" "24 8" "24 10" "32 10" "48 15"; do
  set -- $s
  "$G" eval --fold-models "$O/cv-object" --folds 5 --swarm-size "$1" --max-iter "$2" --quiet --json "$O/tradeoff-$1x$2.json" | sed -n '4,11p' | sed "s/^/[$1 x $2] /"
done | tee "$O/tradeoff.txt"

# Architecture candidates (paper width), object-wise.
for a in final-s2 final-block alexnet; do
  "$G" crossval --folds 5 --split object --arch "$a" --out "$O/cv-arch-$a" | tee "$O/cv-arch-$a.txt"
done

# Throughput.
"$G" bench | tee "$O/bench.txt"
