#!/usr/bin/env bash
# Runs the vcan test binary (tests/vcan.rs: SocketCAN, and `benthic run` + `benthic vehicle-sim`
# as two processes on kernel vcan) on real kernel CAN:
#   - natively when this host can create a vcan interface (root and the vcan module: a vehicle
#     computer, a laptop after `modprobe vcan`);
#   - otherwise inside a User-Mode-Linux guest (scripts/vcan/uml-run.sh as cargo's runner; the
#     test binary is built here, on the host, and only run in the guest).
# It FAILS when neither works; BENTHIC_SKIP_VCAN=1 skips it explicitly (e.g. on a laptop).
# Extra arguments go to the test binary (e.g. a test name filter). The output is kept in
# target/vcan-test.log; at the end a failed run says which failures were ENVIRONMENT ERRORs
# (the machine stalled beyond a test's tolerance in every attempt: tests/vcan/stall.rs) and
# which were benthic's.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ "${BENTHIC_SKIP_VCAN:-0}" = "1" ]; then
  echo "scripts/vcan/test.sh: BENTHIC_SKIP_VCAN=1: vcan tests SKIPPED" >&2
  exit 0
fi
export CARGO_TERM_COLOR=${CARGO_TERM_COLOR:-never}
# One at a time: the guest has one CPU, and the closed-loop tests time their reactions.
args=(--test-threads=1 --nocapture "$@")

cargo test --release --test vcan --no-run
log=${CARGO_TARGET_DIR:-$PWD/target}/vcan-test.log

# A build started beside the suite's host part (.ci/run builds the fuzz targets so) holds this
# lock until it ends: the closed loops below run on the real clock and must not share the CPU
# with a compile, so the suite waits for it.
bg_lock=$PWD/target/background-build.lock
if [ -e "$bg_lock" ] && ! flock -n "$bg_lock" true; then
  echo "scripts/vcan/test.sh: waiting for the background build (target/background-build.lock) to end" >&2
  w0=$(date +%s)
  flock "$bg_lock" true
  echo "scripts/vcan/test.sh: background build ended after $(($(date +%s) - w0)) s; starting the suite" >&2
fi

run_suite() {
  local rc
  set +e
  cargo test --release --test vcan -- "${args[@]}" 2>&1 | tee "$log"
  rc=${PIPESTATUS[0]}
  set -e
  if [ "$rc" -ne 0 ]; then
    local failed env
    failed=$(sed -n '/^failures:$/,/^test result/p' "$log" | grep -cE '^    [a-z_:]+$' || true)
    env=$(grep -c '^ENVIRONMENT ERROR (not a benthic failure)' "$log" || true)
    echo "scripts/vcan/test.sh: FAILED (exit $rc): $failed test(s) failed, $env of them ENVIRONMENT ERRORs (the machine stalled beyond the test's tolerance in every attempt; not benthic); the rest are benthic failures. Log: $log" >&2
  fi
  return "$rc"
}

probe=bvcanprobe$$
probe=${probe:0:15}
if ip link add dev "$probe" type vcan 2>/dev/null; then
  ip link del dev "$probe"
  echo "scripts/vcan/test.sh: this kernel has vcan: running natively" >&2
  run_suite
  exit $?
fi

echo "scripts/vcan/test.sh: no vcan on this kernel: running in a User-Mode-Linux guest" >&2
if ! scripts/vcan/fetch.sh; then
  echo "scripts/vcan/test.sh: FAILED: cannot create vcan here and cannot fetch User-Mode Linux" >&2
  echo "  (set BENTHIC_SKIP_VCAN=1 to skip the vcan tests on purpose)" >&2
  exit 1
fi
host=$(rustc -vV | sed -n 's/^host: //p')
var=CARGO_TARGET_$(echo "$host" | tr 'a-z-' 'A-Z_')_RUNNER
export "$var=$PWD/scripts/vcan/uml-run.sh"
scripts/vcan/selftest.sh
run_suite
