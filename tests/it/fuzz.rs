//! Fuzz-style property tests of every input the vehicle takes from a bus or a file: arbitrary
//! and mutated CAN frames through the decoder and the supervisor's input path, and mutated
//! scenario, calibration, terrain, chassis-log and DBC files through their parsers. None may
//! panic; decoded values must be finite and inside the contract; setpoints stay bounded.
//!
//! Case counts are modest so the suite stays fast; `PROPTEST_CASES=N` raises them for a long
//! run by hand (see docs/reliability.md).

use benthic::calibrate::{InputKind, parse_log};
use benthic::correction::Calibration;
use benthic::inputs::{SensorInput, Track};
use benthic::node::core::{RuntimeCore, Tick};
use benthic::node::inproc::InProcLoop;
use benthic::node::mission::{Mission, StartMode};
use benthic::node::observe::NoObserver;
use benthic::node::vehicle::{VehicleConfig, VehicleSim};
use benthic::route::terrain::Terrain;
use benthic::safety::{Mode, SafetyConfig, StopReason};
use benthic::scenario::Scenario;
use benthic::supervisor::ControllerChoice;
use benthic::wire::dbc::Codec;
use benthic::wire::frame::{
    Decoded, FaultBits, ModeRequest, RawFrame, SupervisorStatus, SurfaceCommand,
};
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
        Decoded::Progress(p) => {
            p.progress_m.is_finite() && p.progress_m >= 0.0 && p.route_length_m.is_finite()
        }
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

/// A supervisor in Tracking on Case 1, fed by the vehicle node for `warm_s` seconds: the one
/// closed loop over the frame codec (`node::inproc`), foreign frames injected into its steps.
struct Rig {
    lp: InProcLoop,
}

impl Rig {
    fn new() -> Self {
        let mut s = Scenario::builtin("case1").unwrap();
        s.mpc.np = 20;
        s.mpc.nc = 10;
        let m = Mission::new(s, Some(Duration::from_millis(100)), StartMode::Flying).unwrap();
        let cal = Calibration::paper_2024();
        let ring = benthic::auth::KeyRing {
            current: benthic::auth::CommandKey::from_bytes(*b"fuzz-command-key"),
            previous: None,
        };
        let sup = m
            .supervisor(
                ControllerChoice::MpcAkf,
                true,
                &cal,
                &SafetyConfig::unattended(),
                1.0,
            )
            .unwrap()
            .with_command_auth(benthic::auth::Verifier::new(ring, 0), 0x010);
        let launch = m.launch_setpoints(&cal, true);
        let sim = VehicleSim::new(
            Codec::embedded().unwrap(),
            m,
            launch,
            VehicleConfig::default(),
        )
        .unwrap();
        Self {
            lp: InProcLoop::new(RuntimeCore::new(Codec::embedded().unwrap(), sup), sim),
        }
    }

    fn core(&self) -> &RuntimeCore {
        self.lp.core()
    }

    /// 10 ms of the closed loop; `extra` frames reach the core after the vehicle's.
    fn step(&mut self, extra: &[RawFrame]) -> Option<RawFrame> {
        self.step_tick(extra).map(|t| t.setpoint)
    }

    /// [`Self::step`], with all the tick produced.
    fn step_tick(&mut self, extra: &[RawFrame]) -> Option<Tick> {
        self.lp.inject(extra);
        self.lp.step_tick(&mut NoObserver)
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

fn status_of(f: &RawFrame) -> SupervisorStatus {
    match CODEC.with(|c| c.decode(f, Duration::ZERO)) {
        Ok(Decoded::Status(s)) => s,
        other => panic!("the core sent {other:?} as its status"),
    }
}

/// The largest motor setpoint the supervisor can command: the MPC's nominal limit `u_max`
/// (stops only ever step toward zero from a command within it) through the correction f⁻¹,
/// either track and direction, plus half the DBC's 0.001 rad/s step: 4.578 rad/s for Case 1
/// with the paper's calibration, against the frame's ±30.
fn setpoint_limit(core: &RuntimeCore) -> f64 {
    let sup = core.supervisor();
    let u = sup.config().limits.u_max_rad_s;
    let mut lim: f64 = 0.0;
    for t in [Track::Left, Track::Right] {
        for w in [u, -u] {
            lim = lim.max(sup.correct(t, w).0.abs());
        }
    }
    lim + 0.5e-3
}

/// The stops garbage on the bus may legitimately cause: frames the codec accepts carry values a
/// real node could send (encoder speeds the drive does not follow, a command with a valid CRC
/// and counter). Anything else (a timeout, a solver failure, an invalid estimate) is a bug.
/// An EStop is honoured from any frame on the command id with its bit set; every other
/// operator stop needs a MAC garbage cannot forge. In-range sensor frames are not
/// authenticated: a burst of consistent forged fixes can move the estimate off the route until
/// the MPC finds no feasible plan (a ramp stop; found by the libFuzzer target, its input is a
/// seed of `fuzz/seeds/supervisor_input/`).
const GARBAGE_CAN_CAUSE: [StopReason; 3] = [
    StopReason::DriveUnresponsive,
    StopReason::EStop,
    StopReason::SolverExhausted,
];

/// What every tick under garbage must satisfy: a setpoint within the controller's limit after
/// correction (not just the frame's ±30, which the core clamps to anyway), a status frame, no
/// Internal bit the core added (non-finite setpoint, encode failure), and a stop only for a
/// reason the garbage can cause.
fn check_tick(core: &RuntimeCore, t: &Tick, limit: f64) -> Result<(), TestCaseError> {
    let (l, r) = setpoint_of(&t.setpoint);
    prop_assert!(
        l.abs() <= limit && r.abs() <= limit,
        "setpoint ({l}, {r}) beyond the limit {limit} (cycle {}, {:?})",
        t.out.cycle,
        t.out.mode
    );
    let status = status_of(t.status.as_ref().expect("every tick sends a status"));
    // Internal is also how DriveUnresponsive is reported (no spare bit); the core adds it only
    // for a non-finite setpoint or an encode failure.
    let internal = status.faults.contains(FaultBits::INTERNAL);
    prop_assert_eq!(
        internal,
        t.out.faults.contains(FaultBits::INTERNAL),
        "the core flagged Internal: {:?}",
        t.out.setpoints
    );
    prop_assert!(
        !internal || t.out.stop_reason == Some(StopReason::DriveUnresponsive),
        "Internal with stop reason {:?}",
        t.out.stop_reason
    );
    prop_assert_eq!(core.stats().encode_failures, 0);
    if let Some(why) = t.out.stop_reason {
        prop_assert!(
            GARBAGE_CAN_CAUSE.contains(&why),
            "garbage stopped the vehicle with {why:?}"
        );
        prop_assert!(
            why != StopReason::EStop || core.supervisor().command_counters().estops > 0,
            "{why:?} without an EStop"
        );
        prop_assert_eq!(
            core.supervisor().command_counters().accepted,
            0,
            "a forgery passed"
        );
    } else {
        prop_assert_eq!(t.out.mode, Mode::Tracking);
    }
    Ok(())
}

/// A contract frame that must change nothing: a sensor or command frame with a DLC other than
/// its message's (EStop bit clear: an EStop is honoured even undecodable), or a well-formed
/// command other than EStop whose MAC was not made with the key (a forgery).
fn refused_frame() -> impl Strategy<Value = RawFrame> {
    (
        prop::sample::select(vec![0x010u16, 0x100, 0x101, 0x110, 0x111, 0x120]),
        prop::array::uniform8(any::<u8>()),
        0u8..=8,
        any::<bool>(),
        (1usize..5, any::<bool>(), 0u32..(1 << 24), any::<u32>()),
    )
        .prop_map(
            |(id, mut data, len, forged, (mode, clear, freshness_low, mac))| {
                CODEC.with(|c| {
                    if id == 0x010 && forged {
                        let cmd = SurfaceCommand {
                            mode_request: ModeRequest::ALL[mode],
                            estop: false,
                            clear_estop: clear,
                            freshness_low,
                            mac,
                        };
                        return c.encode_command(&cmd).expect("encodes");
                    }
                    if id == 0x010 {
                        data[0] &= !0x10;
                    }
                    let dlc = c.message(c.kind_of(id).expect("a contract id")).dlc;
                    let len = if len == dlc { (len + 1) % 9 } else { len };
                    let mut f = RawFrame::new(id, &data[..usize::from(len)]).expect("valid");
                    f.data = data;
                    f
                })
            },
        )
}

proptest! {
    #![proptest_config(cases(64))]
    /// Garbage on the bus (any id, payload and DLC, stale or corrupt) between good frames: the
    /// loop ticks on time with setpoints within the controller's limit after correction, no
    /// encode failure, no Internal bit from the core, and stops only for what the garbage can
    /// legitimately cause.
    #[test]
    fn fuzz_supervisor_input_path_keeps_setpoints_valid_and_bounded(
        bursts in prop::collection::vec(prop::collection::vec(raw_frame(), 0..12), 60..120),
    ) {
        let mut rig = Rig::new();
        for _ in 0..100 {
            rig.step(&[]);
        }
        prop_assert_eq!(rig.core().mode(), Mode::Tracking);
        let limit = setpoint_limit(rig.core());
        let ticks_before = rig.core().stats().ticks;
        let mut ticked = 0;
        for burst in &bursts {
            if let Some(t) = rig.step_tick(burst) {
                ticked += 1;
                check_tick(rig.core(), &t, limit)?;
            }
        }
        // One tick per period of the loop, whatever arrived.
        prop_assert_eq!(rig.core().stats().ticks - ticks_before, ticked);
        prop_assert_eq!(ticked, (bursts.len() as u64).div_ceil(10));
    }

    /// Contract frames that are refused (wrong DLC, a forged command) never change what the
    /// supervisor does: it stays in Tracking and sends bit-identical setpoints to a run
    /// without them; each one is counted as rejected (codec) or refused (MAC).
    #[test]
    fn fuzz_refused_contract_frames_keep_tracking_with_identical_setpoints(
        bursts in prop::collection::vec(prop::collection::vec(refused_frame(), 0..6), 40),
    ) {
        let (mut clean, mut noisy) = (Rig::new(), Rig::new());
        for _ in 0..100 {
            clean.step(&[]);
            noisy.step(&[]);
        }
        let refused = |r: &Rig| {
            r.core().stats().rejected + r.core().supervisor().command_counters().refused()
        };
        let rejected = refused(&noisy);
        // the bursts, then one more tick period: commands are judged at the tick after them
        let quiet = vec![Vec::new(); 2];
        for burst in bursts.iter().chain(&quiet) {
            for _ in 0..5 {
                let a = clean.step_tick(&[]);
                let b = noisy.step_tick(burst);
                prop_assert_eq!(a.is_some(), b.is_some());
                if let (Some(a), Some(b)) = (a, b) {
                    prop_assert_eq!(a.setpoint, b.setpoint);
                    prop_assert_eq!(b.out.mode, Mode::Tracking);
                    prop_assert_eq!(b.out.stop_reason, None);
                }
            }
        }
        let sent: usize = bursts.iter().map(Vec::len).sum();
        prop_assert_eq!(refused(&noisy) - rejected, 5 * sent as u64);
        prop_assert_eq!(noisy.core().stats().encode_failures, 0);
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
        prop_assert!(noisy.core().stats().unknown_id > 0 || bursts.iter().all(|b| b.is_empty()));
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
