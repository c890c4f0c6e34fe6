#!/bin/bash
# A zenoh cell across "hosts" (network namespaces on one bridge, made and removed here; root
# and iproute2 needed), measured beside the in-process `grasp eval` on the same images:
#   1. batch round trip over a veth (grasp bench transport, echo peer on a scorer host);
#   2. images/s of a head + 2 scorer hosts, no limits, against in-process eval;
#   3. images/s with 1, 2 and 4 scorer hosts, each scorer held to QUOTA_PCT of a core by a
#      cgroup (cpu.cfs_quota_us), so the scaling curve shows on a 2-core machine;
#   4. step 2 again over mutual TLS (scripts/tls_certs.sh; certificate for the head's address).
# usage: scripts/bench_hosts.sh [DATASET]   (env: QUOTA_PCT=25, TRIPS=5000)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
DATA="${1:-../shared/datasets/cornell-sample}"
QUOTA_PCT="${QUOTA_PCT:-25}"
TRIPS="${TRIPS:-5000}"
tag=$(printf '%x' $(( $$ & 0xfff )))
sub="10.198.$(( $$ % 250 ))"
work=$(mktemp -d)
hosts=(head s1 s2 s3 s4)
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
  for p in "${pids[@]}"; do wait "$p" 2>/dev/null || true; done
  for h in "${hosts[@]}"; do ip netns del "b$h$tag" 2>/dev/null || true; done
  ip netns del "bsw$tag" 2>/dev/null || true
  for i in 1 2 3 4; do rmdir "/sys/fs/cgroup/cpu/grasp-bench-$tag-$i" 2>/dev/null || true; done
  rm -rf "$work"
}
trap cleanup EXIT
ip netns add "bsw$tag"
ip -n "bsw$tag" link add br0 type bridge
ip -n "bsw$tag" link set br0 up
for i in "${!hosts[@]}"; do
  h=${hosts[$i]}; ns="b$h$tag"
  ip netns add "$ns"
  ip link add "$h${tag}a" type veth peer name "$h${tag}b"
  ip link set "$h${tag}a" netns "$ns"
  ip link set "$h${tag}b" netns "bsw$tag"
  ip -n "$ns" link set "$h${tag}a" name eth0
  ip -n "$ns" addr add "$sub.$((i + 1))/24" dev eth0
  ip -n "$ns" link set eth0 up
  ip -n "$ns" link set lo up
  ip -n "bsw$tag" link set "$h${tag}b" master br0 up
done
head="$sub.1"
# One torch thread per scorer: these "hosts" share this machine's cores; and no shared memory:
# real hosts have none (these share /dev/shm).
sed -e "s/127.0.0.1:7447/$head:7447/" -e 's/cell = "zlocal"/cell = "benchhosts"/' -e 's/^threads = 0/threads = 1/' \
  -e 's/^shared_memory = true/shared_memory = false/' configs/zenoh-local.toml > "$work/cell.toml"
grep -q '^threads = 1' "$work/cell.toml" && grep -q '^shared_memory = false' "$work/cell.toml"
cell="$work/cell.toml"
on() { local h=$1; shift; ip netns exec "b$h$tag" "$@"; }
cpu=$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')
echo "CPU: $cpu, $(nproc) cores; dataset $DATA"

echo "== 1. batch round trip across a veth (router and orchestrator side on head, echo on s1)"
on head "$GRASP_BIN" bench transport --trips "$TRIPS" --config "$work/cell.toml" --echo-netns "bs1$tag" 2>/dev/null | grep -v INFO

up_host() { # host role scorers log [cgroup]
  local h=$1 role=$2 n=$3 log=$4 cg=${5:-}
  # Started directly (no shell function in between), so $! is the launcher itself and SIGINT
  # reaches it.
  if [ -n "$cg" ]; then
    sh -c "echo \$\$ > /sys/fs/cgroup/cpu/$cg/cgroup.procs; exec ip netns exec b$h$tag $GRASP_BIN up --config $cell --role $role --scorers $n" 2>"$log" &
  else
    ip netns exec "b$h$tag" "$GRASP_BIN" up --config "$cell" --role "$role" --scorers "$n" 2>"$log" &
  fi
  pids+=($!)
  for _ in $(seq 1 600); do grep -q " up (" "$log" && return 0; sleep 0.2; done
  echo "$h did not come up:"; cat "$log"; exit 1
}
ips() { python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print('%.2f' % d['images_per_second'], '%.1f%%' % (100*d['accuracy_top1']))" "$1"; }
run() { rm -rf "$work/run"; on head "$GRASP_BIN" run --config "$cell" --dataset "$DATA" --out "$work/run" --json "$1" --quiet 2>/dev/null >/dev/null; }
stop_last() { local n=$1; for _ in $(seq 1 "$n"); do local p=${pids[-1]}; kill -INT "$p"; wait "$p" || true; unset 'pids[-1]'; done; }

# Two unlimited scorer hosts against in-process eval before and after (the head is up).
versus_eval() { # name
  "$GRASP_BIN" eval --dataset "$DATA" --json "$work/eval1.json" --quiet >/dev/null 2>&1
  up_host s1 scorers 1 "$work/s1.log"; up_host s2 scorers 1 "$work/s2.log"
  run "$work/$1.json"
  stop_last 2
  "$GRASP_BIN" eval --dataset "$DATA" --json "$work/eval2.json" --quiet >/dev/null 2>&1
  local e1 e2 r
  e1=$(ips "$work/eval1.json"); e2=$(ips "$work/eval2.json"); r=$(ips "$work/$1.json")
  echo "  eval in-process: $e1 then $e2 (images/s, top-1); cell across hosts: $r"
  python3 -c "import sys; e=(float(sys.argv[1])+float(sys.argv[2]))/2; print('  across hosts / in-process: %.2f' % (float(sys.argv[3])/e))" "${e1%% *}" "${e2%% *}" "${r%% *}"
}

up_host head head 0 "$work/head.log"
echo "== 2. head + 2 scorer hosts (no limits) against in-process eval (eval before and after)"
versus_eval hosts2

echo "== 3. scaling: scorer hosts held to $QUOTA_PCT% of a core each"
quota=$(( QUOTA_PCT * 1000 ))
for i in 1 2 3 4; do
  mkdir -p "/sys/fs/cgroup/cpu/grasp-bench-$tag-$i"
  echo 100000 > "/sys/fs/cgroup/cpu/grasp-bench-$tag-$i/cpu.cfs_period_us"
  echo "$quota" > "/sys/fs/cgroup/cpu/grasp-bench-$tag-$i/cpu.cfs_quota_us"
done
base=""
for k in 1 2 4; do
  for i in $(seq 1 "$k"); do up_host "s$i" scorers 1 "$work/q$k-$i.log" "grasp-bench-$tag-$i"; done
  run "$work/scale$k.json"
  r=$(ips "$work/scale$k.json"); v=${r%% *}
  [ -z "$base" ] && base=$v
  python3 -c "import sys; v,b,k=float(sys.argv[1]),float(sys.argv[2]),int(sys.argv[3]); print('  %d scorer host(s): %.2f images/s, %.2fx one host, %.2f of linear' % (k, v, v/b, v/b/k))" "$v" "$base" "$k"
  stop_last "$k"
done

echo "== 4. step 2 over mutual TLS (grasp's terminator before the head's router, a forwarder per member)"
stop_last 1 # the TCP head
source scripts/tls_certs.sh
make_cell_certs "$work" "IP:$head"
sed -e "s|tcp/$head:7447|tls/$head:7447|g" -e 's/cell = "benchhosts"/cell = "benchhoststls"/' "$work/cell.toml" > "$work/tls.toml"
grep -q "tls/$head:7447" "$work/tls.toml"
append_tls_config "$work/tls.toml" "$work"
cell="$work/tls.toml"
up_host head head 0 "$work/tlshead.log"
versus_eval tls2
