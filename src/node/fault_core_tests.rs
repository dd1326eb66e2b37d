//! Faults at the core level, frame by frame on the manual (injected) clock: clock jumps,
//! non-finite values at the supervisor's input boundary, forced solver failures, a drive that
//! ignores its setpoints, the vehicle-side injections (`--fault`) the vcan tests use, the
//! progress governor waiting for a vehicle its drive stopped, and a start beside the route.
use super::tests::{Loop, mission, rig};
use super::*;
use crate::correction::Calibration;
use crate::inputs::Track;
use crate::node::inject::{FaultSpec, fail_windows};
use crate::node::inproc::InProcLoop;
use crate::node::vehicle::{VehicleConfig, VehicleSim};
use crate::safety::{SafetyConfig, StopReason};
use crate::supervisor::ControllerChoice;

const T: Duration = Duration::from_millis(100);

fn safety() -> SafetyConfig {
    SafetyConfig::unattended()
}

/// The 10 Hz loop with vehicle faults and/or a failing controller.
fn faulty(vehicle: &[&str], run: &[&str]) -> Loop {
    faulty_on(mission(Some(T)), vehicle, run)
}

/// Case 1 at 10 Hz with USBL fixes.
fn usbl_mission() -> crate::node::mission::Mission {
    let s = crate::scenario::Scenario::from_toml_str(
        include_str!("../../tests/data/case1-10hz-usbl.toml"),
        "case1-10hz-usbl.toml",
    )
    .expect("scenario");
    crate::node::mission::Mission::new(s, None, crate::node::mission::StartMode::Flying)
        .expect("mission")
}

fn faulty_on(m: crate::node::mission::Mission, vehicle: &[&str], run: &[&str]) -> Loop {
    faulty_with(m, &safety(), vehicle, run)
}

fn faulty_with(
    m: crate::node::mission::Mission,
    safety: &SafetyConfig,
    vehicle: &[&str],
    run: &[&str],
) -> Loop {
    let mut l = rig(Some(T), safety.clone());
    let cal = Calibration::paper_2024();
    let parse = |v: &[&str]| -> Vec<FaultSpec> {
        v.iter()
            .map(|s| FaultSpec::parse(s).expect("spec"))
            .collect()
    };
    let sup = m
        .supervisor(ControllerChoice::MpcKf, true, &cal, safety, 1.0)
        .expect("supervisor")
        .with_failing_controller(fail_windows(&parse(run), T));
    let launch = m.launch_setpoints(&cal, true);
    let cfg = VehicleConfig {
        faults: parse(vehicle),
        ..VehicleConfig::default()
    };
    let sim = VehicleSim::new(Codec::embedded().expect("codec"), m, launch, cfg).expect("sim");
    l.lp = InProcLoop::new(
        RuntimeCore::new(Codec::embedded().expect("codec"), sup),
        sim,
    );
    l
}

fn zero(l: &Loop, t: &Tick) -> bool {
    let s = l.setpoint(&t.setpoint);
    s.left_rad_s == 0.0 && s.right_rad_s == 0.0 && !s.enable
}

#[test]
fn clock_jumps_forward_stop_on_stale_sensors_and_backward_ones_are_held_and_counted() {
    let mut l = rig(Some(T), safety());
    l.ticks(30);
    assert_eq!(l.core().mode(), Mode::Tracking);
    // Backwards: a tick dated 5 s before the last one is held at the last tick's time.
    let last = l.core().last_tick;
    let t = l
        .core_mut()
        .tick(last.saturating_sub(Duration::from_secs(5)));
    assert_eq!(l.core().stats().clock_backwards, 1);
    assert_eq!(t.out.mode, Mode::Tracking);
    assert!(l.setpoint(&t.setpoint).enable);
    assert_eq!(
        l.core().last_tick,
        last,
        "time never runs backwards in the core"
    );
    // A frame stamped an hour before the last tick (a wall-clock step under a kernel stamp)
    // is moved up to it: it can neither expire a watchdog nor rewind the estimator.
    l.ticks(5);
    let f = l
        .core()
        .codec()
        .encode_sensor(
            &crate::inputs::SensorInput::Encoder {
                track: Track::Left,
                wheel_speed_rad_s: 1.0,
                ticks: 0,
            },
            Duration::ZERO,
        )
        .expect("a valid encoder frame encodes");
    let before = l.core().stats().sensor_inputs;
    l.core_mut().on_frame(&f, Duration::ZERO);
    assert_eq!(
        l.core().stats().sensor_inputs,
        before + 1,
        "the hour-old frame is accepted at the last tick's time, not rejected as too old"
    );
    assert_eq!(l.ticks(1)[0].out.mode, Mode::Tracking);
    // Forwards: the tick time jumps 2 s with no frame in between (a stall, or a clock step):
    // the sensors are 2 s old, a fast stop: zero within 2 ticks, then Fault.
    let jump = l.core().last_tick + Duration::from_secs(2);
    let a = l.core_mut().tick(jump);
    let b = l.core_mut().tick(jump + T);
    assert_eq!(a.out.stop_reason, Some(StopReason::EncoderTimeout));
    assert!(zero(&l, &b), "zero at the second tick after the jump");
    assert_eq!(l.core_mut().tick(jump + 2 * T).out.mode, Mode::Fault);
}

#[test]
fn the_runtime_clock_is_monotonic() {
    // `ScaledClock` is tokio's monotonic `Instant` scaled; a wall-clock step cannot move it.
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_time()
        .start_paused(true)
        .build()
        .expect("rt");
    rt.block_on(async {
        let c = crate::runtime::wall_clock::ScaledClock::new(20.0);
        let mut prev = c.now();
        for i in 0..2000u64 {
            tokio::time::advance(Duration::from_micros(i % 7)).await;
            let now = c.now();
            assert!(now >= prev);
            prev = now;
        }
        let hour = Duration::from_secs(3600);
        let now = c.now();
        let past = c.from_kernel(std::time::SystemTime::now() - hour);
        let future = c.from_kernel(std::time::SystemTime::now() + hour);
        assert!(past <= now && future == now, "{past:?} {future:?} {now:?}");
    });
}

#[test]
fn non_finite_values_at_the_supervisor_input_boundary_are_rejected_and_counted() {
    use crate::inputs::{SensorInput, Stamped};
    let mut l = rig(Some(T), safety());
    l.ticks(20);
    let now = l.core().last_tick;
    let bad = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY];
    let mut inputs = Vec::new();
    for x in bad {
        inputs.extend([
            SensorInput::Encoder {
                track: Track::Left,
                wheel_speed_rad_s: x,
                ticks: 0,
            },
            SensorInput::InsAttitude {
                heading_rad: x,
                yaw_rate_rad_s: 0.0,
                heading_sigma_rad: 0.01,
            },
            SensorInput::InsAttitude {
                heading_rad: 0.0,
                yaw_rate_rad_s: 0.0,
                heading_sigma_rad: x,
            },
            SensorInput::InsPosition {
                east_m: x,
                north_m: 0.0,
                sigma_m: 0.5,
                valid_at: now,
            },
            SensorInput::UsblFix {
                east_m: 0.0,
                north_m: x,
                sigma_m: 2.0,
                valid_at: now,
            },
            SensorInput::UsblFix {
                east_m: 0.0,
                north_m: 0.0,
                sigma_m: x,
                valid_at: now,
            },
        ]);
    }
    let n = inputs.len() as u64;
    let before = l.core().supervisor().counters().rejected_invalid;
    for input in inputs {
        l.core_mut().supervisor_mut().ingest(&Stamped {
            received_at: now,
            input,
        });
    }
    let t = l.ticks(1).remove(0);
    assert_eq!(
        l.core().supervisor().counters().rejected_invalid - before,
        n
    );
    assert_eq!(t.out.mode, Mode::Tracking);
    let s = l.setpoint(&t.setpoint);
    assert!(s.enable && s.left_rad_s.is_finite() && s.right_rad_s.is_finite());
    assert!(t.out.estimate.is_some_and(|p| p.is_finite()));
}

#[test]
fn forced_solver_failures_bridge_with_the_shifted_plan_then_ramp_to_a_fault() {
    // Two failing cycles: bridged, tracking goes on.
    let mut l = faulty(&[], &["solver-fail@2+0.2"]);
    l.ticks(60);
    let c = l.core().supervisor().counters();
    assert_eq!((c.solver_fallbacks, c.solver_exhausted), (2, 0));
    assert_eq!(l.core().mode(), Mode::Tracking);
    // For good: K = 3 fallbacks, then exhausted, a ramp stop and Fault.
    let mut l = faulty(&[], &["solver-fail@2"]);
    let ticks = l.ticks(150);
    let c = l.core().supervisor().counters();
    assert_eq!((c.solver_fallbacks, c.solver_exhausted), (3, 1));
    let first_fail = 20; // 2 s of cycles after the first driving tick (tick 0)
    let stop = ticks
        .iter()
        .position(|t| t.out.mode == Mode::Stopping)
        .expect("stopping");
    assert_eq!(stop, first_fail + 3, "stopping at the 4th failed cycle");
    let rest = ticks
        .iter()
        .position(|t| t.out.mode == Mode::Fault)
        .expect("fault");
    assert!(zero(&l, &ticks[rest]));
    assert_eq!(
        l.core().supervisor().stop_reason(),
        Some(StopReason::SolverExhausted)
    );
    eprintln!("solver failure: stop ramp {} ticks", rest - stop);
}

#[test]
fn a_drive_that_ignores_its_setpoints_is_stopped_within_the_ack_timeout() {
    let mut l = faulty(&["drive-stall@3"], &[]);
    let ticks = l.ticks(80);
    let c = l.core().supervisor().counters();
    assert_eq!(c.drive_unresponsive, 1);
    let stop = ticks
        .iter()
        .position(|t| t.out.stop_reason == Some(StopReason::DriveUnresponsive))
        .expect("stopped");
    let zero_at = ticks[stop..]
        .iter()
        .position(|t| zero(&l, t))
        .expect("zero")
        + stop;
    // Stall at 3 s after the launch (tick ~30): the wheels coast down past the 2 rad/s
    // tolerance, then 1 s of divergence, then ≤ 2 ticks to zero.
    eprintln!("drive stall: stop at tick {stop}, zero at tick {zero_at}");
    assert!(stop > 30 && stop <= 30 + 10 + 10, "{stop}");
    assert!(zero_at - stop <= 2);
    assert_eq!(ticks[zero_at + 1].out.mode, Mode::Fault);
}

#[test]
fn vehicle_faults_reach_the_supervisor_as_intended() {
    // USBL jumps are rejected by the gate and counted; a delayed USBL fix is still used.
    let mut l = faulty_on(usbl_mission(), &["usbl-jump@0=10"], &[]);
    l.ticks(400);
    let (c, v) = (l.core().supervisor().counters(), l.sim().stats());
    assert!(v.fault_usbl_jumped >= 3, "{v:?}");
    assert_eq!(c.rejected_outlier, v.fault_usbl_jumped, "{c:?}");
    let mut l = faulty_on(usbl_mission(), &["fix-delay@0=3"], &[]);
    l.ticks(400);
    let (c, v) = (l.core().supervisor().counters(), l.sim().stats());
    assert!(v.fault_fixes_delayed >= 3, "{v:?}");
    assert_eq!((c.rejected_too_old, c.rejected_outlier), (0, 0), "{c:?}");
    assert!(l.sim().tracking().max_m < 0.6);
    // A fix outage suppresses INS position and USBL; the attitude silence stops fast.
    let mut l = faulty(&["fix-outage@1+5"], &[]);
    l.ticks(100);
    assert!(l.sim().stats().fault_frames_suppressed >= 5);
    assert_eq!(
        l.core().mode(),
        Mode::Tracking,
        "5 s < 30 s of dead reckoning"
    );
    let mut l = faulty(&["ins-silence@2"], &[]);
    l.ticks(60);
    assert_eq!(
        l.core().supervisor().stop_reason(),
        Some(StopReason::InsTimeout)
    );
}

/// Case 1 (T = 1 s) with vehicle faults, run to Done or Fault (at most 1300 s of virtual time);
/// the loop and the last tick's mode.
fn case1_until_the_end(hold_lag_m: f64, safety: &SafetyConfig, vehicle: &[&str]) -> (Loop, Mode) {
    let mut s = crate::scenario::Scenario::builtin("case1").expect("builtin");
    s.mpc.progress_hold_lag_m = hold_lag_m;
    let m = crate::node::mission::Mission::new(s, None, crate::node::mission::StartMode::Flying)
        .expect("mission");
    until_the_end(m, safety, vehicle)
}

/// Runs `m` to Done or Fault (at most 1300 s of virtual time).
fn until_the_end(
    m: crate::node::mission::Mission,
    safety: &SafetyConfig,
    vehicle: &[&str],
) -> (Loop, Mode) {
    let mut l = faulty_with(m, safety, vehicle, &[]);
    let mut last = Mode::Standby;
    for _ in 0..130_000 {
        if let Some(t) = l.step() {
            last = t.out.mode;
            if matches!(last, Mode::Done | Mode::Fault) {
                break;
            }
        }
    }
    (l, last)
}

/// Case 1 with the setpoints lost for 8 s from t = 30 s: the drive's watchdog stops the vehicle
/// 2.5 periods in and it stands for ~5.5 s (the ack time-out is set beyond the outage, as in
/// the soak, so the supervisor keeps tracking). Returns the largest deviation over the cycles
/// after the outage, the governor's held cycles and the final mode.
fn case1_with_a_drive_side_stop(hold_lag_m: f64) -> (f64, u64, Mode) {
    let safety = SafetyConfig {
        drive_ack_timeout_s: 20.0,
        ..SafetyConfig::unattended()
    };
    let (l, last) = case1_until_the_end(hold_lag_m, &safety, &["setpoint-loss@30+8"]);
    assert!(
        l.sim().stats().fault_setpoints_lost >= 7,
        "{:?}",
        l.sim().stats()
    );
    assert_eq!(
        l.sim().stats().setpoint_timeouts,
        1,
        "the drive's watchdog stopped it"
    );
    let resumed = l.sim().resumptions(30);
    assert_eq!(resumed.len(), 1, "one resumption: {resumed:?}");
    assert_eq!(resumed[0].compared, 30, "{resumed:?}");
    // Cycles from 45 on: the vehicle is moving again (the launch is the plant's t = 0).
    let after: f64 =
        l.lp.deviations()
            .iter()
            .skip(44)
            .map(|d| d.position_m)
            .fold(0.0, f64::max);
    let held = l.core().supervisor().progress_stats().held_cycles;
    (after, held, last)
}

#[test]
fn after_a_drive_side_stop_the_reference_waits_for_the_vehicle() {
    let (off, held_off, mode_off) = case1_with_a_drive_side_stop(0.0);
    let (on, held_on, mode_on) = case1_with_a_drive_side_stop(0.5);
    eprintln!(
        "drive-side stop of ~5.5 s in Case 1: deviation after it {off:.3} m with the clock alone, {on:.3} m with the progress governor ({held_on} cycles held)"
    );
    assert_eq!(held_off, 0);
    assert_eq!((mode_off, mode_on), (Mode::Done, Mode::Done));
    assert!(
        off > 2.0,
        "the clock alone runs away from the stopped vehicle: {off}"
    );
    assert!(
        on <= 0.6,
        "max deviation after resumption {on} m (bound 0.6 m)"
    );
    // ~5.5 s standing, plus what the acceleration from rest (max_wheel_accel) loses.
    assert!((5..=15).contains(&held_on), "held {held_on} cycles");
}

#[test]
fn a_vehicle_that_never_gets_on_is_given_up_after_the_no_progress_timeout() {
    // The drive never sees a setpoint again from t = 30 s and the ack watchdog is off: only the
    // route's progress tells that the vehicle stands.
    let safety = SafetyConfig {
        drive_ack_timeout_s: 0.0,
        no_progress_timeout_s: 10.0,
        ..SafetyConfig::unattended()
    };
    let (l, mode) = case1_until_the_end(0.5, &safety, &["setpoint-loss@30"]);
    assert_eq!(mode, Mode::Fault);
    assert_eq!(
        l.core().supervisor().stop_reason(),
        Some(StopReason::NoProgress)
    );
    // Stopped at ~32.5 s (2.5 periods of the drive's watchdog); the route stands from the
    // first sample it cannot reach, and 10 s later the supervisor gives up.
    let cycle = l.core().supervisor().cycle();
    let t = l.now().as_secs_f64();
    eprintln!("no progress: gave up at t = {t:.1} s, cycle {cycle}");
    assert!((30..=35).contains(&cycle), "cycle {cycle}");
    assert!((40.0..=55.0).contains(&t), "t {t}");
    // With the clock alone the route runs away from the standing vehicle: nothing watches
    // progress, and it ends however the runaway reference ends it.
    let (l, mode) = case1_until_the_end(0.0, &safety, &["setpoint-loss@30"]);
    let reason = l.core().supervisor().stop_reason();
    eprintln!(
        "the clock alone: {mode:?} ({reason:?}) at t = {:.1} s",
        l.now().as_secs_f64()
    );
    assert_ne!(reason, Some(StopReason::NoProgress));
    assert_eq!(l.core().supervisor().progress_stats().held_cycles, 0);
}

#[test]
fn case1_from_rest_beside_the_route_joins_it_then_tracks_within_the_corridor() {
    // At rest 5 m to the left of the route's start, heading 90° off (north, away from it).
    let mut s = crate::scenario::Scenario::builtin("case1").expect("builtin");
    s.initial_offset = crate::model::Pose::new(0.0, 5.0, std::f64::consts::FRAC_PI_2);
    let m = crate::node::mission::Mission::new(s, None, crate::node::mission::StartMode::Rest)
        .expect("mission");
    let (l, mode) = until_the_end(m, &SafetyConfig::unattended(), &[]);
    assert_eq!(mode, Mode::Done);
    let sup = l.core().supervisor();
    assert_eq!(sup.stop_reason(), Some(StopReason::RouteComplete));
    let j = sup.join_report().expect("joined");
    assert!((j.offset_m - 5.0).abs() < 0.5, "{j:?}");
    assert!((j.heading_err_rad.to_degrees() - 90.0).abs() < 5.0, "{j:?}");
    let devs = l.lp.deviations();
    // The loop compares the mission's cycles (100): a longer joined route is cut there.
    assert!(
        devs.len() >= sup.reference().cycles().min(99),
        "every cycle compared: {}",
        devs.len()
    );
    let max = |d: &[crate::metrics::Deviation]| d.iter().map(|d| d.position_m).fold(0.0, f64::max);
    let (joining, after) = devs.split_at(j.joined_cycle.min(devs.len()));
    let held = sup.progress_stats().held_cycles;
    eprintln!(
        "join from rest 5 m beside, 90 deg off: join path {:.1} m, meets the route {:.1} m along it, route proper from cycle {} ({} cycles held); max deviation {:.3} m while joining, {:.3} m after",
        j.join_length_m,
        j.joined_at_route_m,
        j.joined_cycle + held as usize,
        held,
        max(joining),
        max(after)
    );
    assert!(max(after) <= 0.6, "after the join: {}", max(after));
    // From rest, sample 1 is v·T = 1 m ahead of the standing vehicle: that is the join's
    // largest deviation (the governor holds the rest while the vehicle accelerates).
    assert!(max(joining) <= 1.1, "while joining: {}", max(joining));
}
