#!/usr/bin/env bash
# Runs the vcan integration tests (tests/vcan.rs) on real kernel SocketCAN: natively when this
# host can create a vcan interface (a vehicle computer, a laptop after `modprobe vcan`), inside a
# user-mode-linux guest otherwise (CI: the host kernel has no CAN at all). Fails — never skips —
# when neither works, unless BENTHIC_SKIP_VCAN=1 is set.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ -n "${BENTHIC_SKIP_VCAN:-}" ]; then
  echo "vcan tests SKIPPED (BENTHIC_SKIP_VCAN is set)" >&2
  exit 0
fi
cargo build --release --bin benthic
cargo test --release --test vcan --no-run
if ip link add dev bvprobe0 type vcan 2>/dev/null; then
  ip link del dev bvprobe0
  echo "vcan: host kernel has vcan, running natively" >&2
  exec cargo test --release --test vcan -- --test-threads=1
fi
echo "vcan: host kernel has no vcan, running in a user-mode-linux guest" >&2
scripts/vcan/fetch.sh
export CARGO_TARGET_X86_64_UNKNOWN_LINUX_GNU_RUNNER=$PWD/scripts/vcan/run-in-guest.sh
export BENTHIC_VCAN_SHARED=$PWD
# One guest runs the whole vcan test binary; tests share the guest's single CPU, one at a time.
exec cargo test --release --test vcan -- --test-threads=1
