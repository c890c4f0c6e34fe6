# Sourced by the scripts: one place for the cache and build locations.
# The cache lives outside the clone so that fresh clones (CI) reuse libtorch and compiled
# dependencies; the cold path (an empty cache) works the same, only slower.
GRASP_CACHE="${GRASP_CACHE:-$HOME/.cache/grasp-pipeline}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$GRASP_CACHE/target}"
# The resolved libtorch path (not the clone's .libtorch link): torch-sys then sees the same
# LIBTORCH in every clone and its C++ wrapper is not rebuilt.
if [ -e .libtorch ]; then
  export LIBTORCH="$(cd .libtorch && pwd -P)"
fi
GRASP_BIN="$CARGO_TARGET_DIR/release/grasp"
# The Python with pyarrow and duckdb (set up by setup.sh), for the Parquet read-back tests.
if [ -e "$GRASP_CACHE/python" ]; then
  export GRASP_PYTHON="$GRASP_CACHE/python"
fi
