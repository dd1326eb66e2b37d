#!/usr/bin/env bash
# Self-test of the User-Mode-Linux harness (run by scripts/vcan/test.sh before the vcan suite,
# ~6 s): from a working directory under /tmp (where a first checkout often lives) the guest
# sees the directory, its files and the environment, has kernel vcan, and returns the command's
# exit status; from a directory the guest cannot see (/dev/shm is a fresh tmpfs there) it fails
# with exit 125 and says why in one line. Exits non-zero with what differed.
set -uo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
fail() { echo "scripts/vcan/selftest.sh: FAILED: $*" >&2; exit 1; }

d=$(mktemp -d /tmp/benthic-selftest.XXXXXX) || fail "mktemp under /tmp"
h=$(mktemp -d /dev/shm/benthic-selftest.XXXXXX) || fail "mktemp under /dev/shm"
trap 'rm -rf "$d" "$h"' EXIT
echo "visible from the guest" >"$d/marker"
cat >"$d/probe.sh" <<'PROBE'
echo "pwd=$(pwd)"
echo "marker=$(cat marker)"
echo "env=$BENTHIC_SELFTEST"
ip link add dev bvcanself type vcan && ip link set up bvcanself && echo "vcan=ok"
exit 7
PROBE
out=$(cd "$d" && BENTHIC_SELFTEST=passed "$here/uml-run.sh" bash ./probe.sh 2>"$d/err")
rc=$?
[ "$rc" -eq 7 ] || fail "exit status $rc from a checkout under /tmp (want the command's 7); stderr: $(cat "$d/err")"
for want in "pwd=$d" "marker=visible from the guest" "env=passed" "vcan=ok"; do
  grep -qxF "$want" <<<"$out" || fail "'$want' missing from the guest's output: $out"
done

err=$(cd "$h" && "$here/uml-run.sh" true 2>&1 >/dev/null)
rc=$?
[ "$rc" -eq 125 ] || fail "exit status $rc from a directory hidden in the guest (want 125)"
grep -q "the working directory is not visible in the guest" <<<"$err" ||
  fail "no one-line cause for a hidden working directory: $err"
echo "scripts/vcan/selftest.sh: guest runs from /tmp ($d), sees files, environment and vcan, returns the exit status; a hidden directory fails with its cause" >&2
