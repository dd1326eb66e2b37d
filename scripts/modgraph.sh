#!/usr/bin/env bash
# Prints the graph of references between the library's top-level modules (production code) and
# checks it: no cycle, and none of the arrows docs/architecture.md forbids. The graph and the
# rules are tests/it/layers.rs; this runs that test and shows what it printed.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test -q --test it layers:: -- --nocapture --test-threads 1 2>&1 \
    | grep -E ' -> |^test |panicked|violation|cycles' || true
cargo test -q --test it layers:: >/dev/null
