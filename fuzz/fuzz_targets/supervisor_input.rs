//! libFuzzer target: the supervisor's input path. A Case 1 mission runs in process (vehicle node
//! and runtime core exchanging real frames); after one second of tracking, the fuzz input is put
//! on the bus as extra frames between the vehicle's (any id, 1 in 2 a contract id; any DLC and
//! payload; 0–50 ms apart), then one more second. Every setpoint frame the core sends must decode
//! to finite wheel speeds within the frame's limit.
#![no_main]

use benthic::correction::Calibration;
use benthic::io::dbc::Codec;
use benthic::io::frame::{Decoded, RawFrame};
use benthic::record::{RecordError, RecordSummary, Recorder};
use benthic::runtime::core::{RuntimeCore, Tick};
use benthic::runtime::inproc::InProcLoop;
use benthic::runtime::mission::{Mission, StartMode};
use benthic::runtime::vehicle::{VehicleConfig, VehicleSim};
use benthic::safety::SafetyConfig;
use benthic::scenario::Scenario;
use benthic::supervisor::{ControllerChoice, Supervisor};
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;
use std::time::Duration;

/// Parsed once per process; every core gets a clone.
fn codec() -> Codec {
    static C: OnceLock<Codec> = OnceLock::new();
    C.get_or_init(|| Codec::embedded().expect("dbc")).clone()
}

const CONTRACT: [u16; 8] = [0x010, 0x020, 0x100, 0x101, 0x110, 0x111, 0x120, 0x200];

/// Checks every setpoint the core sends.
struct Check(Codec);

impl Recorder for Check {
    fn rx(&mut self, _: &RawFrame, _: Duration) {}
    fn tx(&mut self, f: &RawFrame, _: Duration) {
        if let Ok(Decoded::Setpoint(s)) = self.0.decode(f, Duration::ZERO) {
            let ok = |w: f64| w.is_finite() && w.abs() <= 30.0;
            assert!(ok(s.left_rad_s) && ok(s.right_rad_s), "setpoint {s:?}");
        }
    }
    fn tick(&mut self, _: Duration, _: &Tick, _: &Supervisor) {}
    fn finish(&mut self) -> Result<RecordSummary, RecordError> {
        Ok(RecordSummary::default())
    }
}

fn rig() -> InProcLoop {
    let mut s = Scenario::builtin("case1").expect("builtin");
    s.mpc.np = 10;
    s.mpc.nc = 5;
    let m = Mission::new(s, Some(Duration::from_millis(100)), StartMode::Flying).expect("mission");
    let cal = Calibration::paper_2024();
    let sup = m
        .supervisor(ControllerChoice::MpcAkf, true, &cal, &SafetyConfig::unattended(), 1.0)
        .expect("supervisor");
    let launch = m.launch_setpoints(&cal, true);
    let core = RuntimeCore::new(codec(), sup);
    let sim = VehicleSim::new(codec(), m, launch, VehicleConfig::default())
        .expect("vehicle");
    InProcLoop::new(core, sim)
}

fuzz_target!(|data: &[u8]| {
    let mut l = rig();
    let mut check = Check(codec());
    for _ in 0..100 {
        l.step(&mut check);
    }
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
    // One tick per 100 ms of the loop, whatever arrived.
    let expected = l.now().as_millis() / 100;
    assert!(u128::from(l.core().stats().ticks) + 1 >= expected, "ticks stopped");
});
