#!/usr/bin/env bash
# Runs every cargo-fuzz target (fuzz/fuzz_targets/*.rs, libFuzzer) for a bounded time and
# prints its execution count; fails on the first crash (the input is left in fuzz/artifacts/).
#   scripts/fuzz.sh [SECONDS_PER_TARGET] [TARGET...]     (default 10 s, every target)
#   scripts/fuzz.sh --build-only                          (build the targets, run nothing)
# The machine has only the stable toolchain: RUSTC_BOOTSTRAP=1 lets it take the -Z sanitizer
# flags cargo-fuzz passes. cargo-fuzz itself is installed from crates.io if missing.
# FUZZ_SANITIZER=none (CI) builds without AddressSanitizer: faster to build and run, and safe
# Rust needs it only for the dependencies' unsafe code; by hand the default is address.
# Memory is bounded: a single allocation over 256 MB or an RSS over 1 GB is a failure.
# Each target starts from the committed seeds in fuzz/seeds/<target>/ plus its local corpus.
set -euo pipefail
cd "$(dirname "$0")/.."
build_only=false
if [ "${1:-}" = --build-only ]; then build_only=true; shift; fi
secs=${1:-10}
shift || true
if ! command -v cargo-fuzz >/dev/null; then
  cargo install --locked cargo-fuzz@0.13.2
fi
export RUSTC_BOOTSTRAP=1
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
  for f in fuzz/fuzz_targets/*.rs; do targets+=("$(basename "$f" .rs)"); done
fi
cd fuzz
san=${FUZZ_SANITIZER:-address}
cargo fuzz build -O -s "$san"
if $build_only; then exit 0; fi
# Each target is one process on one core: as many at once as the machine has cores (the build
# above is done, so the runs only read it).
run_target() {
  local t=$1 log runs
  mkdir -p "corpus/$t"
  if [ -d "seeds/$t" ]; then cp -n seeds/"$t"/* "corpus/$t/" 2>/dev/null || true; fi
  log=$(mktemp)
  if ! cargo fuzz run -O -s "$san" "$t" "corpus/$t" -- -max_total_time="$secs" -print_final_stats=1 \
      -rss_limit_mb=1024 -malloc_limit_mb=256 >"$log" 2>&1; then
    # the panic message comes long before the tail of libFuzzer's report
    grep -m3 -E "panicked at|^thread '" -A2 "$log" >&2 || true
    tail -40 "$log" >&2
    echo "scripts/fuzz.sh: $t FAILED (crash input in fuzz/artifacts/$t/)" >&2
    rm -f "$log"
    return 1
  fi
  runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  echo "fuzz $t: ${runs:-?} executions in ${secs} s, no crash"
  rm -f "$log"
}
jobs_max=$(nproc 2>/dev/null || echo 1)
pids=()
failed=0
for t in "${targets[@]}"; do
  run_target "$t" &
  pids+=($!)
  if [ ${#pids[@]} -ge "$jobs_max" ]; then
    wait "${pids[0]}" || failed=1
    pids=("${pids[@]:1}")
  fi
done
for p in "${pids[@]}"; do wait "$p" || failed=1; done
if [ "$failed" -ne 0 ]; then
  echo "scripts/fuzz.sh: a target FAILED (above)" >&2
  exit 1
fi
