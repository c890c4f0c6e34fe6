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

# Parquet readers outside the project (pyarrow, DuckDB, polars), for the tests that read runs
# and sweeps back, the one-liners of docs/sweeps.md among them.
PYARROW_VERSION=26.0.1
DUCKDB_VERSION=2.0.1
POLARS_VERSION=2.2.0
if ! "$PY" -c "import pyarrow, duckdb, polars, sys; sys.exit(0 if (pyarrow.__version__, duckdb.__version__, polars.__version__) == ('$PYARROW_VERSION', '$DUCKDB_VERSION', '$POLARS_VERSION') else 1)" 2>/dev/null; then
  echo "setup: installing pyarrow==$PYARROW_VERSION duckdb==$DUCKDB_VERSION polars==$POLARS_VERSION into $VENV"
  "$VENV/bin/pip" install --quiet --disable-pip-version-check "pyarrow==$PYARROW_VERSION" "duckdb==$DUCKDB_VERSION" "polars==$POLARS_VERSION"
fi
# A zenoh client that is not ours, for the live cell's tests (the version of the Rust zenoh in
# the tree).
ZENOH_VERSION=1.10.2
if ! "$PY" -c "import importlib.metadata as m, sys; sys.exit(0 if m.version('eclipse-zenoh') == '$ZENOH_VERSION' else 1)" 2>/dev/null; then
  echo "setup: installing eclipse-zenoh==$ZENOH_VERSION into $VENV"
  "$VENV/bin/pip" install --quiet --disable-pip-version-check "eclipse-zenoh==$ZENOH_VERSION"
fi
# ROS 2 tooling that is not ours, for the live cell's tests: rosbags' CDR serialiser writes the
# sensor_msgs messages a ROS 2 camera publishes; mcap and mcap-ros2-support read recordings.
ROSBAGS_VERSION=0.11.9
MCAP_VERSION=1.6.0
MCAP_ROS2_VERSION=0.6.0
if ! "$PY" -c "import importlib.metadata as m, sys; sys.exit(0 if (m.version('rosbags'), m.version('mcap'), m.version('mcap-ros2-support')) == ('$ROSBAGS_VERSION', '$MCAP_VERSION', '$MCAP_ROS2_VERSION') else 1)" 2>/dev/null; then
  echo "setup: installing rosbags==$ROSBAGS_VERSION mcap==$MCAP_VERSION mcap-ros2-support==$MCAP_ROS2_VERSION into $VENV"
  "$VENV/bin/pip" install --quiet --disable-pip-version-check "rosbags==$ROSBAGS_VERSION" "mcap==$MCAP_VERSION" "mcap-ros2-support==$MCAP_ROS2_VERSION"
fi
# Python's Prometheus client, whose parser reads the cell's /metrics in the tests.
PROMETHEUS_VERSION=0.27.0
if ! "$PY" -c "import importlib.metadata as m, sys; sys.exit(0 if m.version('prometheus_client') == '$PROMETHEUS_VERSION' else 1)" 2>/dev/null; then
  echo "setup: installing prometheus_client==$PROMETHEUS_VERSION into $VENV"
  "$VENV/bin/pip" install --quiet --disable-pip-version-check "prometheus_client==$PROMETHEUS_VERSION"
fi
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
