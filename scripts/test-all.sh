#!/usr/bin/env bash
# The whole test suite, as README.md states it, on a fresh machine: first the set-up the tests
# need (scripts/setup-tests.sh: Debian packages, the python venv, the User-Mode-Linux guest),
# then formatting, lints, every test target (the benches in smoke mode among them) and the vcan
# suite.
set -euo pipefail
cd "$(dirname "$0")/.."
# Each step's wall time, so that a slow CI run shows where the time went.
step() {
  local t0=$SECONDS
  "$@"
  echo "test-all: $* took $((SECONDS - t0)) s" >&2
}
# shellcheck source=scripts/setup-tests.sh
t0=$SECONDS
. scripts/setup-tests.sh
echo "test-all: set-up took $((SECONDS - t0)) s" >&2
step cargo fmt --all -- --check
step cargo clippy --all-targets --release -- -D warnings
# The vcan test binary is outside --all-targets (test = false), and naming it beside
# --all-targets does not lint it either: a run of its own.
step cargo clippy --test vcan --release -- -D warnings
# --all-targets runs each criterion bench once too (without `--bench` criterion runs every
# benchmark a single time as a test: no timing, just a smoke run).
step cargo test --release --all-targets
# Real kernel SocketCAN: natively where the host has vcan, in a user-mode-linux guest otherwise.
# Last, and with nothing else compiling: its closed loops run on the real clock.
step scripts/vcan/test.sh
