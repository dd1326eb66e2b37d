//! The runtime core against the vehicle node, frame by frame in memory on a manual clock: the
//! whole CAN contract both ways, deterministic.
use super::*;
use crate::auth::{CommandKey, KeyRing, Signer, Verifier};
use crate::correction::Calibration;
use crate::inputs::SensorInput;
use crate::node::inproc::InProcLoop;
use crate::node::mission::{Mission, StartMode};
use crate::node::observe::NoObserver;
use crate::node::vehicle::{VehicleConfig, VehicleSim};
use crate::safety::SafetyConfig;
use crate::scenario::Scenario;
use crate::supervisor::ControllerChoice;
use crate::wire::frame::{MotorSetpoint, SurfaceCommand};
use crate::wire::values::ModeRequest;

pub(super) struct Loop {
    /// The one closed loop over the frame codec (`node::inproc`), the vehicle waiting for the
    /// first enabled setpoint as a separate process would.
    pub(super) lp: InProcLoop,
    pub(super) sent: Vec<RawFrame>,
    /// The surface's signer (the core verifies with the same key).
    pub(super) signer: Signer,
}

fn surface_key() -> CommandKey {
    CommandKey::from_bytes(*b"benthic-core-key")
}

pub(super) fn mission(period: Option<Duration>) -> Mission {
    let mut s = Scenario::builtin("case1").expect("builtin");
    if period.is_some() {
        s.mpc.np = 20;
        s.mpc.nc = 10;
    }
    Mission::new(s, period, StartMode::Flying).expect("mission")
}

pub(super) fn rig(period: Option<Duration>, safety: SafetyConfig) -> Loop {
    let m = mission(period);
    let cal = Calibration::paper_2024();
    let ring = KeyRing {
        current: surface_key(),
        previous: None,
    };
    let sup = m
        .supervisor(ControllerChoice::MpcKf, true, &cal, &safety, 1.0)
        .expect("supervisor")
        .with_command_auth(Verifier::new(ring, 0), 0x010);
    let launch = m.launch_setpoints(&cal, true);
    let codec = || Codec::embedded().expect("codec");
    let sim = VehicleSim::new(codec(), m, launch, VehicleConfig::default()).expect("sim");
    Loop {
        lp: InProcLoop::new(RuntimeCore::new(codec(), sup), sim),
        sent: Vec::new(),
        signer: Signer::new(surface_key(), 1),
    }
}

impl Loop {
    /// Advances 10 ms: the vehicle integrates and sends, the core receives, and ticks when due.
    pub(super) fn step(&mut self) -> Option<Tick> {
        let t = self.lp.step_tick(&mut NoObserver);
        if let Some(t) = &t {
            self.sent.push(t.setpoint);
        }
        t
    }

    pub(super) fn now(&self) -> Duration {
        self.lp.now()
    }

    pub(super) fn core(&self) -> &RuntimeCore {
        self.lp.core()
    }

    pub(super) fn core_mut(&mut self) -> &mut RuntimeCore {
        self.lp.core_mut()
    }

    pub(super) fn sim(&self) -> &VehicleSim {
        self.lp.sim()
    }

    /// A frame another node sends, received by the core now (between two steps).
    pub(super) fn receive(&mut self, f: &RawFrame) {
        let now = self.lp.now();
        self.lp.core_mut().on_frame(f, now);
    }

    pub(super) fn ticks(&mut self, n: usize) -> Vec<Tick> {
        let mut out = Vec::new();
        while out.len() < n {
            out.extend(self.step());
        }
        out
    }

    pub(super) fn setpoint(&self, f: &RawFrame) -> MotorSetpoint {
        match self.core().codec().decode(f, Duration::ZERO) {
            Ok(Decoded::Setpoint(s)) => s,
            other => panic!("not a setpoint: {other:?}"),
        }
    }

    /// An authentic command frame, as `benthic command` sends it.
    fn command(&mut self, mode_request: ModeRequest, estop: bool, clear_estop: bool) -> RawFrame {
        self.lp
            .core()
            .codec()
            .sign_command(mode_request, estop, clear_estop, &mut self.signer)
            .expect("encodes")
    }
}

#[test]
fn case1_over_in_memory_frames_stays_in_the_corridor() {
    let mut l = rig(None, SafetyConfig::unattended());
    let ticks = l.ticks(110);
    assert_eq!(ticks.last().map(|t| t.out.mode), Some(Mode::Done));
    let m = l.sim().tracking();
    assert_eq!(l.sim().deviations().len(), 100, "cycles 1..=100 compared");
    eprintln!("case1 via frames: max {:.3} rms {:.3}", m.max_m, m.rms_m);
    assert!(m.max_m <= 0.6, "max {}", m.max_m);
    // `benthic sim` gives max 0.36 m for MPC+KF with correction; the frame path differs only
    // by DBC resolution and sensor phase.
    assert!(m.max_m < 0.45 && m.rms_m < 0.3, "{m:?}");
    assert_eq!(l.core().stats().rejected + l.core().stats().unknown_id, 0);
}

#[test]
fn every_tick_sends_a_crc_protected_setpoint_with_a_rolling_counter() {
    let mut l = rig(None, SafetyConfig::unattended());
    let ticks = l.ticks(20);
    let codec = l.core().codec();
    let setpoint_id = codec
        .message(crate::wire::dbc::MessageKind::MotorSetpoint)
        .id;
    for (k, t) in ticks.iter().enumerate() {
        assert_eq!(t.setpoint.id, setpoint_id);
        let s = l.setpoint(&t.setpoint);
        assert_eq!(usize::from(s.counter), k % 16);
        assert_eq!(s.enable, t.out.drive_enabled);
        assert!(t.status.is_some());
        let mut bad = t.setpoint;
        bad.data[5] ^= 0x01;
        assert!(codec.decode(&bad, Duration::ZERO).is_err(), "CRC checked");
    }
    assert!(ticks[1..].iter().all(|t| t.out.mode == Mode::Tracking));
}

#[test]
fn unknown_ids_and_wrong_dlc_are_counted_and_ignored() {
    let mut l = rig(None, SafetyConfig::unattended());
    l.ticks(3);
    let unknown = RawFrame::new(0x7AB, &[1, 2, 3]).expect("valid");
    let wrong_dlc = RawFrame::new(0x100, &[0, 0, 0, 0, 0]).expect("valid");
    let now = l.now();
    l.core_mut().on_frame(&unknown, now);
    l.core_mut().on_frame(&wrong_dlc, now);
    let t = l.ticks(1).remove(0);
    let st = l.core().stats();
    assert_eq!((st.unknown_id, st.rejected), (1, 1));
    assert_eq!(l.core().codec().stats().wrong_dlc, 1);
    assert_eq!(t.out.mode, Mode::Tracking, "ignored, not acted on");
    match l.core().codec().decode(&t.status.expect("status"), now) {
        Ok(Decoded::Status(s)) => assert!(s.faults.contains(FaultBits::FRAME_REJECTS)),
        other => panic!("{other:?}"),
    }
    let t = l.ticks(1).remove(0);
    match l.core().codec().decode(&t.status.expect("status"), now) {
        Ok(Decoded::Status(s)) => assert!(!s.faults.contains(FaultBits::FRAME_REJECTS)),
        other => panic!("{other:?}"),
    }
    let foreign = l.sent[0];
    l.core_mut().on_frame(&foreign, now);
    assert_eq!(l.core().stats().foreign_supervisor, 1);
}

/// A supervisor (re)started on a bus whose USBL already sends: the first fix it hears was
/// measured before it started. Dropped and counted apart, not a rejected (bad) frame: no
/// FRAME_REJECTS fault, the loop tracks on.
#[test]
fn a_fix_measured_before_the_supervisor_started_is_dropped_not_rejected() {
    let mut l = rig(None, SafetyConfig::unattended());
    l.ticks(2);
    let now = l.now();
    let fix = SensorInput::UsblFix {
        east_m: 0.0,
        north_m: 0.0,
        sigma_m: 1.5,
        valid_at: Duration::ZERO,
    };
    // Sent with an age of now + 3 s: received at `now`, it was valid 3 s before the epoch.
    let sent_at = now + Duration::from_secs(3);
    let f = l
        .core()
        .codec()
        .encode_sensor(&fix, sent_at)
        .expect("encodes");
    l.core_mut().on_frame(&f, now);
    let t = l.ticks(1).remove(0);
    let st = l.core().stats();
    assert_eq!((st.before_epoch, st.rejected), (1, 0));
    let c = l.core().codec().stats();
    assert_eq!((c.before_epoch, c.other), (1, 0));
    assert_eq!(t.out.mode, Mode::Tracking);
    match l.core().codec().decode(&t.status.expect("status"), now) {
        Ok(Decoded::Status(s)) => assert!(!s.faults.contains(FaultBits::FRAME_REJECTS)),
        other => panic!("{other:?}"),
    }
}

#[test]
fn any_estop_frame_zeroes_the_next_setpoint_and_forged_or_replayed_commands_do_nothing() {
    let mut l = rig(Some(Duration::from_millis(100)), SafetyConfig::unattended());
    l.ticks(10);
    let now = l.now();
    let ok = l.command(ModeRequest::None, false, false);
    l.core_mut().on_frame(&ok, now);
    let mut forged_hold = l.command(ModeRequest::Hold, false, false);
    forged_hold.data[6] ^= 0x01;
    l.core_mut().on_frame(&forged_hold, now);
    let t = l.ticks(1).remove(0);
    assert!(
        l.setpoint(&t.setpoint).enable,
        "Hold with a bad MAC ignored"
    );
    match l.core().codec().decode(&t.status.expect("status"), now) {
        Ok(Decoded::Status(s)) => assert!(
            s.faults.contains(FaultBits::FRAME_REJECTS),
            "a refused command shows in the status"
        ),
        other => panic!("{other:?}"),
    }
    l.receive(&ok);
    let t = l.ticks(1).remove(0);
    assert!(l.setpoint(&t.setpoint).enable, "replayed frame ignored");
    let c = l.core().supervisor().command_counters();
    assert_eq!((c.accepted, c.bad_mac, c.replayed), (1, 1, 1));
    // An EStop whose MAC does not verify still stops at the next tick.
    let mut estop = l.command(ModeRequest::None, true, false);
    estop.data[7] ^= 0x80;
    l.receive(&estop);
    let t = l.ticks(1).remove(0);
    let s = l.setpoint(&t.setpoint);
    assert_eq!((s.left_rad_s, s.right_rad_s, s.enable), (0.0, 0.0, false));
    for t in l.ticks(5) {
        let s = l.setpoint(&t.setpoint);
        assert!(!s.enable && s.left_rad_s == 0.0, "latched");
    }
    let mut forged_clear = l.command(ModeRequest::Track, false, true);
    forged_clear.data[4] ^= 0x10;
    l.receive(&forged_clear);
    assert_eq!(l.ticks(1)[0].out.mode, Mode::Fault, "forged ClearEStop");
    let clear = l.command(ModeRequest::None, false, true);
    l.receive(&clear);
    assert_eq!(l.ticks(1)[0].out.mode, Mode::Standby);
    let track = l.command(ModeRequest::Track, false, false);
    l.receive(&track);
    let t = l.ticks(1).remove(0);
    assert_eq!(t.out.mode, Mode::Tracking);
    assert!(l.setpoint(&t.setpoint).enable);
    // `cansend can0 010#10`: one byte, EStop set — undecodable (DLC 1), honoured all the same.
    let short = RawFrame::new(0x010, &[0x10]).expect("frame");
    l.receive(&short);
    let t = l.ticks(1).remove(0);
    assert!(
        !l.setpoint(&t.setpoint).enable,
        "short EStop frame honoured"
    );
    assert_eq!(l.core().codec().stats().wrong_dlc, 1);
    let c = l.core().supervisor().command_counters();
    assert_eq!((c.estops, c.estops_unauthenticated, c.bad_mac), (2, 2, 3));
}

#[test]
fn the_core_reports_the_newest_encoder_arrival_of_each_tick() {
    let mut l = rig(Some(Duration::from_millis(100)), SafetyConfig::unattended());
    let mut seen = 0;
    while seen < 5 {
        let now = l.now();
        if let Some(t) = l.step() {
            seen += 1;
            // 50 Hz encoders and a 10 Hz tick on one 10 ms grid: the newest arrived with the
            // tick itself; five inputs per 20 ms (2 encoders, attitude, ...) over 100 ms.
            assert_eq!(t.newest_encoder_at, Some(now));
            if seen > 1 {
                assert!(t.inputs >= 15, "{} inputs", t.inputs);
            }
        }
    }
}

/// docs/can.md's example: Track with the example key 000102…0f at freshness 1.
const DOCUMENTED_TRACK_FRAME: &str = "010#02010000C6437343";

#[test]
fn documented_command_frames_decode_as_described() {
    let codec = Codec::embedded().expect("codec");
    let frame = |hex: &str| {
        let bytes: Vec<u8> = (0..hex.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).expect("hex"))
            .collect();
        RawFrame::new(0x010, &bytes).expect("valid")
    };
    // docs/can.md: (frame, request, estop, clear, freshness, MAC)
    for (hex, req, estop, clear, freshness_low, mac) in [
        (
            "0201000012345678",
            ModeRequest::Track,
            false,
            false,
            1,
            0x7856_3412,
        ),
        (
            "10ffffff00000000",
            ModeRequest::None,
            true,
            false,
            0xff_ffff,
            0,
        ),
        (
            "20020100efbeadde",
            ModeRequest::None,
            false,
            true,
            0x102,
            0xdead_beef,
        ),
    ] {
        let f = frame(hex);
        assert_eq!(f.to_string(), format!("010#{}", hex.to_uppercase()));
        assert_eq!(
            codec.decode(&f, Duration::ZERO),
            Ok(Decoded::Command(SurfaceCommand {
                mode_request: req,
                estop,
                clear_estop: clear,
                freshness_low,
                mac,
            })),
            "{hex}"
        );
    }
    // the frame `benthic command` sends for the documented example key
    let key = CommandKey::from_bytes([
        0x00, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x0a, 0x0b, 0x0c, 0x0d, 0x0e,
        0x0f,
    ]);
    let f = codec
        .sign_command(ModeRequest::Track, false, false, &mut Signer::new(key, 1))
        .expect("signs");
    assert_eq!(f.to_string(), DOCUMENTED_TRACK_FRAME);
}
