//! The vehicle node on a manual clock: flying start, setpoint checks, drive watchdog, fault
//! injection and the status-driven deviation.
use super::*;
use crate::inputs::Track;
use crate::node::clock::{Clock, ManualClock};
use crate::scenario::Scenario;
use crate::wire::frame::{MotorSetpoint, SupervisorStatus};
use crate::wire::values::FaultBits;

fn sim(cfg: VehicleConfig) -> VehicleSim {
    let m = Mission::new(
        Scenario::builtin("case1").expect("builtin"),
        Some(Duration::from_millis(100)),
        StartMode::Flying,
    )
    .expect("mission");
    let launch = m.launch_setpoints(&Calibration::paper_2024(), true);
    VehicleSim::new(Codec::embedded().expect("codec"), m, launch, cfg).expect("sim")
}

fn setpoint(v: &VehicleSim, counter: u8, speed: f64, enable: bool) -> RawFrame {
    v.codec()
        .encode_setpoint(&MotorSetpoint {
            left_rad_s: speed,
            right_rad_s: speed,
            enable,
            counter,
        })
        .expect("encodes")
}

fn left_speeds(v: &VehicleSim, frames: &[RawFrame]) -> Vec<f64> {
    frames
        .iter()
        .filter_map(|f| match v.codec().decode(f, Duration::from_secs(100)) {
            Ok(Decoded::Sensor(SensorInput::Encoder {
                track: Track::Left,
                wheel_speed_rad_s,
                ..
            })) => Some(wheel_speed_rad_s),
            _ => None,
        })
        .collect()
}

fn run(v: &mut VehicleSim, clock: &ManualClock, span: Duration, out: &mut Vec<RawFrame>) {
    let end = clock.now() + span;
    while clock.now() < end {
        clock.advance(SUBSTEP);
        v.advance(clock.now(), out);
    }
}

#[test]
fn flying_start_waits_at_rest_then_launches_at_the_reference_speed() {
    let mut v = sim(VehicleConfig::default());
    let c = ManualClock::default();
    let mut out = Vec::new();
    run(&mut v, &c, Duration::from_secs(1), &mut out);
    let speeds = left_speeds(&v, &out);
    assert_eq!(speeds.len(), 51, "50 Hz encoder, 0..=1 s");
    assert!(speeds.iter().all(|s| *s == 0.0));
    let x0 = v.plant().state().pose.x_m;
    let disabled = setpoint(&v, 0, 2.0, false);
    v.on_frame(&disabled, c.now(), &mut out);
    assert_eq!(v.launched_at(), None, "a disabled setpoint does not launch");
    out.clear();
    let go = setpoint(&v, 1, 2.5, true);
    v.on_frame(&go, c.now(), &mut out);
    assert_eq!(v.launched_at(), Some(Duration::from_secs(1)));
    for k in 2..12u8 {
        run(&mut v, &c, Duration::from_millis(100), &mut out);
        let keep = setpoint(&v, k, 2.5, true);
        v.on_frame(&keep, c.now(), &mut out);
    }
    let speeds = left_speeds(&v, &out);
    assert!(
        speeds[0] > 2.0,
        "launched at the reference speed: {}",
        speeds[0]
    );
    let moved = v.plant().state().pose.x_m - x0;
    assert!((0.8..1.2).contains(&moved), "moved {moved} m in 1 s");
}

#[test]
fn repeated_setpoint_counters_are_rejected_and_silence_stops_the_drive() {
    let mut v = sim(VehicleConfig::default());
    let c = ManualClock::default();
    let mut out = Vec::new();
    let go = setpoint(&v, 3, 2.5, true);
    v.on_frame(&go, c.now(), &mut out);
    v.on_frame(&go, c.now(), &mut out);
    let st = v.stats();
    assert_eq!(
        (st.setpoints_accepted, st.setpoints_rejected_counter),
        (1, 1)
    );
    let mut bad = setpoint(&v, 4, 9.0, true);
    bad.data[5] ^= 1;
    v.on_frame(&bad, c.now(), &mut out);
    assert_eq!(v.codec().stats().bad_crc, 1);
    // 2.5 periods of 100 ms.
    run(&mut v, &c, Duration::from_millis(240), &mut out);
    assert_eq!(v.stats().setpoint_timeouts, 0);
    run(&mut v, &c, Duration::from_millis(2000), &mut out);
    assert_eq!(v.stats().setpoint_timeouts, 1);
    let w = v.plant().state().wheels.left_rad_s;
    assert!(w.abs() < 0.05, "drive stopped: {w}");
}

#[test]
fn encoder_frames_can_be_silenced_for_fault_tests() {
    let mut v = sim(VehicleConfig {
        silence_encoders_after: Some(Duration::from_millis(500)),
        ..VehicleConfig::default()
    });
    let c = ManualClock::default();
    let mut out = Vec::new();
    let go = setpoint(&v, 0, 2.5, true);
    v.on_frame(&go, c.now(), &mut out);
    out.clear();
    for k in 1..20u8 {
        run(&mut v, &c, Duration::from_millis(100), &mut out);
        v.on_frame(&setpoint(&v, k % 16, 2.5, true), c.now(), &mut out);
    }
    assert_eq!(left_speeds(&v, &out).len(), 24, "20..=480 ms at 50 Hz");
    assert!(v.stats().encoder_frames_suppressed > 50);
}

#[test]
fn deviation_comes_from_status_cycles_and_unwraps_the_16_bit_counter() {
    let mut v = sim(VehicleConfig::default());
    let c = ManualClock::default();
    let mut out = Vec::new();
    let status = |cycle: u16| SupervisorStatus {
        mode: StatusMode::Tracking,
        faults: FaultBits::NONE,
        lateral_deviation_m: 0.0,
        solve_time_us: 0,
        cycle,
    };
    let st = v.codec().encode_status(&status(1)).expect("encodes");
    v.on_frame(&st, c.now(), &mut out);
    assert!(v.deviations().is_empty(), "nothing before the launch");
    let go = setpoint(&v, 0, 2.5, true);
    v.on_frame(&go, c.now(), &mut out);
    for k in 1..=3u16 {
        run(&mut v, &c, Duration::from_millis(100), &mut out);
        v.on_frame(&setpoint(&v, k as u8, 2.5, true), c.now(), &mut out);
        let st = v.codec().encode_status(&status(k)).expect("encodes");
        v.on_frame(&st, c.now(), &mut out);
        v.on_frame(&st, c.now(), &mut out);
    }
    assert_eq!(v.deviations().len(), 3, "one per cycle");
    assert!(v.tracking().max_m < 0.1, "{:?}", v.tracking());
    assert_eq!(v.last_status(), Some(StatusMode::Tracking));
    assert_eq!(v.unwrap_cycle(65_535), 65_535);
    assert_eq!(v.unwrap_cycle(2), 65_538);
}

/// The drive's own e-stop: an EStop on the bus (even one whose MAC does not verify, even a
/// one-byte frame) stops the tracks at once while the supervisor still sends enabled
/// setpoints; a ClearEStop releases the drive's latch.
#[test]
fn the_drive_stops_on_any_estop_on_the_bus_and_a_clear_releases_it() {
    use crate::wire::frame::SurfaceCommand;
    use crate::wire::values::ModeRequest;
    let mut v = sim(VehicleConfig::default());
    let c = ManualClock::default();
    let mut out = Vec::new();
    let mut k = 0u8;
    let mut drive = |v: &mut VehicleSim, out: &mut Vec<RawFrame>, ticks: usize| {
        for _ in 0..ticks {
            let sp = setpoint(v, k, 2.5, true);
            k = (k + 1) % 16;
            v.on_frame(&sp, c.now(), out);
            run(v, &c, Duration::from_millis(100), out);
        }
    };
    drive(&mut v, &mut out, 5);
    assert!(left_speeds(&v, &out).last().is_some_and(|s| *s > 2.0));
    let forged = v
        .codec()
        .encode_command(&SurfaceCommand {
            mode_request: ModeRequest::None,
            estop: true,
            clear_estop: false,
            freshness_low: 7,
            mac: 0xdead_beef,
        })
        .expect("encodes");
    v.on_frame(&forged, c.now(), &mut out);
    assert!(v.estop_latched());
    let before = v.plant().state().wheels.left_rad_s;
    out.clear();
    drive(&mut v, &mut out, 1);
    let w = v.plant().state().wheels.left_rad_s;
    assert!(w < before - 0.1, "braking at once: {before} -> {w}");
    // the actuator ramps the tracks down at its rate limit
    drive(&mut v, &mut out, 30);
    let w = v.plant().state().wheels.left_rad_s;
    assert!(w.abs() < 0.05, "stopped despite enabled setpoints: {w}");
    let clear = v
        .codec()
        .encode_command(&SurfaceCommand {
            mode_request: ModeRequest::None,
            estop: false,
            clear_estop: true,
            freshness_low: 8,
            mac: 0,
        })
        .expect("encodes");
    v.on_frame(&clear, c.now(), &mut out);
    assert!(!v.estop_latched());
    out.clear();
    drive(&mut v, &mut out, 30);
    assert!(
        left_speeds(&v, &out).last().is_some_and(|s| *s > 2.0),
        "released"
    );
    // `cansend can0 010#10`: one byte with the EStop bit
    let short = RawFrame::new(0x010, &[0x10]).expect("frame");
    v.on_frame(&short, c.now(), &mut out);
    assert!(v.estop_latched());
    assert_eq!(v.stats().drive_estops, 2);
}
