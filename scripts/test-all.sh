#!/usr/bin/env bash
# The whole test suite, as README.md states it: formatting, lints, then every test target.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo fmt --all -- --check
cargo clippy --all-targets --release -- -D warnings
cargo test --release --all-targets
# Benchmarks compile and run once each (criterion's --test mode: no timing, just a smoke run).
cargo bench --bench control -- --test
