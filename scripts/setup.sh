#!/usr/bin/env bash
# Idempotent set-up: libtorch for tch 0.27 from PyPI's torch 2.15.0 in a cache outside the
# clone (so fresh clones and CI runs reuse it), linked into the repo as .libtorch, plus the
# Python readers the tests use to read Parquet back. Safe to run any number of times.
set -euo pipefail
cd "$(dirname "$0")/.."

TORCH_VERSION=2.15.0
CACHE="${GRASP_CACHE:-$HOME/.cache/grasp-pipeline}"
VENV="$CACHE/venv-torch-$TORCH_VERSION"
PY="$VENV/bin/python"

have_torch() {
  [ -x "$PY" ] && "$PY" -c "import torch, sys; sys.exit(0 if torch.__version__.split('+')[0] == '$TORCH_VERSION' else 1)" 2>/dev/null
}

if ! have_torch; then
  echo "setup: installing torch==$TORCH_VERSION into $VENV (about 1 minute, 5 GB)"
  mkdir -p "$CACHE"
  rm -rf "$VENV"
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet --disable-pip-version-check "torch==$TORCH_VERSION"
  have_torch || { echo "setup: torch $TORCH_VERSION did not import from $VENV" >&2; exit 1; }
fi

# Installs the pinned PyPI packages ("name==version" ...) into the venv unless every one is
# there at exactly that version.
pip_pinned() {
  if ! "$PY" - "$@" 2>/dev/null <<'PYEOF'
import importlib.metadata as m, sys
sys.exit(0 if all(m.version(p.split("==")[0]) == p.split("==")[1] for p in sys.argv[1:]) else 1)
PYEOF
  then
    echo "setup: installing $* into $VENV"
    "$VENV/bin/pip" install --quiet --disable-pip-version-check "$@"
  fi
}

# Parquet readers outside the project, for the tests that read runs and sweeps back, the
# one-liners of docs/sweeps.md among them.
pip_pinned pyarrow==26.0.1 duckdb==2.0.1 polars==2.2.0
# A zenoh client that is not ours, for the live cell's tests (the version of the Rust zenoh in
# the tree).
pip_pinned eclipse-zenoh==1.10.2
# ROS 2 tooling that is not ours, for the live cell's tests: rosbags' CDR serialiser writes the
# sensor_msgs messages a ROS 2 camera publishes; mcap and mcap-ros2-support read recordings.
pip_pinned rosbags==0.11.9 mcap==1.6.0 mcap-ros2-support==0.6.0
# Python's Prometheus client, whose parser reads the cell's /metrics in the tests.
pip_pinned prometheus_client==0.27.0
# From Debian's packages: the font the report's plots are labelled with, and a headless
# browser for the test that screenshots a report page.
need=()
[ -f /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf ] || need+=(fonts-dejavu-core)
command -v chromium >/dev/null 2>&1 || need+=(chromium)
if [ "${#need[@]}" -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "setup: installing ${need[*]} from Debian's packages"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
  else
    echo "setup: ${need[*]} missing and not installable here (needs root and apt-get): grasp report and its tests will fail" >&2
  fi
fi

# A launcher (not a symlink: a venv's python must be started by its own path).
rm -f "$CACHE/python"
printf '#!/bin/sh\nexec "%s" "$@"\n' "$PY" > "$CACHE/python"
chmod +x "$CACHE/python"

TORCH_DIR="$("$PY" -c 'import torch, pathlib; print(pathlib.Path(torch.__file__).parent)' 2>/dev/null)"
ln -sfn "$TORCH_DIR" .libtorch
echo "setup: libtorch at $TORCH_DIR (linked as .libtorch)"
