//! libFuzzer target: the supervisor's input path. A Case 1 mission runs in process (vehicle node
//! and runtime core exchanging real frames); after one second of tracking, the fuzz input is put
//! on the bus as extra frames between the vehicle's (any id, 1 in 2 a contract id; any DLC and
//! payload; 0–50 ms apart), then one more second. Every tick must send a setpoint within the
//! controller's limit after correction (u_max through f⁻¹, 4.578 rad/s for Case 1 — not just the
//! frame's ±30, which the core clamps to anyway) and a status frame without an Internal bit of
//! the core's (non-finite setpoint, encode failure); the vehicle may stop only for what garbage
//! can legitimately cause (the checks of `tests/it/fuzz.rs`); one tick per period.
#![no_main]

use benthic::correction::Calibration;
use benthic::inputs::Track;
use benthic::node::core::{RuntimeCore, Tick};
use benthic::node::inproc::InProcLoop;
use benthic::node::mission::{Mission, StartMode};
use benthic::node::observe::Observer;
use benthic::node::vehicle::{VehicleConfig, VehicleSim};
use benthic::safety::{Mode, SafetyConfig, StopReason};
use benthic::scenario::Scenario;
use benthic::supervisor::{ControllerChoice, Supervisor};
use benthic::wire::dbc::Codec;
use benthic::wire::frame::{Decoded, FaultBits, RawFrame};
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;
use std::time::Duration;

/// Parsed once per process; every core gets a clone.
fn codec() -> Codec {
    static C: OnceLock<Codec> = OnceLock::new();
    C.get_or_init(|| Codec::embedded().expect("dbc")).clone()
}

const CONTRACT: [u16; 8] = [0x010, 0x020, 0x100, 0x101, 0x110, 0x111, 0x120, 0x200];

/// The stops garbage may cause: an EStop is honoured from any frame on the command id with its
/// bit set, and in-range sensor frames are not authenticated (docs/security.md), so a burst of
/// consistent forged fixes can move the estimate off the route until the MPC finds no feasible
/// plan (a ramp stop). Hold and Stop need a MAC garbage cannot make.
const GARBAGE_CAN_CAUSE: [StopReason; 3] = [
    StopReason::DriveUnresponsive,
    StopReason::EStop,
    StopReason::SolverExhausted,
];

/// The largest setpoint the supervisor can command: u_max through the correction, either
/// track and direction, plus half the DBC's 0.001 rad/s step.
fn setpoint_limit(sup: &Supervisor) -> f64 {
    let u = sup.config().limits.u_max_rad_s;
    let mut lim: f64 = 0.0;
    for t in [Track::Left, Track::Right] {
        for w in [u, -u] {
            lim = lim.max(sup.correct(t, w).0.abs());
        }
    }
    lim + 0.5e-3
}

/// Checks every tick the core makes.
struct Check {
    codec: Codec,
    limit: f64,
    ticks: u64,
}

impl Observer for Check {
    fn rx(&mut self, _: &RawFrame, _: Duration) {}
    fn tx(&mut self, _: &RawFrame, _: Duration) {}
    fn tick(&mut self, _: Duration, t: &Tick, _: &Supervisor) {
        self.ticks += 1;
        let Ok(Decoded::Setpoint(s)) = self.codec.decode(&t.setpoint, Duration::ZERO) else {
            panic!("setpoint frame {:?}", t.setpoint);
        };
        let ok = |w: f64| w.abs() <= self.limit;
        assert!(
            ok(s.left_rad_s) && ok(s.right_rad_s),
            "setpoint {s:?} > {}",
            self.limit
        );
        let status = t.status.as_ref().expect("a status every tick");
        let Ok(Decoded::Status(st)) = self.codec.decode(status, Duration::ZERO) else {
            panic!("status frame {status:?}");
        };
        // Internal is also DriveUnresponsive's bit; the core adds it only on its own errors.
        let internal = st.faults.contains(FaultBits::INTERNAL);
        assert_eq!(
            internal,
            t.out.faults.contains(FaultBits::INTERNAL),
            "core Internal"
        );
        match t.out.stop_reason {
            Some(why) => assert!(GARBAGE_CAN_CAUSE.contains(&why), "stopped: {why:?}"),
            None => assert_eq!(t.out.mode, Mode::Tracking),
        }
    }
}

fn rig() -> InProcLoop {
    let mut s = Scenario::builtin("case1").expect("builtin");
    s.mpc.np = 10;
    s.mpc.nc = 5;
    let m = Mission::new(s, Some(Duration::from_millis(100)), StartMode::Flying).expect("mission");
    let cal = Calibration::paper_2024();
    let sup = m
        .supervisor(
            ControllerChoice::MpcAkf,
            true,
            &cal,
            &SafetyConfig::unattended(),
            1.0,
        )
        .expect("supervisor");
    let launch = m.launch_setpoints(&cal, true);
    let core = RuntimeCore::new(codec(), sup);
    let sim = VehicleSim::new(codec(), m, launch, VehicleConfig::default()).expect("vehicle");
    InProcLoop::new(core, sim)
}

fuzz_target!(|data: &[u8]| {
    let mut l = rig();
    let mut warm = Check {
        codec: codec(),
        limit: f64::INFINITY,
        ticks: 0,
    };
    for _ in 0..100 {
        l.step(&mut warm);
    }
    assert_eq!(
        l.core().mode(),
        Mode::Tracking,
        "tracking before the garbage"
    );
    let mut check = Check {
        codec: codec(),
        limit: setpoint_limit(l.core().supervisor()),
        ticks: warm.ticks,
    };
    let mut wait = 0u8;
    for rec in data.chunks_exact(12).take(400) {
        let id = if rec[0] & 1 == 1 {
            CONTRACT[usize::from(rec[1]) % CONTRACT.len()]
        } else {
            u16::from_le_bytes([rec[1], rec[2]]) & 0x7FF
        };
        let len = usize::from(rec[3] % 9);
        if let Some(mut f) = RawFrame::new(id, &rec[4..4 + len]) {
            f.data.copy_from_slice(&rec[4..12]);
            l.inject(&[f]);
        }
        wait = wait.saturating_add(rec[0] >> 1);
        while wait >= 25 {
            wait -= 25;
            l.step(&mut check);
        }
    }
    for _ in 0..100 {
        l.step(&mut check);
    }
    // One tick per 100 ms of the loop (10 ms steps, a tick at every 10th from 0), whatever
    // arrived; and the core never failed to encode.
    let stats = l.core().stats();
    let steps = l.now().as_millis() / 10;
    assert_eq!(u128::from(stats.ticks), steps.div_ceil(10), "ticks");
    assert_eq!(stats.ticks, check.ticks);
    assert_eq!(stats.encode_failures, 0, "encode failures");
});
