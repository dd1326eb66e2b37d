#!/usr/bin/env bash
# Peer comparison (a benchmark, not a test): runs benthic's controllers and the Python peers
# on the same Case 1 settings in one run and prints the ratios of step medians.
#
#   scripts/peers.sh [PEERS_DIR] [--runs N] [--no-dompc]
#
# PEERS_DIR defaults to ../shared/peers relative to the repository. The peers are measuring
# sticks, not part of benthic: they are read from there, never copied. Their requirements are
# installed into a private venv under target/peers/venv (re-created when requirements.txt
# changes). Without the peers the script says so and exits 0.
#
# Same settings on both sides: Case 1 (34 m lane, 180° turn R = 10 m, lane back, 1 m/s),
# T = 1 s, 100 cycles, Np/Nc = 10/5, Q = diag(10,10,5), R = 0.1, ρ = 1000, |ω| ≤ 5 rad/s,
# |Δω| ≤ 0.5 rad/s per step, gauge 3.0 m (the peers' value), wheel-speed correction on.
# Each configuration runs N times (default 3, as the peers' --runs); the median of the
# per-run step medians is compared. benthic's step is the supervisor core's step() (pose
# source, reference window, MPC build + solve, correction), the peers' is ctrl.step().
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
peers="$repo/../shared/peers"
runs=3
dompc=1
while [ $# -gt 0 ]; do
    case "$1" in
        --runs) runs="$2"; shift 2 ;;
        --no-dompc) dompc=0; shift ;;
        -h|--help) sed -n '2,18p' "$0"; exit 0 ;;
        *) peers="$1"; shift ;;
    esac
done

for f in requirements.txt ltv_mpc.py nmpc_casadi.py scenario.py; do
    if [ ! -f "$peers/$f" ]; then
        echo "peers.sh: no Python peers at $peers (missing $f); skipping the peer comparison."
        echo "peers.sh: pass the peers directory as the first argument to run it."
        exit 0
    fi
done
peers="$(cd "$peers" && pwd)"

work="$repo/target/peers"
venv="$work/venv"
mkdir -p "$work"
if [ ! -x "$venv/bin/python" ] || ! cmp -s "$peers/requirements.txt" "$work/requirements.installed"; then
    echo "peers.sh: installing the peers' requirements into $venv" >&2
    rm -rf "$venv"
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q -r "$peers/requirements.txt" >&2
    cp "$peers/requirements.txt" "$work/requirements.installed"
fi

echo "peers.sh: building benthic (release)" >&2
(cd "$repo" && cargo build --release --quiet --bin benthic)
bin="${CARGO_TARGET_DIR:-$repo/target}/release/benthic"

# benthic's built-in Case 1 with the peers' gauge
scenario="$work/case1-peers.toml"
{
    cat "$repo/scenarios/case1.toml"
    printf '\n[vehicle]\ngauge_m = 3.0\n'
}  >"$scenario"

out="$work/results"
rm -rf "$out"
mkdir -p "$out"

run_benthic() { # label, sim args...
    local label="$1"
    shift
    for i in $(seq 1 "$runs"); do
        "$bin" sim --scenario "$scenario" --correction-only --json "$@" >"$out/benthic-$label-$i.json"
    done
    echo "  benthic $label done" >&2
}

run_peer() { # label, script, args...
    local label="$1" script="$2"
    shift 2
    "$venv/bin/python" "$peers/$script" --T 1 --correction --runs "$runs" --json "$@" \
        >"$out/peer-$label.json" 2>"$out/peer-$label.log"
    echo "  peer $label done" >&2
}

echo "peers.sh: running ($runs runs each; load: $(cut -d' ' -f1-3 /proc/loadavg))" >&2
run_benthic mpc-dense --controller mpc --qp dense
run_benthic mpc-clarabel --controller mpc --qp clarabel
run_benthic mpc-akf-dense --controller mpc-akf --qp dense
run_benthic nmpc --controller nmpc
run_benthic nmpc-rti --controller nmpc-rti
run_peer ltv-osqp ltv_mpc.py --solver osqp
run_peer ltv-clarabel ltv_mpc.py --solver clarabel
run_peer nmpc-casadi nmpc_casadi.py
if [ "$dompc" = 1 ] && [ -f "$peers/nmpc_dompc.py" ]; then
    run_peer nmpc-dompc nmpc_dompc.py
fi

python3 - "$out" "$(cut -d' ' -f1-3 /proc/loadavg)" <<'EOF'
import glob, json, os, statistics, sys

out, load = sys.argv[1], sys.argv[2]

def benthic(label):
    files = sorted(glob.glob(os.path.join(out, f"benthic-{label}-*.json")))
    runs = [json.load(open(f))["runs"][0] for f in files]
    return {
        "step_ms": statistics.median(r["step_median_s"] for r in runs) * 1e3,
        "rms_m": statistics.median(r["rms_m"] for r in runs),
        "max_m": statistics.median(r["max_m"] for r in runs),
    }

def peer(label):
    path = os.path.join(out, f"peer-{label}.json")
    if not os.path.exists(path):
        return None
    s = json.load(open(path))["summary"]
    return {
        "step_ms": s["step_median_ms"]["median"],
        "rms_m": s["rms_dev_m"]["median"],
        "max_m": s["max_dev_m"]["median"],
    }

b = {l: benthic(l) for l in ["mpc-dense", "mpc-clarabel", "mpc-akf-dense", "nmpc", "nmpc-rti"]}
p = {l: peer(l) for l in ["ltv-osqp", "ltv-clarabel", "nmpc-casadi", "nmpc-dompc"]}

print(f"Case 1, T = 1 s, Np/Nc = 10/5, gauge 3.0 m, correction on; load average {load}")
print(f"{'configuration':<34}{'step median ms':>15}{'rms m':>8}{'max m':>8}")
names = {
    "mpc-dense": "benthic MPC (dense fast path)",
    "mpc-clarabel": "benthic MPC (Clarabel)",
    "mpc-akf-dense": "benthic MPC+AKF (dense)",
    "nmpc": "benthic NMPC (SQP)",
    "nmpc-rti": "benthic NMPC-RTI",
    "ltv-osqp": "peer LTV-MPC + OSQP",
    "ltv-clarabel": "peer LTV-MPC + Clarabel (Python)",
    "nmpc-casadi": "peer NMPC CasADi + IPOPT",
    "nmpc-dompc": "peer NMPC do-mpc",
}
for k, v in list(b.items()) + list(p.items()):
    if v is not None:
        print(f"{names[k]:<34}{v['step_ms']:>15.4f}{v['rms_m']:>8.3f}{v['max_m']:>8.3f}")
print()
print("speed ratios (peer step median / benthic step median; target from issue 3):")
pairs = [
    ("mpc-dense", "ltv-osqp", 10.0),
    ("mpc-clarabel", "ltv-osqp", 2.5),
    ("mpc-dense", "ltv-clarabel", None),
    ("mpc-clarabel", "ltv-clarabel", None),
    ("mpc-akf-dense", "ltv-osqp", None),
    ("nmpc", "nmpc-casadi", 10.0),
    ("nmpc-rti", "nmpc-casadi", None),
    ("nmpc", "nmpc-dompc", None),
]
for bk, pk, target in pairs:
    if p[pk] is None:
        continue
    r = p[pk]["step_ms"] / b[bk]["step_ms"]
    verdict = "" if target is None else ("  (>= %.1fx: %s)" % (target, "met" if r >= target else "NOT met"))
    print(f"  {names[bk]:<31} vs {names[pk]:<33} {r:8.1f}x{verdict}")
EOF
echo "peers.sh: raw JSON in $out" >&2
