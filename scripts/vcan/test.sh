#!/usr/bin/env bash
# Runs the vcan test binary (tests/vcan.rs: SocketCAN, and `benthic run` + `benthic vehicle-sim`
# as two processes on kernel vcan) on real kernel CAN:
#   - natively when this host can create a vcan interface (root and the vcan module: a vehicle
#     computer, a laptop after `modprobe vcan`);
#   - otherwise inside a User-Mode-Linux guest (scripts/vcan/uml-run.sh; the test binary is
#     built here, on the host, and only run in the guest); BENTHIC_VCAN_GUESTS=2 runs the long
#     soak and restart tests in a second guest beside it (see below).
# It FAILS when neither works; BENTHIC_SKIP_VCAN=1 skips it explicitly (e.g. on a laptop).
# Extra arguments go to the test binary (e.g. a test name filter; one guest then). The output is
# kept in target/vcan-test.log (and target/vcan-test-long.log for a second guest); at the end a
# failed run says which failures were ENVIRONMENT ERRORs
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

# Built once; each guest runs the binary itself (two cargo processes would queue on its lock).
# The JSON lists every executable built (the benthic binary the tests run too): take the test's.
bin=$(cargo test --release --test vcan --no-run --message-format=json |
  grep -F '"kind":["test"],' | grep -F '"name":"vcan",' |
  sed -n 's/.*"executable":"\([^"]*\)".*/\1/p' | tail -n 1)
[ -x "$bin" ] || { echo "scripts/vcan/test.sh: FAILED: no vcan test binary built" >&2; exit 1; }
runner=()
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

# One run of the test binary: its output to "$2" (and live to the terminal when "$1" is "live"),
# its exit status returned; a failed run says which failures were environment errors.
run_suite() {
  local mode=$1 log=$2 rc cpu0 steal0 cpu1 steal1
  shift 2
  read -r cpu0 steal0 < <(awk '/^cpu /{print $2+$3+$4+$5+$6+$7+$8+$9, $9}' /proc/stat)
  set +e
  if [ "$mode" = live ]; then
    "${runner[@]}" "$bin" "$@" 2>&1 | tee "$log"
    rc=${PIPESTATUS[0]}
  else
    "${runner[@]}" "$bin" "$@" >"$log" 2>&1
    rc=$?
  fi
  set -e
  # The hypervisor's share (steal) while the suite ran: on a host that takes much of the CPU,
  # the stall watcher's reports above say which tests it met.
  read -r cpu1 steal1 < <(awk '/^cpu /{print $2+$3+$4+$5+$6+$7+$8+$9, $9}' /proc/stat)
  echo "scripts/vcan/test.sh: host steal $((100 * (steal1 - steal0) / (cpu1 - cpu0 + 1))) % of the CPU time during the suite; load average $(cut -d' ' -f1-3 /proc/loadavg)" >&2
  if [ "$rc" -ne 0 ]; then
    local failed env
    failed=$(sed -n '/^failures:$/,/^test result/p' "$log" | grep -cE '^    [a-z0-9_:]+$' || true)
    env=$(grep -c '^ENVIRONMENT ERROR (not a benthic failure)' "$log" || true)
    echo "scripts/vcan/test.sh: FAILED (exit $rc): $failed test(s) failed, $env of them ENVIRONMENT ERRORs (the machine stalled beyond the test's tolerance in every attempt, or measured itself too slow for it; not benthic); the rest are benthic failures. Log: $log" >&2
  fi
  return "$rc"
}

probe=bvcanprobe$$
probe=${probe:0:15}
if ip link add dev "$probe" type vcan 2>/dev/null; then
  ip link del dev "$probe"
  echo "scripts/vcan/test.sh: this kernel has vcan: running natively" >&2
  run_suite live "$log" "${args[@]}"
  exit $?
fi

echo "scripts/vcan/test.sh: no vcan on this kernel: running in a User-Mode-Linux guest" >&2
if ! scripts/vcan/fetch.sh; then
  echo "scripts/vcan/test.sh: FAILED: cannot create vcan here and cannot fetch User-Mode Linux" >&2
  echo "  (set BENTHIC_SKIP_VCAN=1 to skip the vcan tests on purpose)" >&2
  exit 1
fi
runner=("$PWD/scripts/vcan/uml-run.sh")
scripts/vcan/selftest.sh

# A guest has one CPU, and one guest runs the whole suite in turn: measured on this project's CI
# kind of machine, two guests side by side (BENTHIC_VCAN_GUESTS=2: the soak and the restart test
# in one, the rest in the other) halve the wall time on a quiet host (1000 -> 540 s) but leave the
# host no slack: in a fresh-clone .ci/run the replay tests lost 30-40 % of their time to late
# wake-ups (5-8 % alone) and the soak at x10 missed 588 deadlines. Opt in where the host has
# cores to spare; a filter given runs in one guest.
guests=${BENTHIC_VCAN_GUESTS:-1}
if [ "$guests" -lt 2 ] || [ $# -gt 0 ]; then
  echo "scripts/vcan/test.sh: one guest" >&2
  run_suite live "$log" "${args[@]}"
  exit $?
fi
long=(soak:: restart::)
skips=()
for t in "${long[@]}"; do skips+=(--skip "$t"); done
log2=${log%.log}-long.log
echo "scripts/vcan/test.sh: two guests: ${long[*]} in one (output: $log2, printed at its end), the rest in the other" >&2
run_suite quiet "$log2" "${args[@]}" "${long[@]}" &
long_pid=$!
rc=0
run_suite live "$log" "${args[@]}" "${skips[@]}" || rc=$?
rc2=0
wait "$long_pid" || rc2=$?
echo "scripts/vcan/test.sh: ---- the other guest (${long[*]}), $log2 ----" >&2
cat "$log2"
echo "scripts/vcan/test.sh: guests done: the rest exit $rc, ${long[*]} exit $rc2" >&2
[ "$rc" -eq 0 ] && [ "$rc2" -eq 0 ]
