//! Safety reactions of the supervisor core, closed around the truth-model plant and sensors at
//! 10 Hz (deterministic: simulated time only).
use super::*;
use crate::auth::{CommandKey, KeyRing, Signer, Verifier};
use crate::inputs::ModeRequest;
use crate::inputs::SensorInput;
use crate::inputs::{SurfaceCommand, command_byte};
use crate::safety::StartPolicy;
use crate::scenario::Scenario;
use crate::sim::plant::Plant;
use crate::sim::sensors::Sensors;

const PERIOD: Duration = Duration::from_millis(100);
const COMMAND_ID: u16 = 0x010;

fn surface_key() -> CommandKey {
    CommandKey::from_bytes(*b"benthic-test-key")
}

fn authenticated(sup: Supervisor) -> Supervisor {
    let ring = KeyRing {
        current: surface_key(),
        previous: None,
    };
    sup.with_command_auth(Verifier::new(ring, 0), COMMAND_ID)
}
const SUB: Duration = Duration::from_millis(10);

struct Rig {
    sup: Supervisor,
    plant: Plant,
    sensors: Sensors,
    now: Duration,
    inbox: Vec<Stamped>,
    /// The surface's signer (the supervisor holds the same key).
    signer: Signer,
    /// Every input handed to the supervisor.
    delivered: Vec<Stamped>,
}

fn scenario() -> Scenario {
    let mut s = Scenario::builtin("case1").expect("builtin");
    s.period = PERIOD;
    s.cycles = 1000;
    s.mpc.np = 20;
    s.mpc.nc = 10;
    s
}

fn rig(safety: Option<SafetyConfig>) -> Rig {
    rig_with(ControllerChoice::MpcKf, safety)
}

fn supervisor(controller: ControllerChoice) -> Supervisor {
    supervisor_with(controller, &SafetyConfig::unattended()).expect("builds")
}

fn supervisor_with(
    controller: ControllerChoice,
    safety: &SafetyConfig,
) -> Result<Supervisor, SupervisorError> {
    supervisor_from(&scenario(), controller, safety)
}

fn supervisor_from(
    s: &Scenario,
    controller: ControllerChoice,
    safety: &SafetyConfig,
) -> Result<Supervisor, SupervisorError> {
    let reference = s.reference().expect("reference");
    let u0 = reference.input(0);
    let cfg = SupervisorConfig {
        vehicle: s.vehicle,
        period: s.period,
        controller,
        correction: true,
        mpc: s.mpc.clone(),
        nmpc: s.nmpc.clone(),
        limits: s.input_limits(),
        estimator: s.estimator,
    };
    Supervisor::new(cfg, reference, Calibration::paper_2024(), u0, safety)
}

fn rig_with(controller: ControllerChoice, safety: Option<SafetyConfig>) -> Rig {
    rig_from(scenario(), controller, safety)
}

fn rig_from(s: Scenario, controller: ControllerChoice, safety: Option<SafetyConfig>) -> Rig {
    let reference = s.reference().expect("reference");
    let u0 = reference.input(0);
    let safety = safety.unwrap_or_else(SafetyConfig::unattended);
    let sup = authenticated(supervisor_from(&s, controller, &safety).expect("valid safety"));
    let (l0, _) = sup.correct(Track::Left, u0.left_rad_s);
    let (r0, _) = sup.correct(Track::Right, u0.right_rad_s);
    let truth = Calibration::paper_2024();
    let plant = Plant::new(
        s.vehicle,
        &s.truth,
        Box::new(truth.left.clone()),
        Box::new(truth.right.clone()),
        s.path.start(),
        WheelSpeeds::new(l0, r0),
        s.seed,
    )
    .expect("plant");
    let mut sensors = Sensors::new(&s.sensors, s.vehicle, s.seed).expect("sensors");
    let mut inbox = Vec::new();
    sensors.poll(Duration::ZERO, plant.state(), &mut inbox);
    Rig {
        sup,
        plant,
        sensors,
        now: Duration::ZERO,
        inbox,
        signer: Signer::new(surface_key(), 1),
        delivered: Vec::new(),
    }
}

impl Rig {
    fn command(
        &mut self,
        mode_request: ModeRequest,
        estop: bool,
        clear_estop: bool,
    ) -> StampedCommand {
        let a = self
            .signer
            .sign(COMMAND_ID, command_byte(mode_request, estop, clear_estop));
        StampedCommand {
            received_at: self.now,
            command: SurfaceCommand {
                mode_request,
                estop,
                clear_estop,
                freshness_low: a.freshness_low,
                mac: a.mac,
            },
        }
    }

    /// A command as an attacker without the key makes it: the next freshness value, any MAC.
    fn forged(&self, mode_request: ModeRequest, estop: bool, clear_estop: bool) -> StampedCommand {
        let f = self.signer.next_freshness();
        StampedCommand {
            received_at: self.now,
            command: SurfaceCommand {
                mode_request,
                estop,
                clear_estop,
                freshness_low: (f & crate::auth::FRESHNESS_MASK) as u32,
                mac: 0x5eed_f00d,
            },
        }
    }

    /// One control tick with `commands`, then one period of plant and sensors; `keep` filters
    /// what the sensors deliver (a dropped sensor).
    fn tick(&mut self, commands: &[StampedCommand], keep: &dyn Fn(&Stamped) -> bool) -> StepOutput {
        let inputs: Vec<Stamped> = self.inbox.drain(..).filter(|s| keep(s)).collect();
        let out = self.sup.step_with(self.now, &inputs, commands);
        self.delivered.extend_from_slice(&inputs);
        for _ in 0..(PERIOD.as_millis() / SUB.as_millis()) {
            let u = if out.drive_enabled {
                out.setpoints
            } else {
                WheelSpeeds::ZERO
            };
            self.plant.step(u, SUB.as_secs_f64());
            self.now += SUB;
            self.sensors
                .poll(self.now, self.plant.state(), &mut self.inbox);
        }
        out
    }

    fn run(&mut self, ticks: usize) -> StepOutput {
        for _ in 1..ticks {
            self.tick(&[], &all);
        }
        self.tick(&[], &all)
    }
}

fn all(_: &Stamped) -> bool {
    true
}

fn no_left_encoder(s: &Stamped) -> bool {
    !matches!(
        s.input,
        SensorInput::Encoder {
            track: Track::Left,
            ..
        }
    )
}

fn no_attitude(s: &Stamped) -> bool {
    !matches!(s.input, SensorInput::InsAttitude { .. })
}

fn no_fix(s: &Stamped) -> bool {
    !matches!(
        s.input,
        SensorInput::InsPosition { .. } | SensorInput::UsblFix { .. }
    )
}

fn is_zero(w: WheelSpeeds) -> bool {
    w.left_rad_s == 0.0 && w.right_rad_s == 0.0
}

impl Rig {
    /// Arrival time of the last delivered input that `keep` rejects.
    fn last_dropped_kind(&self, keep: &dyn Fn(&Stamped) -> bool) -> Duration {
        self.delivered
            .iter()
            .filter(|s| !keep(s))
            .map(|s| s.received_at)
            .max()
            .unwrap_or_default()
    }
}

/// Drops `keep`-rejected inputs after 3 s of tracking; returns (arrival of the last such input
/// delivered, time of the first all-zero setpoint, the output then).
fn silence(keep: &dyn Fn(&Stamped) -> bool) -> (Duration, Duration, StepOutput, Rig) {
    let mut r = rig(None);
    let out = r.run(30);
    assert_eq!(out.mode, Mode::Tracking);
    assert!(!is_zero(out.setpoints));
    let t_last = r.last_dropped_kind(keep);
    for _ in 0..20 {
        let t = r.now;
        let out = r.tick(&[], keep);
        if is_zero(out.setpoints) {
            return (t_last, t, out, r);
        }
    }
    panic!("setpoints never reached zero");
}

#[test]
fn encoder_silence_stops_to_zero_within_two_periods_of_the_timeout() {
    let (t_last, t_zero, out, mut r) = silence(&no_left_encoder);
    let timeout = Duration::from_secs_f64(SafetyConfig::default().encoder_timeout_s);
    let late = t_zero.saturating_sub(t_last + timeout);
    assert!(late <= 2 * PERIOD, "zero {late:?} after the timeout");
    assert_eq!(out.stop_reason, Some(StopReason::EncoderTimeout));
    assert!(out.faults.contains(FaultBits::ENCODER_TIMEOUT));
    assert_eq!(out.mode, Mode::Fault, "at rest in the same tick");
    assert!(!out.drive_enabled);
    // Latched: encoders back, still a fault and zero.
    let out = r.run(5);
    assert_eq!(out.mode, Mode::Fault);
    assert!(is_zero(out.setpoints));
}

#[test]
fn ins_silence_stops_to_zero_within_two_periods_of_the_timeout() {
    let (t_last, t_zero, out, _) = silence(&no_attitude);
    let timeout = Duration::from_secs_f64(SafetyConfig::default().ins_timeout_s);
    assert!(t_zero.saturating_sub(t_last + timeout) <= 2 * PERIOD);
    assert_eq!(out.stop_reason, Some(StopReason::InsTimeout));
    assert!(out.faults.contains(FaultBits::INS_TIMEOUT));
}

#[test]
fn fast_stop_halves_then_zeroes() {
    let mut r = rig(None);
    let before = r.run(30).nominal;
    let mut seen = Vec::new();
    for _ in 0..6 {
        let out = r.tick(&[], &no_left_encoder);
        seen.push((out.mode, out.nominal));
    }
    let first = seen
        .iter()
        .position(|(m, _)| *m == Mode::Stopping)
        .expect("a stop");
    let half = seen[first].1;
    assert!(
        (half.left_rad_s - before.left_rad_s / 2.0).abs() < 0.2,
        "{half:?} vs {before:?}"
    );
    assert!(is_zero(seen[first + 1].1), "{seen:?}");
}

#[test]
fn position_outage_dead_reckons_for_the_configured_time_then_stops() {
    let safety = SafetyConfig {
        dead_reckoning_s: 3.0,
        ..SafetyConfig::unattended()
    };
    let mut r = rig(Some(safety));
    r.run(20);
    let t_last = r.last_dropped_kind(&no_fix);
    let mut stop_at = None;
    for _ in 0..60 {
        let t = r.now;
        let out = r.tick(&[], &no_fix);
        if out.mode != Mode::Tracking {
            stop_at = Some((t, out));
            break;
        }
    }
    let (t, out) = stop_at.expect("stopped");
    let dr = t - t_last;
    assert!(
        dr > Duration::from_secs(3) && dr <= Duration::from_millis(3100),
        "dead-reckoned {dr:?}"
    );
    assert_eq!(out.mode, Mode::Stopping, "a ramp stop, not a fast one");
    assert_eq!(out.stop_reason, Some(StopReason::PositionLost));
    assert!(out.faults.contains(FaultBits::POSITION_STALE));
    assert!(!is_zero(out.setpoints));
}

#[test]
fn estop_zeroes_at_the_next_tick_latches_and_clears_by_command() {
    let mut r = rig(None);
    r.run(20);
    let c = r.command(ModeRequest::None, true, false);
    let out = r.tick(&[c], &all);
    assert!(is_zero(out.setpoints) && !out.drive_enabled);
    assert_eq!(out.mode, Mode::Fault);
    assert!(out.faults.contains(FaultBits::ESTOP));
    assert!(r.sup.estop_latched());
    for req in [ModeRequest::None, ModeRequest::Track, ModeRequest::Standby] {
        let c = r.command(req, false, false);
        let out = r.tick(&[c], &all);
        assert_eq!(out.mode, Mode::Fault, "{req:?}");
        assert!(is_zero(out.setpoints));
    }
    let c = r.command(ModeRequest::None, false, true);
    assert_eq!(r.tick(&[c], &all).mode, Mode::Standby);
    let c = r.command(ModeRequest::Track, false, false);
    let out = r.tick(&[c], &all);
    assert_eq!(out.mode, Mode::Tracking);
    assert!(!is_zero(out.setpoints));
    assert_eq!(r.sup.command_counters().estops, 1);
}

#[test]
fn replayed_forged_and_old_commands_are_ignored() {
    let mut r = rig(None);
    r.run(40);
    let ok = r.command(ModeRequest::None, false, false);
    r.tick(&[ok], &all);
    let mut replayed = ok;
    replayed.received_at = r.now;
    let out = r.tick(&[replayed], &all);
    assert_eq!(out.mode, Mode::Tracking, "replayed command ignored");
    // a Hold that is not authentic: the forgery moves nothing, the real next one counts
    let forged = r.forged(ModeRequest::Hold, false, false);
    assert_eq!(r.tick(&[forged], &all).mode, Mode::Tracking, "forged Hold");
    // a bit flipped on the way: the MAC covers what is acted on
    let mut flipped = r.command(ModeRequest::None, false, false);
    flipped.command.mode_request = ModeRequest::Stop;
    assert_eq!(r.tick(&[flipped], &all).mode, Mode::Tracking, "altered");
    let mut old = r.command(ModeRequest::Hold, false, false);
    old.received_at = r.now.saturating_sub(Duration::from_secs(3));
    let out = r.tick(&[old], &all);
    assert_eq!(out.mode, Mode::Tracking, "3 s old command ignored");
    let c = r.sup.command_counters();
    assert_eq!((c.accepted, c.replayed, c.bad_mac, c.too_old), (1, 1, 2, 1));
}

/// The three attacks of issue 15 on the unauthenticated path, on the real core: after an
/// EStop a forged Track+ClearEStop cleared it; a forged Track started a mission; forged frames
/// sent ahead of the real ones suppressed them (an EStop included).
#[test]
fn forgeries_neither_clear_an_estop_nor_start_a_mission_nor_suppress_real_commands() {
    let mut r = rig(Some(SafetyConfig::default()));
    r.run(5);
    let forged = r.forged(ModeRequest::Track, false, false);
    assert_eq!(r.tick(&[forged], &all).mode, Mode::Standby, "forged Track");
    let c = r.command(ModeRequest::Track, false, false);
    assert_eq!(r.tick(&[c], &all).mode, Mode::Tracking);
    let e = r.command(ModeRequest::None, true, false);
    assert_eq!(r.tick(&[e], &all).mode, Mode::Fault);
    let forged = r.forged(ModeRequest::Track, false, true);
    let out = r.tick(&[forged], &all);
    assert_eq!(out.mode, Mode::Fault, "forged Track+ClearEStop");
    assert!(is_zero(out.setpoints) && r.sup.estop_latched());
    // forged frames ahead of each real one: the real ones still pass
    for _ in 0..5 {
        let f = r.forged(ModeRequest::Stop, false, false);
        let real = r.command(ModeRequest::None, false, false);
        r.tick(&[f, real], &all);
    }
    let clear = r.command(ModeRequest::None, false, true);
    assert_eq!(
        r.tick(&[clear], &all).mode,
        Mode::Standby,
        "real ClearEStop"
    );
    let c = r.command(ModeRequest::Track, false, false);
    assert_eq!(r.tick(&[c], &all).mode, Mode::Tracking, "real Track");
    let c = r.sup.command_counters();
    assert_eq!((c.bad_mac, c.estops, c.estops_unauthenticated), (7, 1, 0));
    // Track, EStop, the five real keep-alives, ClearEStop, Track
    assert_eq!(c.accepted, 9);
}

#[test]
fn an_estop_is_honoured_whatever_its_mac_and_without_a_key() {
    let mut r = rig(None);
    r.run(20);
    let forged = r.forged(ModeRequest::None, true, false);
    let out = r.tick(&[forged], &all);
    assert_eq!(out.mode, Mode::Fault, "an EStop with a bad MAC stops");
    assert!(is_zero(out.setpoints) && !out.drive_enabled);
    let c = r.sup.command_counters();
    assert_eq!((c.estops, c.estops_unauthenticated, c.bad_mac), (1, 1, 1));
    // no key at all: Track refused (no_key), EStop honoured
    let mut r = rig(Some(SafetyConfig::default()));
    r.sup = std::mem::replace(&mut r.sup, dummy())
        .with_command_auth(Verifier::without_key(), COMMAND_ID);
    r.run(5);
    let t = r.command(ModeRequest::Track, false, false);
    assert_eq!(r.tick(&[t], &all).mode, Mode::Standby);
    let e = r.command(ModeRequest::None, true, false);
    assert_eq!(r.tick(&[e], &all).mode, Mode::Fault);
    let c = r.sup.command_counters();
    assert_eq!((c.no_key, c.estops, c.accepted), (2, 1, 0));
    // an undecodable EStop (the core saw the bit on a frame it could not decode)
    let mut r = rig(None);
    r.run(20);
    r.sup.undecodable_estop();
    assert_eq!(r.tick(&[], &all).mode, Mode::Fault);
    assert_eq!(r.sup.command_counters().estops_unauthenticated, 1);
}

#[test]
fn command_start_waits_for_track_and_starts_the_route_clock_there() {
    let mut r = rig(Some(SafetyConfig::default()));
    let out = r.run(5);
    assert_eq!(out.mode, Mode::Standby);
    assert!(is_zero(out.setpoints) && !out.drive_enabled);
    assert_eq!(out.cycle, 0);
    let c = r.command(ModeRequest::Track, false, false);
    let out = r.tick(&[c], &all);
    assert_eq!((out.mode, out.cycle), (Mode::Tracking, 0));
    // The flying start: the first move starts from the initial wheel speeds, not from zero.
    assert!(out.nominal.left_rad_s > 1.0, "{:?}", out.nominal);
    let c = r.command(ModeRequest::Track, false, false);
    assert_eq!(r.tick(&[c], &all).cycle, 1);
}

#[test]
fn link_loss_finishes_the_segment_then_holds_and_track_resumes() {
    let safety = SafetyConfig {
        start: StartPolicy::Auto,
        link_timeout_s: 2.0,
        ..SafetyConfig::default()
    };
    let mut r = rig(Some(safety));
    r.sup = std::mem::replace(&mut r.sup, dummy()).with_segment_ends(vec![80, 500]);
    for _ in 0..10 {
        let c = r.command(ModeRequest::Track, false, false);
        r.tick(&[c], &all);
    }
    // Link silent from here (t = 1 s): lost after 2 s, at cycle ~30; hold at cycle 80.
    let mut held = None;
    for _ in 0..200 {
        let out = r.tick(&[], &all);
        if out.cycle < 80 {
            assert!(out.mode.is_driving(), "cycle {}: {:?}", out.cycle, out.mode);
        }
        if out.cycle > 40 {
            assert!(out.faults.contains(FaultBits::COMMAND_TIMEOUT));
        }
        if out.mode == Mode::Standby {
            held = Some(out);
            break;
        }
    }
    let held = held.expect("held");
    assert!(is_zero(held.setpoints));
    assert_eq!(r.sup.command_counters().link_losses, 1);
    let frozen = held.cycle;
    let out = r.run(10);
    assert_eq!(
        (out.mode, out.cycle),
        (Mode::Standby, frozen),
        "route clock paused"
    );
    // The surface sender resumes with its next freshness value (it never reuses one).
    r.signer = Signer::new(surface_key(), r.signer.next_freshness() + 40);
    let c = r.command(ModeRequest::Track, false, false);
    let out = r.tick(&[c], &all);
    assert_eq!((out.mode, out.cycle), (Mode::Tracking, frozen));
    assert!(!out.faults.contains(FaultBits::COMMAND_TIMEOUT));
}

fn dummy() -> Supervisor {
    rig(None).sup
}

#[test]
fn a_safety_table_with_a_command_age_below_the_period_is_refused() {
    let s = SafetyConfig {
        command_max_age_s: 0.05,
        ..SafetyConfig::default()
    };
    let e = supervisor_with(ControllerChoice::MpcKf, &s)
        .err()
        .expect("rejected");
    assert!(e.to_string().contains("command_max_age_s"), "{e}");
    let bad = SafetyConfig {
        dead_reckoning_s: -1.0,
        ..SafetyConfig::default()
    };
    assert!(supervisor_with(ControllerChoice::MpcKf, &bad).is_err());
}

#[test]
fn hold_request_ramps_down_at_the_rate_limit() {
    let mut r = rig(None);
    let u = r.run(20).nominal;
    let c = r.command(ModeRequest::Hold, false, false);
    let out = r.tick(&[c], &all);
    assert_eq!(
        (out.mode, out.stop_reason),
        (Mode::Stopping, Some(StopReason::Hold))
    );
    let d = scenario().input_limits().du_max_rad_s;
    assert!((u.left_rad_s - out.nominal.left_rad_s - d).abs() < 1e-9);
    assert!(out.drive_enabled);
}

#[test]
fn hold_cycle_is_the_next_segment_end() {
    assert_eq!(hold_cycle(&[10, 20], 5), 10);
    assert_eq!(hold_cycle(&[10, 20], 10), 10);
    assert_eq!(hold_cycle(&[10, 20], 15), 20);
    assert_eq!(hold_cycle(&[10, 20], 25), 25);
    assert_eq!(hold_cycle(&[], 7), 7);
}

/// `benthic run` feeds each sensor input to the estimator as its frame arrives and ticks with
/// none; the simulator used to hand them over in a batch at the tick. Both must give the same
/// outputs bit for bit, with every filter (the 8-state one of `mpc-akf-d` included).
#[test]
fn inputs_fed_as_they_arrive_give_the_same_ticks_as_a_batch() {
    for controller in [ControllerChoice::MpcAkf, ControllerChoice::MpcAkfD] {
        let mut r = rig_with(controller, None);
        let mut online = supervisor(controller);
        let mut fed = 0;
        for tick in 0..150 {
            let now = r.now;
            let batch = r.tick(&[], &all);
            for s in &r.delivered[fed..] {
                online.ingest(s);
            }
            fed = r.delivered.len();
            let one_by_one = online.step_with(now, &[], &[]);
            assert_eq!(
                batch.setpoints, one_by_one.setpoints,
                "{controller:?} tick {tick}"
            );
            assert_eq!(
                batch.estimate, one_by_one.estimate,
                "{controller:?} tick {tick}"
            );
            assert_eq!(batch.mode, one_by_one.mode, "{controller:?} tick {tick}");
            assert_eq!(batch.disturbance, one_by_one.disturbance);
        }
        assert!(
            matches!(r.sup.modes.mode(), Mode::Tracking),
            "{controller:?}"
        );
        assert!(fed > 150 * 10, "{fed} inputs");
    }
}

/// Mission progress kept across a restart (`resume.rs`), on the same rig.
#[path = "resume_tests.rs"]
mod resume;
