#!/bin/bash
# Builds grasp-pipeline:local from this checkout's release binaries (cargo build --release
# --workspace first), models and configs, on the local base image.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
bash scripts/docker_base.sh
ctx="$CARGO_TARGET_DIR/docker-context"
rm -rf "$ctx"
mkdir -p "$ctx/bin"
for b in grasp camera-ingest preprocess swarm-orchestrator cnn-scorer; do
  cp "$CARGO_TARGET_DIR/release/$b" "$ctx/bin/"
done
cp -r models configs "$ctx/"
DOCKER_BUILDKIT=0 docker build -q -t grasp-pipeline:local -f docker/Dockerfile "$ctx" >/dev/null
echo "docker_image: grasp-pipeline:local built; torch mounts from $(cd "$LIBTORCH/.." && pwd -P)" >&2
