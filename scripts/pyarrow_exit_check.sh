#!/usr/bin/env bash
# How often a pyarrow read aborts at interpreter exit ("terminate called without an active
# exception", apache/arrow#34314: a thread pool torn down while a worker is alive), with its
# thread pools on and off, while every core is kept busy as it is during the test suite.
# The advice of docs/sweeps.md for reading trials.parquet while a sweep runs rests on it.
# Usage: scripts/pyarrow_exit_check.sh [READS]   (default 300 per read)
set -euo pipefail
source "$(dirname "$0")/env.sh"
reads="${1:-300}"
dir="$(mktemp -d)"
busy=()
cleanup() { kill "${busy[@]}" 2>/dev/null || true; rm -rf "$dir"; }
trap cleanup EXIT
"$GRASP_PYTHON" -c "import pyarrow as pa, pyarrow.parquet as pq, sys; pq.write_table(pa.table({'trial': list(range(5)), 'w': [0.5] * 5}), sys.argv[1] + '/t.parquet')" "$dir"
for _ in $(seq 1 "$(nproc)"); do (while :; do :; done) & busy+=($!); done
head="import pyarrow as pa, pyarrow.parquet as pq, sys; d = sys.argv[1] + '/t.parquet'"
for read in \
  "pq.read_table(pa.BufferReader(open(d, 'rb').read()))" \
  "pq.read_table(pa.BufferReader(open(d, 'rb').read()), use_threads=False, pre_buffer=False)" \
  "pq.read_table(d)"; do
  aborts=0
  # The loop's stderr too: the shell reports each abort there.
  for _ in $(seq 1 "$reads"); do
    ("$GRASP_PYTHON" -c "$head; print($read.to_pylist())" "$dir") > /dev/null 2>&1 || aborts=$((aborts + 1))
  done 2> /dev/null
  echo "$aborts of $reads failed: $read"
done
echo "CPU: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) cores kept busy"
