#!/usr/bin/env bash
# The whole test suite, as README.md states it: formatting, lints, then every test target.
set -euo pipefail
cd "$(dirname "$0")/.."
# The DBC cross-check runs python cantools, the recording tests the PyPI mcap reader: a
# private venv under target/, made once.
if [ -z "${BENTHIC_PYTHON:-}" ]; then
  venv=target/py-tools
  if ! "$venv/bin/python" -c 'import cantools, mcap' 2>/dev/null; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q 'cantools==45.1.0' 'mcap==1.6.0'
  fi
  export BENTHIC_PYTHON=$PWD/$venv/bin/python
fi
cargo fmt --all -- --check
# The vcan test binary is outside --all-targets (test = false): lint it by name.
cargo clippy --all-targets --test vcan --release -- -D warnings
cargo test --release --all-targets
# Benchmarks compile and run once each (criterion's --test mode: no timing, just a smoke run).
for b in control sim pipeline nmpc replay; do cargo bench --bench "$b" -- --test; done
# Real kernel SocketCAN: natively where the host has vcan, in a user-mode-linux guest otherwise.
scripts/vcan/test.sh
