#!/usr/bin/env bash
# uml-run.sh [--] COMMAND [ARGS...]
#
# Runs COMMAND as root inside a User-Mode-Linux guest whose kernel has SocketCAN (can, can-raw,
# can-dev and vcan loaded), for tests on a host kernel without CAN. The guest boots on the host's
# own root filesystem (hostfs, read-only, under a tmpfs overlay: writes are dropped at power-off;
# /tmp included, so a checkout under /tmp works) in the same working directory with the same
# environment. COMMAND's
# stdout and stderr come back here (live), and its exit status is this script's.
#
# Usable as a cargo runner, so that test binaries built on the host run in the guest:
#   CARGO_TARGET_X86_64_UNKNOWN_LINUX_GNU_RUNNER=scripts/vcan/uml-run.sh cargo test --test vcan
# Inside a guest (BENTHIC_IN_GUEST set) it just executes COMMAND.
#
# Needs scripts/vcan/fetch.sh to have run. Environment:
#   BENTHIC_VCAN_DIR      where fetch.sh unpacked (default /var/tmp/benthic-vcan)
#   BENTHIC_VCAN_RW       colon-separated host directories to mount read-write (default none)
#   BENTHIC_VCAN_MEM      guest memory (default 1G; a sparse file in $TMPDIR backs it)
#   BENTHIC_VCAN_TIMEOUT  seconds before the guest is killed (default 1800; exit 124)
#   BENTHIC_VCAN_KEEP=1   keep the run directory (cmd.sh, console.log, out, err, rc)
# Exit status: COMMAND's; 124 on timeout; 125 if the guest failed around the command. On 124
# and 125 it prints the cause in one line when it knows it, the last test started, the guest's
# memory and the console's tail.
set -uo pipefail
[ "${1:-}" = "--" ] && shift
if [ $# -eq 0 ]; then
  echo "usage: uml-run.sh [--] COMMAND [ARGS...]" >&2
  exit 2
fi
[ -n "${BENTHIC_IN_GUEST:-}" ] && exec "$@"

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
dir=${BENTHIC_VCAN_DIR:-/var/tmp/benthic-vcan}
uml=$dir/uml/usr/bin/linux.uml
bb=$dir/busybox/bin/busybox
mods=$(ls -d "$dir"/uml/usr/lib/uml/modules/* 2>/dev/null | head -n 1)
if [ ! -x "$uml" ] || [ ! -x "$bb" ] || [ -z "$mods" ]; then
  echo "uml-run.sh: no User-Mode Linux in $dir; run scripts/vcan/fetch.sh first" >&2
  exit 125
fi

run=$(mktemp -d "${TMPDIR:-/tmp}/benthic-uml.XXXXXX") || exit 125
[ -n "${BENTHIC_VCAN_KEEP:-}" ] || trap 'rm -rf "$run"' EXIT
case $run in *[[:space:]]*) echo "uml-run.sh: no spaces in TMPDIR: $run" >&2; exit 125 ;; esac

# The command with its working directory and environment, replayed by bash in the guest.
{
  export -p | grep -vE '^declare -x (PWD|OLDPWD|SHLVL|_)='
  echo 'export BENTHIC_IN_GUEST=1'
  printf 'cd -- %q 2>/dev/null || { echo "uml-run.sh: guest: cannot enter %q: the working directory is not visible in the guest" >&2; exit 125; }\n' "$PWD" "$PWD"
  printf 'exec'
  printf ' %q' "$@"
  echo
} >"$run/cmd.sh"
rw=""
IFS=: read -ra dirs <<<"${BENTHIC_VCAN_RW:-}"
for d in "${dirs[@]}"; do
  [ -n "$d" ] || continue
  d=$(cd "$d" && pwd -P) || exit 125
  case $d in *[[:space:]]*) echo "uml-run.sh: no spaces in BENTHIC_VCAN_RW: $d" >&2; exit 125 ;; esac
  rw="$rw $d"
done
echo "rw_dirs='$rw'" >"$run/guest.env"
: >"$run/out"
: >"$run/err"

# Kernel parameters: hostfs root, our init (bash reads the script, so it needs no exec bit);
# pty.legacy_count=0 saves ~2 s of boot; the console goes to console.log. loglevel=5 keeps the
# boot quiet but lets warnings through, such as the scheduler's "RT throttling activated",
# reported below.
timeout -k 5 "${BENTHIC_VCAN_TIMEOUT:-1800}" "$uml" \
  mem="${BENTHIC_VCAN_MEM:-1G}" root=/dev/root rootfstype=hostfs rootflags=/ ro loglevel=5 \
  pty.legacy_count=0 con=null ssl=null con0=null,fd:3 init=/bin/bash \
  benthic_run="$run" benthic_bb="$bb" benthic_mods="$mods" -- "$here/uml-init" \
  3>"$run/console.log" </dev/null >/dev/null 2>&1 &
pid=$!
tail -q -n +1 -s 0.2 -F --pid="$pid" "$run/out" 2>/dev/null &
t_out=$!
tail -q -n +1 -s 0.2 -F --pid="$pid" "$run/err" >&2 2>/dev/null &
t_err=$!
wait "$pid"
urc=$?
wait "$t_out" "$t_err" 2>/dev/null

# The real-time tasks (the supervisor at FIFO 50, the vehicle node at 49, the stall watcher at
# 99) ran out of the kernel's RT budget (sched_rt_runtime_us of every second) at least once:
# they were all held until the next second began.
# The kernel says so once, stamped with the guest's uptime (s), which places it in the suite.
throttled=$(grep -m 1 -a 'RT throttling activated' "$run/console.log" 2>/dev/null | tr -d '\r' || true)
if [ -n "$throttled" ]; then
  echo "uml-run.sh: the guest kernel throttled its real-time tasks (they had used up its sched_rt_runtime_us of a second; the stall watcher, real-time too, saw it as a stall): $throttled" >&2
fi
rc=$(cat "$run/rc" 2>/dev/null)
case $rc in
  '' | 124 | 125) ;;
  *) exit "$rc" ;;
esac
# The guest failed around the command (or timed out): everything the CI log needs to say why,
# since the run directory is gone afterwards.
if [ -z "$rc" ] && [ "$urc" -eq 124 ]; then rc=124; fi
[ -n "$rc" ] || rc=125
cause=$(grep -h '^uml-run.sh: guest:' "$run/err" 2>/dev/null | tail -n 1 | sed 's/^uml-run.sh: guest: //')
[ -n "$cause" ] || cause=$(grep -h 'uml-init: FAILED' "$run/console.log" 2>/dev/null | tail -n 1 | sed 's/^.*uml-init: FAILED: /guest set-up failed: /')
if [ -z "$cause" ]; then
  if grep -qiE 'out of memory|oom-kill' "$run/console.log" 2>/dev/null; then
    cause="the guest ran out of memory (mem=${BENTHIC_VCAN_MEM:-1G}; raise BENTHIC_VCAN_MEM)"
  elif [ "$rc" -eq 124 ]; then
    cause="the guest ran longer than BENTHIC_VCAN_TIMEOUT=${BENTHIC_VCAN_TIMEOUT:-1800} s and was killed"
  elif grep -q 'Kernel panic' "$run/console.log" 2>/dev/null; then
    cause="the guest kernel panicked (console below)"
  else
    cause="the guest did not report an exit status (linux.uml exit $urc)"
  fi
fi
echo "uml-run.sh: FAILED (exit $rc): $cause" >&2
last=$(grep -haE '^test [^ ]+ \.\.\.' "$run/out" "$run/err" 2>/dev/null | tail -n 1 | cut -c1-200)
echo "uml-run.sh: last test started: ${last:-none}" >&2
echo "uml-run.sh: guest $(grep -h 'uml-init: memory' "$run/console.log" 2>/dev/null | tail -n 1 | sed 's/^.*uml-init: //')" >&2
echo "uml-run.sh: working directory $PWD, command: $*" >&2
echo "uml-run.sh: console tail:" >&2
tail -n 30 "$run/console.log" | sed 's/^/  | /' >&2
exit "$rc"
