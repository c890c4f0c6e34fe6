#!/usr/bin/env bash
# Coverage-guided fuzzing (cargo fuzz / libFuzzer, AddressSanitizer) of every parser that
# reads bytes from outside: rectangle files, depth TIFFs, checkpoints, TOML configs, the
# wire decoders and ROS 2 image messages. A crash, a hang (> 5 s), an allocation over 256 MB
# or RSS over 2 GB fails.
# Usage: scripts/fuzz.sh [INPUTS_PER_TARGET]   (default 10000, the CI run; the closing note's
# figures used 1000000). New inputs go to a temporary folder; FUZZ_GROW=1 adds them to the
# committed corpus (fuzz/corpus/<target>) instead.
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
runs=${1:-10000}
# Its own target folder (fuzz/target): the instrumented build never mixes with the main one.
unset CARGO_TARGET_DIR
# cargo fuzz needs nightly flags: a nightly toolchain where rustup has one, else the stable
# compiler with its nightly features unlocked.
if rustup toolchain list 2>/dev/null | grep -q '^nightly'; then tc=(+nightly); else tc=(); export RUSTC_BOOTSTRAP=1; fi
command -v cargo-fuzz > /dev/null || cargo install cargo-fuzz --locked --version 0.13.2
cargo "${tc[@]}" fuzz build -O
for t in rect_file depth_tiff checkpoint configs wire ros_image; do
  out=$(mktemp -d)
  dirs=("$out" "corpus/$t")
  [ "${FUZZ_GROW:-0}" = 1 ] && dirs=("corpus/$t")
  start=$(date +%s)
  log=$(cargo "${tc[@]}" fuzz run -O "$t" "${dirs[@]}" -- -runs="$runs" -malloc_limit_mb=256 -rss_limit_mb=2048 -timeout=5 -max_len=4096 -print_final_stats=1 2>&1) || {
    echo "$log" | tail -n 40
    echo "fuzz: $t FAILED (the crashing input is in fuzz/artifacts/$t)"
    exit 1
  }
  execs=$(echo "$log" | sed -n 's/^stat::number_of_executed_units: *//p')
  cov=$(echo "$log" | grep -o 'cov: [0-9]*' | tail -n 1)
  echo "fuzz: $t ok, $execs inputs in $(( $(date +%s) - start )) s, $cov, corpus $(ls "corpus/$t" | wc -l) files"
  rm -rf "$out"
done
