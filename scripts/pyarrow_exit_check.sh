#!/usr/bin/env bash
# How often pyarrow's threaded read of an in-memory Parquet buffer aborts at interpreter exit
# ("terminate called without an active exception", apache/arrow#34314), against the same read
# on one thread. README's advice for reading trials.parquet while a sweep runs rests on it.
# Usage: scripts/pyarrow_exit_check.sh [READS]   (default 500 per mode)
set -euo pipefail
source "$(dirname "$0")/env.sh"
reads="${1:-500}"
dir="$(mktemp -d)"
trap 'rm -rf "$dir"' EXIT
"$GRASP_PYTHON" -c "import pyarrow as pa, pyarrow.parquet as pq, sys; pq.write_table(pa.table({'trial': list(range(5)), 'w': [0.5] * 5}), sys.argv[1] + '/t.parquet')" "$dir"
for threads in True False; do
  read="import pyarrow as pa, pyarrow.parquet as pq, sys; data = open(sys.argv[1] + '/t.parquet', 'rb').read(); print(pq.read_table(pa.BufferReader(data), use_threads=$threads).to_pylist())"
  aborts=0
  for _ in $(seq 1 "$reads"); do
    ("$GRASP_PYTHON" -c "$read" "$dir") > /dev/null 2>&1 || aborts=$((aborts + 1))
  done
  echo "use_threads=$threads: $aborts of $reads reads failed ($(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs))"
done
