#!/usr/bin/env bash
# Runs a command (e.g. scripts/vcan/test.sh) on a deliberately noisy host, to see what a shared CI
# machine does to the real-clock vcan tests before CI does: N busy loops compete for the CPUs
# (many short late wake-ups), and the command's whole process tree (the UML guest included) is
# frozen now and then for 10..FREEZE_MAX ms, as a hypervisor that deschedules the VM does.
#   scripts/vcan/noisy-host.sh [--hogs N] [--freeze-max-ms MS] [--every-ms MIN MAX] -- CMD...
# Defaults (4 hogs, freezes of 10-90 ms every 0.3-1.5 s) give what a CI run that failed showed
# in the stall watcher's reports: ~30 % of the time lost to late wake-ups, ~1 stall >= 10 ms a
# second, the worst ~100 ms (docs/testing.md). Needs root and a freezer cgroup (v1 `freezer`
# controller or cgroup v2); prints the command's exit status as its own.
set -euo pipefail
hogs=4 freeze_max=90 every_min=300 every_max=1500
while [ $# -gt 0 ]; do
  case $1 in
    --hogs) hogs=$2; shift 2 ;;
    --freeze-max-ms) freeze_max=$2; shift 2 ;;
    --every-ms) every_min=$2 every_max=$3; shift 3 ;;
    --) shift; break ;;
    *) echo "noisy-host.sh: unknown option $1 (see the header)" >&2; exit 2 ;;
  esac
done
[ $# -gt 0 ] || { echo "noisy-host.sh: no command given (… -- CMD)" >&2; exit 2; }
[ "$freeze_max" -ge 10 ] && [ "$every_max" -gt "$every_min" ] || {
  echo "noisy-host.sh: --freeze-max-ms must be >= 10 and --every-ms MIN < MAX" >&2; exit 2; }

name=benthic-noisy-$$
if [ -d /sys/fs/cgroup/freezer ]; then
  cg=/sys/fs/cgroup/freezer/$name
  mkdir "$cg"
  freeze() { echo FROZEN >"$cg/freezer.state"; }
  thaw() { echo THAWED >"$cg/freezer.state"; }
elif [ -f /sys/fs/cgroup/cgroup.controllers ]; then
  cg=/sys/fs/cgroup/$name
  mkdir "$cg"
  freeze() { echo 1 >"$cg/cgroup.freeze"; }
  thaw() { echo 0 >"$cg/cgroup.freeze"; }
else
  echo "noisy-host.sh: no freezer cgroup here" >&2
  exit 1
fi

pids=()
cleanup() {
  thaw 2>/dev/null || true
  [ ${#pids[@]} -eq 0 ] || kill "${pids[@]}" 2>/dev/null || true
  wait 2>/dev/null || true
  rmdir "$cg" 2>/dev/null || true
}
trap cleanup EXIT

for ((i = 0; i < hogs; i++)); do
  (while :; do :; done) &
  pids+=($!)
done
ms() { echo "$(($1 / 1000)).$(printf %03d $(($1 % 1000)))"; }
(
  while :; do
    sleep "$(ms $((every_min + RANDOM % (every_max - every_min))))"
    freeze
    sleep "$(ms $((10 + RANDOM % (freeze_max - 9))))"
    thaw
  done
) &
pids+=($!)

# The command in the cgroup, from a child that moves itself there before it execs.
set +e
bash -c 'echo $$ >"$1/cgroup.procs" && shift && exec "$@"' noisy "$cg" "$@"
rc=$?
set -e
exit "$rc"
