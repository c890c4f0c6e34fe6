#!/bin/bash
# Builds grasp-pipeline:local, an image that runs on any machine with a Docker engine: the
# workspace's five release binaries (rebuilt first if any source is newer), the libtorch
# libraries they load (CPU only; copied from the set-up cache, found by ldd), the shipped
# models and configs, on the base image of the build host's Debian release (docker_base.sh).
# The binaries' rpath is set to $ORIGIN/../lib, so the image needs no mount but data and
# output. Prints the image's size.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
IMAGE=grasp-pipeline:local
BINS="grasp camera-ingest preprocess swarm-orchestrator cnn-scorer"
base="$(bash scripts/docker_base.sh)"

# Built or verified: a binary older than a tracked source, or missing, means a build.
stale=""
for b in $BINS; do
  f="$CARGO_TARGET_DIR/release/$b"
  if [ ! -x "$f" ] || git ls-files -z -- Cargo.toml Cargo.lock .cargo shared services | xargs -0 -I{} find {} -newer "$f" | grep -q .; then
    stale="$b"
    break
  fi
done
if [ -n "$stale" ]; then
  echo "docker_image: $stale is missing or older than the sources; building the release binaries" >&2
  cargo build --release --locked $(for b in $BINS; do printf -- '-p %s ' "$b"; done) >&2
fi

command -v patchelf >/dev/null || { apt-get install -y patchelf >/dev/null 2>&1 || { apt-get update >/dev/null && apt-get install -y patchelf >/dev/null; }; }
ctx="$CARGO_TARGET_DIR/docker-context"
rm -rf "$ctx"
mkdir -p "$ctx/bin" "$ctx/lib"
for b in $BINS; do
  cp "$CARGO_TARGET_DIR/release/$b" "$ctx/bin/"
done
# Every library the binaries load from outside the system's folders (libtorch, its OpenMP):
# the system's own come with the base image, which is the build host's release.
cache="$(cd "$GRASP_CACHE" && pwd -P)"
for b in $BINS; do
  ldd "$ctx/bin/$b"
done | awk '$2 == "=>" && $3 ~ /^\// { print $3 }' | sort -u | while read -r lib; do
  real="$(readlink -f "$lib")"
  case "$real" in
    "$cache"/*) cp "$real" "$ctx/lib/$(basename "$lib")" ;;
  esac
done
if ldd "$ctx/bin/grasp" | grep -q "not found"; then
  echo "docker_image: the grasp binary needs a library that ldd cannot find:" >&2
  ldd "$ctx/bin/grasp" | grep "not found" >&2
  exit 1
fi
for b in $BINS; do
  patchelf --set-rpath '$ORIGIN/../lib' "$ctx/bin/$b"
done
cp -r models configs "$ctx/"
# BuildKit where buildx is installed (Docker's default builder then); the legacy builder
# otherwise, which every engine has.
if docker buildx version >/dev/null 2>&1; then builder=1; else builder=0; fi
DOCKER_BUILDKIT=$builder docker build -q --build-arg "BASE=$base" -t "$IMAGE" -f docker/Dockerfile "$ctx" >/dev/null
size=$(docker image inspect -f '{{.Size}}' "$IMAGE")
echo "docker_image: $IMAGE built on $base, $((size / 1000000)) MB (libraries: $(du -sm "$ctx/lib" | cut -f1) MB)" >&2
