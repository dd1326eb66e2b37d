//! The runtime core against the vehicle node, frame by frame in memory on a manual clock: the
//! whole CAN contract both ways, deterministic.
use super::*;
use crate::correction::Calibration;
use crate::io::clock::{Clock, ManualClock};
use crate::io::frame::{MotorSetpoint, SurfaceCommand};
use crate::io::values::ModeRequest;
use crate::runtime::mission::{Mission, StartMode};
use crate::runtime::vehicle::{VehicleConfig, VehicleSim};
use crate::safety::SafetyConfig;
use crate::scenario::Scenario;
use crate::sim::runner::SUBSTEP;
use crate::supervisor::ControllerChoice;

pub(super) struct Loop {
    pub(super) core: RuntimeCore,
    pub(super) sim: VehicleSim,
    pub(super) clock: ManualClock,
    pub(super) period: Duration,
    pub(super) next_tick: Duration,
    pub(super) to_core: Vec<RawFrame>,
    pub(super) sent: Vec<RawFrame>,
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
    let sup = m
        .supervisor(ControllerChoice::MpcKf, true, &cal, &safety, 1.0)
        .expect("supervisor");
    let launch = m.launch_setpoints(&cal, true);
    let codec = || Codec::embedded().expect("codec");
    Loop {
        period: m.period(),
        core: RuntimeCore::new(codec(), sup),
        sim: VehicleSim::new(codec(), m, launch, VehicleConfig::default()).expect("sim"),
        clock: ManualClock::default(),
        next_tick: Duration::ZERO,
        to_core: Vec::new(),
        sent: Vec::new(),
    }
}

impl Loop {
    /// Advances 10 ms: the vehicle integrates and sends, the core receives, and ticks when due.
    pub(super) fn step(&mut self) -> Option<Tick> {
        let now = self.clock.now();
        self.sim.advance(now, &mut self.to_core);
        for f in self.to_core.drain(..) {
            self.core.on_frame(&f, now);
        }
        let mut tick = None;
        if now >= self.next_tick {
            let t = self.core.tick(now);
            let mut back = Vec::new();
            self.sim.on_frame(&t.setpoint, now, &mut back);
            if let Some(s) = t.status {
                self.sim.on_frame(&s, now, &mut back);
            }
            self.to_core.extend(back);
            self.sent.push(t.setpoint);
            self.next_tick += self.period;
            tick = Some(t);
        }
        self.clock.advance(SUBSTEP);
        tick
    }

    pub(super) fn ticks(&mut self, n: usize) -> Vec<Tick> {
        let mut out = Vec::new();
        while out.len() < n {
            out.extend(self.step());
        }
        out
    }

    pub(super) fn setpoint(&self, f: &RawFrame) -> MotorSetpoint {
        match self.core.codec().decode(f, Duration::ZERO) {
            Ok(Decoded::Setpoint(s)) => s,
            other => panic!("not a setpoint: {other:?}"),
        }
    }

    fn command(&self, c: SurfaceCommand) -> RawFrame {
        self.core.codec().encode_command(&c).expect("encodes")
    }
}

fn cmd(counter: u8, mode_request: ModeRequest, estop: bool, clear_estop: bool) -> SurfaceCommand {
    SurfaceCommand {
        mode_request,
        estop,
        clear_estop,
        counter,
    }
}

#[test]
fn case1_over_in_memory_frames_stays_in_the_corridor() {
    let mut l = rig(None, SafetyConfig::unattended());
    let ticks = l.ticks(110);
    assert_eq!(ticks.last().map(|t| t.out.mode), Some(Mode::Done));
    let m = l.sim.tracking();
    assert_eq!(l.sim.deviations().len(), 100, "cycles 1..=100 compared");
    eprintln!("case1 via frames: max {:.3} rms {:.3}", m.max_m, m.rms_m);
    assert!(m.max_m <= 0.6, "max {}", m.max_m);
    // `benthic sim` gives max 0.36 m for MPC+KF with correction; the frame path differs only
    // by DBC resolution and sensor phase.
    assert!(m.max_m < 0.45 && m.rms_m < 0.3, "{m:?}");
    assert_eq!(l.core.stats().rejected + l.core.stats().unknown_id, 0);
}

#[test]
fn every_tick_sends_a_crc_protected_setpoint_with_a_rolling_counter() {
    let mut l = rig(None, SafetyConfig::unattended());
    let ticks = l.ticks(20);
    let codec = l.core.codec();
    let setpoint_id = codec.message(crate::io::dbc::MessageKind::MotorSetpoint).id;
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
    let now = l.clock.now();
    l.core.on_frame(&unknown, now);
    l.core.on_frame(&wrong_dlc, now);
    let t = l.ticks(1).remove(0);
    let st = l.core.stats();
    assert_eq!((st.unknown_id, st.rejected), (1, 1));
    assert_eq!(l.core.codec().stats().wrong_dlc, 1);
    assert_eq!(t.out.mode, Mode::Tracking, "ignored, not acted on");
    match l.core.codec().decode(&t.status.expect("status"), now) {
        Ok(Decoded::Status(s)) => assert!(s.faults.contains(FaultBits::FRAME_REJECTS)),
        other => panic!("{other:?}"),
    }
    let t = l.ticks(1).remove(0);
    match l.core.codec().decode(&t.status.expect("status"), now) {
        Ok(Decoded::Status(s)) => assert!(!s.faults.contains(FaultBits::FRAME_REJECTS)),
        other => panic!("{other:?}"),
    }
    let foreign = l.sent[0];
    l.core.on_frame(&foreign, now);
    assert_eq!(l.core.stats().foreign_supervisor, 1);
}

#[test]
fn estop_frame_zeroes_the_next_setpoint_and_corrupt_or_repeated_commands_do_not() {
    let mut l = rig(Some(Duration::from_millis(100)), SafetyConfig::unattended());
    l.ticks(10);
    let now = l.clock.now();
    let ok = l.command(cmd(0, ModeRequest::None, false, false));
    l.core.on_frame(&ok, now);
    let mut corrupt = l.command(cmd(1, ModeRequest::None, true, false));
    corrupt.data[2] ^= 0xFF;
    l.core.on_frame(&corrupt, now);
    let t = l.ticks(1).remove(0);
    assert!(l.setpoint(&t.setpoint).enable, "corrupt e-stop ignored");
    assert_eq!(l.core.codec().stats().bad_crc, 1);
    // Same counter as the accepted frame: a repeat.
    let repeated = l.command(cmd(0, ModeRequest::None, true, false));
    l.core.on_frame(&repeated, l.clock.now());
    let t = l.ticks(1).remove(0);
    assert!(l.setpoint(&t.setpoint).enable, "repeated e-stop ignored");
    assert_eq!(l.core.supervisor().command_counters().repeated, 1);
    let estop = l.command(cmd(1, ModeRequest::None, true, false));
    l.core.on_frame(&estop, l.clock.now());
    let t = l.ticks(1).remove(0);
    let s = l.setpoint(&t.setpoint);
    assert_eq!((s.left_rad_s, s.right_rad_s, s.enable), (0.0, 0.0, false));
    for t in l.ticks(5) {
        let s = l.setpoint(&t.setpoint);
        assert!(!s.enable && s.left_rad_s == 0.0, "latched");
    }
    let clear = l.command(cmd(2, ModeRequest::None, false, true));
    l.core.on_frame(&clear, l.clock.now());
    assert_eq!(l.ticks(1)[0].out.mode, Mode::Standby);
    let track = l.command(cmd(3, ModeRequest::Track, false, false));
    l.core.on_frame(&track, l.clock.now());
    let t = l.ticks(1).remove(0);
    assert_eq!(t.out.mode, Mode::Tracking);
    assert!(l.setpoint(&t.setpoint).enable);
}

#[test]
fn the_core_reports_the_newest_encoder_arrival_of_each_tick() {
    let mut l = rig(Some(Duration::from_millis(100)), SafetyConfig::unattended());
    let mut seen = 0;
    while seen < 5 {
        let now = l.clock.now();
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

#[test]
fn documented_cansend_frames_decode_as_described() {
    let codec = Codec::embedded().expect("codec");
    let frame = |hex: &str| {
        let bytes: Vec<u8> = (0..hex.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).expect("hex"))
            .collect();
        RawFrame::new(0x010, &bytes).expect("valid")
    };
    // docs/can.md: (frame, request, estop, clear, counter)
    for (hex, req, estop, clear, counter) in [
        ("0200E4", ModeRequest::Track, false, false, 0),
        ("0201F9", ModeRequest::Track, false, false, 1),
        ("1002F2", ModeRequest::None, true, false, 2),
        ("20032E", ModeRequest::None, false, true, 3),
        ("010444", ModeRequest::Standby, false, false, 4),
        ("02058D", ModeRequest::Track, false, false, 5),
        ("0306E6", ModeRequest::Hold, false, false, 6),
        ("04061F", ModeRequest::Stop, false, false, 6),
    ] {
        let f = frame(hex);
        assert_eq!(f.to_string(), format!("010#{hex}"));
        assert_eq!(
            codec.decode(&f, Duration::ZERO),
            Ok(Decoded::Command(cmd(counter, req, estop, clear))),
            "{hex}"
        );
    }
}
