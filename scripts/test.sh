#!/usr/bin/env bash
# The whole test suite on a fresh machine: set-up (idempotent), formatting, module cycles and
# lints, one release build of tests and binaries, every test, a short fuzzing run. `.ci/run`
# calls this.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
cargo fmt --all --check
# No module of a crate uses a module that uses it back.
python3 scripts/module_cycles.py
# Clippy checks the same release profile, so it shares the build's dependency artifacts.
cargo clippy --release --workspace --all-targets -- -D warnings
cargo build --release --workspace --all-targets
cargo test --release --workspace --no-fail-fast
# The fuzz targets, briefly (10k inputs each; `scripts/fuzz.sh 1000000` is the long run).
bash scripts/fuzz.sh 10000
