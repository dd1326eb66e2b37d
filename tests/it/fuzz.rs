//! Fuzz-style property tests of every input the vehicle takes from a bus or a file: arbitrary
//! and mutated CAN frames through the decoder and the supervisor's input path, and mutated
//! scenario, calibration, terrain, chassis-log and DBC files through their parsers. None may
//! panic; decoded values must be finite and inside the contract; setpoints stay bounded.
//!
//! Case counts are modest so the suite stays fast; `PROPTEST_CASES=N` raises them for a long
//! run by hand (see docs/reliability.md).

use benthic::calibrate::{InputKind, parse_log};
use benthic::correction::Calibration;
use benthic::inputs::SensorInput;
use benthic::io::dbc::Codec;
use benthic::io::frame::{Decoded, RawFrame};
use benthic::route::terrain::Terrain;
use benthic::runtime::core::RuntimeCore;
use benthic::runtime::mission::{Mission, StartMode};
use benthic::runtime::vehicle::{VehicleConfig, VehicleSim};
use benthic::safety::SafetyConfig;
use benthic::scenario::Scenario;
use benthic::supervisor::ControllerChoice;
use proptest::prelude::*;
use std::time::Duration;

fn cases(default: u32) -> ProptestConfig {
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default);
    ProptestConfig {
        cases,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// The contract's ids, so that random payloads reach every decoder, plus any 11-bit id.
fn frame_id() -> impl Strategy<Value = u16> {
    prop_oneof![
        3 => prop::sample::select(vec![0x010u16, 0x020, 0x100, 0x101, 0x110, 0x111, 0x120, 0x200]),
        1 => 0u16..0x800,
    ]
}

fn raw_frame() -> impl Strategy<Value = RawFrame> {
    (frame_id(), prop::array::uniform8(any::<u8>()), 0u8..=8).prop_map(|(id, data, len)| {
        let mut f = RawFrame::new(id, &data[..usize::from(len)]).expect("11-bit id, <= 8 bytes");
        // Bytes past the DLC are not zero on a real bus; the decoder must ignore them.
        f.data = data;
        f
    })
}

fn finite_and_in_contract(d: &Decoded) -> bool {
    match d {
        Decoded::Sensor(s) => match *s {
            SensorInput::Encoder {
                wheel_speed_rad_s, ..
            } => wheel_speed_rad_s.is_finite() && wheel_speed_rad_s.abs() <= 40.0,
            SensorInput::InsAttitude {
                heading_rad,
                yaw_rate_rad_s,
                heading_sigma_rad,
                ..
            } => {
                heading_rad.is_finite()
                    && yaw_rate_rad_s.is_finite()
                    && heading_sigma_rad.is_finite()
                    && heading_sigma_rad >= 0.0
            }
            SensorInput::InsPosition {
                east_m,
                north_m,
                sigma_m,
                ..
            }
            | SensorInput::UsblFix {
                east_m,
                north_m,
                sigma_m,
                ..
            } => east_m.is_finite() && north_m.is_finite() && sigma_m.is_finite() && sigma_m >= 0.0,
        },
        Decoded::Setpoint(s) => s.left_rad_s.is_finite() && s.right_rad_s.is_finite(),
        Decoded::Command(_) | Decoded::Status(_) => true,
    }
}

proptest! {
    #![proptest_config(cases(20_000))]
    #[test]
    fn fuzz_frame_decoder_never_panics_and_yields_finite_values(f in raw_frame()) {
        let d = CODEC.with(|c| c.decode(&f, Duration::from_millis(5)));
        if let Ok(d) = d {
            prop_assert!(finite_and_in_contract(&d), "{d:?} from {f:?}");
        }
    }
}

/// A supervisor in Tracking on Case 1, fed by the vehicle node for `warm_s` seconds.
struct Rig {
    core: RuntimeCore,
    sim: VehicleSim,
    now: Duration,
    next_tick: Duration,
    period: Duration,
}

impl Rig {
    fn new() -> Self {
        let mut s = Scenario::builtin("case1").unwrap();
        s.mpc.np = 20;
        s.mpc.nc = 10;
        let m = Mission::new(s, Some(Duration::from_millis(100)), StartMode::Flying).unwrap();
        let cal = Calibration::paper_2024();
        let sup = m
            .supervisor(
                ControllerChoice::MpcAkf,
                true,
                &cal,
                &SafetyConfig::unattended(),
                1.0,
            )
            .unwrap();
        let launch = m.launch_setpoints(&cal, true);
        Self {
            period: m.period(),
            core: RuntimeCore::new(Codec::embedded().unwrap(), sup),
            sim: VehicleSim::new(
                Codec::embedded().unwrap(),
                m,
                launch,
                VehicleConfig::default(),
            )
            .unwrap(),
            now: Duration::ZERO,
            next_tick: Duration::ZERO,
        }
    }

    /// 10 ms of the closed loop; `extra` frames reach the core after the vehicle's.
    fn step(&mut self, extra: &[RawFrame]) -> Option<RawFrame> {
        let mut out = Vec::new();
        self.sim.advance(self.now, &mut out);
        for f in out.iter().chain(extra) {
            self.core.on_frame(f, self.now);
        }
        let mut sent = None;
        if self.now >= self.next_tick {
            let t = self.core.tick(self.now);
            let mut back = Vec::new();
            self.sim.on_frame(&t.setpoint, self.now, &mut back);
            if let Some(s) = &t.status {
                self.sim.on_frame(s, self.now, &mut back);
            }
            for f in &back {
                self.core.on_frame(f, self.now);
            }
            self.next_tick += self.period;
            sent = Some(t.setpoint);
        }
        self.now += Duration::from_millis(10);
        sent
    }
}

thread_local! {
    /// Parsed once per thread: the DBC parse would otherwise dominate every case.
    static CODEC: Codec = Codec::embedded().unwrap();
}

fn setpoint_of(f: &RawFrame) -> (f64, f64) {
    match CODEC.with(|c| c.decode(f, Duration::ZERO)) {
        Ok(Decoded::Setpoint(s)) => (s.left_rad_s, s.right_rad_s),
        other => panic!("the core sent {other:?}"),
    }
}

proptest! {
    #![proptest_config(cases(64))]
    /// Garbage on the bus (any id, payload and DLC, stale or corrupt) between good frames: the
    /// loop keeps ticking with valid, bounded setpoint frames.
    #[test]
    fn fuzz_supervisor_input_path_keeps_setpoints_valid_and_bounded(
        bursts in prop::collection::vec(prop::collection::vec(raw_frame(), 0..12), 60..120),
    ) {
        let mut rig = Rig::new();
        for _ in 0..100 {
            rig.step(&[]);
        }
        for burst in &bursts {
            if let Some(f) = rig.step(burst) {
                let (l, r) = setpoint_of(&f);
                prop_assert!(l.is_finite() && r.is_finite());
                prop_assert!(l.abs() <= 30.0 && r.abs() <= 30.0, "{l} {r}");
            }
        }
        prop_assert!(rig.core.stats().ticks > 0);
    }

    /// Frames with ids outside the contract never change what the supervisor does: the same
    /// run with and without them sends bit-identical setpoints.
    #[test]
    fn fuzz_frames_outside_the_contract_never_change_state(
        bursts in prop::collection::vec(
            prop::collection::vec(
                (0x300u16..0x800, prop::array::uniform8(any::<u8>()), 0u8..=8),
                0..6,
            ),
            40,
        ),
    ) {
        let (mut clean, mut noisy) = (Rig::new(), Rig::new());
        for burst in &bursts {
            let foreign: Vec<RawFrame> = burst
                .iter()
                .map(|(id, d, n)| RawFrame::new(*id, &d[..usize::from(*n)]).unwrap())
                .collect();
            for _ in 0..5 {
                let a = clean.step(&[]);
                let b = noisy.step(&foreign);
                prop_assert_eq!(a, b);
            }
        }
        prop_assert!(noisy.core.stats().unknown_id > 0 || bursts.iter().all(|b| b.is_empty()));
    }
}

/// A valid text mutated by byte flips, deletions, duplications and truncation.
fn mutated(base: &'static str) -> impl Strategy<Value = String> {
    let len = base.len();
    prop::collection::vec((0..len.max(1), any::<u8>(), 0u8..4), 1..8).prop_map(move |edits| {
        let mut b = base.as_bytes().to_vec();
        for (at, byte, kind) in edits {
            if b.is_empty() {
                break;
            }
            let at = at % b.len();
            match kind {
                0 => b[at] = byte,
                1 => {
                    b.remove(at);
                }
                2 => {
                    let chunk: Vec<u8> = b[at..(at + 16).min(b.len())].to_vec();
                    b.splice(at..at, chunk);
                }
                _ => b.truncate(at),
            }
        }
        String::from_utf8_lossy(&b).into_owned()
    })
}

const SCENARIO: &str = include_str!("../../scenarios/case2.toml");
const CALIBRATION: &str = include_str!("../../calibration/paper-2024.toml");
const TERRAIN: &str = include_str!("../data/case2-terrain.asc");
const DBC: &str = include_str!("../../can_dbc/benthic.dbc");

fn chassis_log() -> &'static str {
    "time_s,track,wheel_speed_rad_s,track_speed_mps\n\
     0.0,left,1.0,0.28\n0.1,left,1.0,0.29\n0.2,right,2.0,0.61\n0.3,right,2.0,0.60\n"
}

proptest! {
    #![proptest_config(cases(2_000))]
    #[test]
    fn fuzz_scenario_parser(text in mutated(SCENARIO)) {
        let _ = Scenario::from_toml_str(&text, "fuzz.toml");
    }

    #[test]
    fn fuzz_calibration_parser(text in mutated(CALIBRATION)) {
        let _ = Calibration::from_toml_str(&text, "fuzz.toml");
    }

    #[test]
    fn fuzz_terrain_parser(text in mutated(TERRAIN)) {
        if let Ok(t) = Terrain::from_asc_str(&text, "fuzz.asc") {
            let _ = t.slope_map_deg();
        }
    }

    #[test]
    fn fuzz_chassis_log_parser(text in mutated(chassis_log())) {
        for kind in [InputKind::Auto, InputKind::Log, InputKind::Points] {
            let _ = parse_log(&text, "fuzz.csv", kind);
        }
    }

    #[test]
    fn fuzz_dbc_parser(text in mutated(DBC)) {
        let _ = Codec::from_dbc_str(&text, "fuzz.dbc");
    }

    #[test]
    fn fuzz_parsers_on_arbitrary_text(text in "\\PC{0,400}") {
        let _ = Scenario::from_toml_str(&text, "fuzz.toml");
        let _ = Calibration::from_toml_str(&text, "fuzz.toml");
        let _ = Terrain::from_asc_str(&text, "fuzz.asc");
        let _ = parse_log(&text, "fuzz.csv", InputKind::Auto);
    }
}
