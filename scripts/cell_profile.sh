#!/usr/bin/env bash
# Where a warm cell's CPU and context switches go over one job: starts the cell of CONFIG with
# `grasp up`, runs one job to warm it (libtorch, caches, zenoh's shared memory), then a second
# job, and prints for that job each process's CPU seconds and context switches (all threads,
# voluntary and not, from /proc), the `grasp run` client's, the wall time and how idle the
# machine was. On a 2-core machine every switch lands on a scorer's core, so fewer is faster.
# "grasp" in the list is the launcher, which also runs a zenoh cell's router.
# Usage: scripts/cell_profile.sh CONFIG [DATASET]   (one config file; e.g. configs/local.toml,
#        configs/zenoh-local.toml; env GRASP=path/to/grasp profiles another build's binaries)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
GRASP_BIN=${GRASP:-$GRASP_BIN}
config=${1:?usage: scripts/cell_profile.sh CONFIG [DATASET]}
data=${2:-../shared/datasets/cornell-sample}
work=$(mktemp -d)
"$GRASP_BIN" up --config "$config" --scorers 2 > "$work/up.log" 2>&1 &
up=$!
trap 'kill -INT $up 2>/dev/null; wait $up 2>/dev/null; rm -rf "$work"' EXIT
for _ in $(seq 600); do
  grep -q " up (" "$work/up.log" && break
  kill -0 $up 2>/dev/null || { cat "$work/up.log"; exit 1; }
  sleep 0.1
done
"$GRASP_BIN" run --config "$config" --dataset "$data" --out "$work/warm" --json "$work/warm.json" --quiet > /dev/null 2> "$work/warm.err" ||
  { cat "$work/warm.err"; exit 1; }
# One line per process of the cell: pid, CPU ticks, context switches (all threads), name.
snapshot() {
  for p in $up $(pgrep -P $up); do
    switches=$(cat /proc/$p/task/*/status 2>/dev/null | awk '/ctxt_switches/ { s += $2 } END { print s }')
    echo "$p $(awk '{ print $14 + $15 }' /proc/$p/stat) $switches $(cat /proc/$p/comm)"
  done | sort
}
snapshot > "$work/before"
idle0=$(awk '/^cpu / { print $5 + $6 }' /proc/stat)
t0=$(date +%s.%N)
python3 - "$work/client" "$GRASP_BIN" run --config "$config" --dataset "$data" --out "$work/job" --json "$work/job.json" --quiet <<'EOF'
import resource, subprocess, sys
subprocess.run(sys.argv[2:], check=True, stdout=subprocess.DEVNULL)
r = resource.getrusage(resource.RUSAGE_CHILDREN)
open(sys.argv[1], "w").write(f"{r.ru_utime + r.ru_stime} {r.ru_nvcsw + r.ru_nivcsw}\n")
EOF
t1=$(date +%s.%N)
idle1=$(awk '/^cpu / { print $5 + $6 }' /proc/stat)
snapshot > "$work/after"
hz=$(getconf CLK_TCK)
cores=$(nproc)
echo "one warm job of $config on $data; CPU: $(lscpu | sed -n 's/^Model name: *//p'), $cores cores"
join "$work/before" "$work/after" | awk -v hz="$hz" '{ printf "  %-20s %6.2f CPU-s %7d switches\n", $4, ($5 - $2) / hz, $6 - $3; cpu += ($5 - $2) / hz; sw += $6 - $3 }
  END { printf "  %-20s %6.2f CPU-s %7d switches\n", "(cell)", cpu, sw }'
read -r client_cpu client_switches < "$work/client"
printf "  %-20s %6.2f CPU-s %7d switches\n" "grasp run (client)" "$client_cpu" "$client_switches"
awk -v t0="$t0" -v t1="$t1" -v i0="$idle0" -v i1="$idle1" -v hz="$hz" -v n="$cores" \
  'BEGIN { printf "  wall %.2f s; machine idle %.1f%%\n", t1 - t0, 100 * (i1 - i0) / hz / (t1 - t0) / n }'
python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print(f\"  {d['images_per_second']:.1f} images/s (the run's own wall time)\")" "$work/job.json"
