#!/bin/bash
# The same random sweep three ways, alternating, ROUNDS times (side by side on one machine):
#   sequential: --parallel 1 --no-shared-work  (one trial after another, each scored alone)
#   in flight:  --parallel N --no-shared-work  (the trials as one job: frames read, prepared
#               and sent to scorers once; scorers never idle between trials)
#   shared:     --parallel N                   (and identical batches scored once)
# Each sweep's "s this time" excludes the cell's start. Prints wall seconds per way and the
# top-1 of every trial, which must agree across the ways.
# usage: scripts/bench_sweep.sh [DATASET]   (env: TRIALS=6, ROUNDS=2)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
DATA="${1:-../shared/datasets/cornell-sample}"
TRIALS="${TRIALS:-6}"
ROUNDS="${ROUNDS:-2}"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores; $TRIALS trials of $DATA"
declare -A total
for round in $(seq "$ROUNDS"); do
  for way in sequential inflight shared; do
    case $way in
      sequential) flags=(--parallel 1 --no-shared-work) ;;
      inflight) flags=(--parallel "$TRIALS" --no-shared-work) ;;
      shared) flags=(--parallel "$TRIALS") ;;
    esac
    out="$work/$way-$round"
    log=$("$GRASP_BIN" sweep --search random --trials "$TRIALS" --w 0.4:0.9 --c1 1.0:2.0 --c2 1.0,1.5,2.0 --seed 5 \
      --dataset "$DATA" --quiet --out "$out" "${flags[@]}" 2>&1 >/dev/null)
    s=$(grep -o '([0-9.]* s this time)' <<<"$log" | grep -o '[0-9.]*' | head -1)
    share=$(grep -o '([0-9.]*%) were' <<<"$log" | grep -o '[0-9.]*%' || echo "-")
    top1=$("$GRASP_PYTHON" -c "import pyarrow.parquet as pq, sys; print(' '.join(f'{v:.4f}' for v in pq.read_table(sys.argv[1] + '/trials.parquet').column('accuracy_top1').to_pylist()))" "$out")
    printf '%-10s round %d: %6.2f s, shared %s, top-1: %s\n' "$way" "$round" "$s" "$share" "$top1"
    total[$way]=$(python3 -c "print(${total[$way]:-0} + $s)")
  done
done
seq_s=${total[sequential]}
for way in sequential inflight shared; do
  python3 -c "print(f'{\"$way\":<10} mean {${total[$way]}/$ROUNDS:6.2f} s   sequential / this = {$seq_s/${total[$way]}:.2f}x')"
done
