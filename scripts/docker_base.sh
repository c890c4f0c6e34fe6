#!/bin/bash
# Builds the local base image grasp-base:<codename> for the build host's Debian release (the
# binaries link against its glibc), since these machines reach no container registry: a
# minimal Debian root made by debootstrap from Debian's packages, `docker import`ed. The root
# is cached in the set-up cache; the image is built once per Docker daemon. Prints the image's
# name on stdout.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
codename="$(. /etc/os-release && echo "${VERSION_CODENAME:-}")"
[ -n "$codename" ] || { echo "docker_base: /etc/os-release names no VERSION_CODENAME (not Debian?)" >&2; exit 1; }
IMAGE="grasp-base:$codename"
if docker image inspect "$IMAGE" >/dev/null 2>&1; then
  echo "$IMAGE"
  exit 0
fi
command -v debootstrap >/dev/null || { apt-get install -y debootstrap >/dev/null 2>&1 || { apt-get update >/dev/null && apt-get install -y debootstrap >/dev/null; }; }
root="$GRASP_CACHE/debian-$codename-root"
if [ ! -e "$root/.complete" ]; then
  echo "docker_base: debootstrap $codename into $root (a few minutes, once)" >&2
  rm -rf "$root"
  debootstrap --variant=minbase "$codename" "$root" http://deb.debian.org/debian >/dev/null
  touch "$root/.complete"
fi
echo "docker_base: importing $root as $IMAGE" >&2
tar -C "$root" --exclude=./.complete -c . | docker import - "$IMAGE" >/dev/null
echo "$IMAGE"
