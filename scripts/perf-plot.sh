#!/usr/bin/env bash
# Regenerates docs/performance.svg and prints the table of medians of docs/performance.md
# from criterion's results of the controller_step (benches/nmpc.rs) and mpc_step
# (benches/control.rs) groups.
#
#   scripts/perf-plot.sh          # plot the results already in $CARGO_TARGET_DIR/criterion
#   scripts/perf-plot.sh --run    # run both benches first (~15 min on 2 busy cores)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
if [ "${1:-}" = "--run" ]; then
    cargo bench --bench nmpc
    cargo bench --bench control
fi
cargo run --release --quiet --example perf_plot -- --out docs/performance.svg
