#!/usr/bin/env bash
# run-in-guest.sh COMMAND [ARGS...]: runs COMMAND as root inside a user-mode-linux guest that has
# real kernel SocketCAN (can, can-raw, vcan), with the host's filesystem as its userland, the
# same working directory and environment; the exit status, stdout and stderr are COMMAND's.
# Usable as a cargo runner: CARGO_TARGET_X86_64_UNKNOWN_LINUX_GNU_RUNNER=.../run-in-guest.sh
# Knobs: BENTHIC_VCAN_DIR (fetch.sh's directory), BENTHIC_VCAN_SHARED (colon-separated dirs
# mounted read-write; default: the working directory), BENTHIC_VCAN_MEM (default 1G),
# BENTHIC_VCAN_TIMEOUT (seconds, default 900; exit 124), BENTHIC_VCAN_VERBOSE=1 (kernel console).
set -uo pipefail
[ $# -ge 1 ] || { echo "usage: run-in-guest.sh COMMAND [ARGS...]" >&2; exit 2; }
# Already in the guest (cargo runner inside a guest-run cargo): run directly.
[ -n "${BENTHIC_IN_GUEST:-}" ] && exec "$@"
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
dir=${BENTHIC_VCAN_DIR:-/var/tmp/benthic-vcan}
uml=$dir/uml/usr/bin/linux.uml
mods=$(ls -d "$dir"/uml/usr/lib/uml/modules/* 2>/dev/null | head -n1)
bb=$dir/busybox/bin/busybox
if [ ! -x "$uml" ] || [ -z "$mods" ] || [ ! -x "$bb" ]; then
  echo "run-in-guest.sh: no guest in $dir; run scripts/vcan/fetch.sh first" >&2
  exit 125
fi
run=$(mktemp -d "${TMPDIR:-/tmp}/benthic-vcan.XXXXXX") || exit 125
trap 'rm -rf "$run"' EXIT
{
  export -p | grep -vE '^declare -x (PWD|OLDPWD|SHLVL|_)='
  echo 'export BENTHIC_IN_GUEST=1'
  printf 'cd -- %q || exit 125\n' "$PWD"
  printf 'exec'
  printf ' %q' "$@"
  echo
} >"$run/cmd.sh"
shared=""
IFS=: read -ra dirs <<<"${BENTHIC_VCAN_SHARED:-$PWD}"
for d in "${dirs[@]}"; do
  [ -n "$d" ] || continue
  d=$(cd "$d" && pwd -P) || exit 125
  case $d in *[[:space:]]*) echo "run-in-guest.sh: no spaces allowed in $d" >&2; exit 125 ;; esac
  shared="$shared $d"
done
printf 'SHARED="%s"\n' "$shared" >"$run/shared"
exec 3> >(exec cat)
exec 4> >(exec cat >&2)
if [ -n "${BENTHIC_VCAN_VERBOSE:-}" ]; then exec 5> >(exec tee -a "$run/console.log" >&2)
else exec 5>"$run/console.log"; fi
# pty.legacy_count=0 saves ~2 s of boot; con1/con2 carry the command's stdout/stderr.
timeout --foreground -k 5 "${BENTHIC_VCAN_TIMEOUT:-900}" "$uml" \
  mem="${BENTHIC_VCAN_MEM:-1G}" root=/dev/root rootfstype=hostfs rootflags=/ ro \
  init="$here/guest-init" quiet pty.legacy_count=0 \
  con=null ssl=null con0=null,fd:5 con1=null,fd:3 con2=null,fd:4 \
  bvrun="$run" bvbb="$bb" bvmods="$mods" </dev/null >&5 2>&5
status=$?
exec 3>&- 4>&- 5>&-
wait 2>/dev/null
if [ -s "$run/rc" ]; then
  exit "$(cat "$run/rc")"
fi
echo "run-in-guest.sh: the guest gave no exit status (kernel exit $status); console tail:" >&2
tail -n 30 "$run/console.log" >&2
[ $status -eq 124 ] && exit 124
exit 125
