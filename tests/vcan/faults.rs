//! The fault-injection matrix over kernel vcan (issue 9, docs/reliability.md): `vehicle-sim
//! --fault …`, `run --fault solver-fail@…`, and frames injected by the test (error frames, an
//! unknown-id flood). Each test asserts the documented reaction and its bound; the numbers are
//! printed for the table.

use crate::harness::*;
use crate::inject::*;
use crate::stall::{STALLED, Window, timed};
use benthic::wire::dbc::MessageKind;
use benthic::wire::frame::{Decoded, StatusMode};
use serde_json::Value;
use std::time::Duration;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/");
const PERIOD_S: f64 = 0.1;

/// `run` and `vehicle-sim` on `iface` with a scenario of tests/data, `k`× real time.
fn pair(
    iface: &str,
    scenario: &str,
    k: &str,
    safety: &str,
    run_extra: &[&str],
    vehicle_extra: &[&str],
) -> (Proc, Proc) {
    let scenario = format!("{DATA}{scenario}");
    let common = |cmd: &str| {
        args(&[
            cmd,
            "--iface",
            iface,
            "--scenario",
            &scenario,
            "--time-scale",
            k,
            "--max-duration-s",
            "200",
        ])
    };
    let mut v = common("vehicle-sim");
    v.extend(args(vehicle_extra));
    let vehicle = Proc::spawn_logging("vehicle-sim", &v, "error");
    std::thread::sleep(Duration::from_millis(200));
    let mut r = common("run");
    r.extend(args(&["--auto-start", "--safety", safety]));
    r.extend(args(run_extra));
    let run = Proc::spawn_logging("run", &r, "error");
    (run, vehicle)
}

fn stop(run: Proc, vehicle: Proc) -> (Value, Value) {
    run.signal("-TERM");
    vehicle.signal("-TERM");
    (
        run.json(Duration::from_secs(15)),
        vehicle.json(Duration::from_secs(15)),
    )
}

fn relaxed(tag: &str, extra: &str) -> String {
    safety_file(
        tag,
        &format!("start = \"auto\"\nencoder_timeout_s = 1.0\nins_timeout_s = 1.0\n{extra}"),
    )
}

fn zero_setpoint(s: &Seen) -> bool {
    setpoint_of(&s.frame).is_some_and(|sp| is_zero(&sp))
}

fn status_is(s: &Seen, m: StatusMode) -> bool {
    status_mode_of(&s.frame) == Some(m)
}

#[test]
fn ins_attitude_silence_zeroes_setpoints_within_two_periods() {
    timed(
        "ins_attitude_silence_zeroes_setpoints_within_two_periods",
        Duration::from_millis(40),
        || {
            let _vcan = Vcan::new("bvcan10");
            let sniff = Sniffer::start("bvcan10");
            // Default sensor timeouts (0.2 s): they are what this test is about.
            let safety = safety_file("ins", "start = \"auto\"\n");
            let (run, vehicle) = pair(
                "bvcan10",
                "case1-10hz.toml",
                "1",
                &safety,
                &[],
                &["--fault", "ins-silence@3"],
            );
            let start = sniff.wait_for("tracking", 0, Duration::from_secs(20), tracking);
            let zero = sniff.wait_for(
                "zero setpoint",
                start,
                Duration::from_secs(20),
                zero_setpoint,
            );
            std::thread::sleep(Duration::from_millis(300));
            let (r, _) = stop(run, vehicle);
            let frames = sniff.frames();
            let att = id_of(MessageKind::InsAttitude);
            let last = frames[..zero]
                .iter()
                .rev()
                .find(|s| s.frame.id == att)
                .expect("attitude frames before the stop");
            let after_timeout = wall(last.at, frames[zero].at).as_secs_f64() - 0.2;
            eprintln!(
                "INS silence over vcan: zero setpoint {:.3} s = {:.2} periods after the 0.2 s timeout",
                after_timeout,
                after_timeout / PERIOD_S
            );
            assert!(after_timeout <= 2.0 * PERIOD_S + 0.05, "{after_timeout} s");
            assert!(
                frames[zero..]
                    .iter()
                    .filter_map(|s| setpoint_of(&s.frame))
                    .all(|sp| is_zero(&sp))
            );
            assert_eq!(r["final_mode"], "fault");
            assert_eq!(r["stop_reason"], "ins_timeout");
        },
    );
}

#[test]
fn position_fix_outage_dead_reckons_for_the_limit_then_ramp_stops() {
    timed(
        "position_fix_outage_dead_reckons_for_the_limit_then_ramp_stops",
        Duration::from_millis(50),
        || {
            let _vcan = Vcan::new("bvcan11");
            let sniff = Sniffer::start("bvcan11");
            // Dead reckoning 3 s (30 s on the vehicle): a lost 1 Hz fix (a 2 s gap) is bridged, a
            // lasting outage stops.
            let safety = relaxed("fix", "dead_reckoning_s = 3.0\n");
            let (run, vehicle) = pair(
                "bvcan11",
                "case1-10hz.toml",
                "1",
                &safety,
                &[],
                &["--fault", "fix-outage@3+0.5", "--fault", "fix-outage@8"],
            );
            let start = sniff.wait_for("tracking", 0, Duration::from_secs(20), tracking);
            let stopping = sniff.wait_for("Stopping", start, Duration::from_secs(30), |s| {
                status_is(s, StatusMode::Stopping)
            });
            let fault = sniff.wait_for("Fault", stopping, Duration::from_secs(30), |s| {
                status_is(s, StatusMode::Fault)
            });
            let (r, v) = stop(run, vehicle);
            let frames = sniff.frames();
            let pos = id_of(MessageKind::InsPosition);
            let fix_times: Vec<_> = frames[..stopping]
                .iter()
                .filter(|s| s.frame.id == pos)
                .map(|s| s.at)
                .collect();
            let longest_gap_before = fix_times
                .windows(2)
                .map(|w| wall(w[0], w[1]).as_secs_f64())
                .fold(0.0, f64::max);
            let last_fix = *fix_times.last().expect("fixes");
            let reckoned = wall(last_fix, frames[stopping].at).as_secs_f64();
            let ramp = wall(frames[stopping].at, frames[fault].at).as_secs_f64();
            eprintln!(
                "fix outage over vcan: one lost fix bridged (longest fix gap while tracking {longest_gap_before:.2} s); lasting outage: dead reckoning {reckoned:.2} s (limit 3 s), then ramp stop {ramp:.2} s to Fault; vehicle suppressed {} fixes",
                v["vehicle"]["fault_frames_suppressed"]
            );
            assert!(
                longest_gap_before >= 1.5,
                "the short outage happened while tracking"
            );
            assert!(
                (3.0..=3.0 + 2.0 * PERIOD_S + 0.1).contains(&reckoned),
                "{reckoned} s"
            );
            assert_eq!(r["stop_reason"], "position_lost");
            assert_eq!(r["final_mode"], "fault");
        },
    );
}

#[test]
fn usbl_outliers_are_rejected_and_counted_and_late_fixes_are_used() {
    timed(
        "usbl_outliers_are_rejected_and_counted_and_late_fixes_are_used",
        Duration::from_millis(200),
        || {
            let _vcan = Vcan::new("bvcan12");
            let safety = relaxed("usbl", "");
            let (run, vehicle) = pair(
                "bvcan12",
                "case1-10hz-usbl.toml",
                "2",
                &safety,
                &[],
                &[
                    "--fault",
                    "usbl-jump@0+30=10",
                    "--fault",
                    "fix-delay@30=1.5",
                ],
            );
            // 60 s of clock at x2.
            std::thread::sleep(Duration::from_secs(31));
            let (r, v) = stop(run, vehicle);
            // The encoder time-out (1 s of clock) at x2 in wall ms.
            let held = HeldBack::judge(&v, Some(&r), 500.0);
            let (jumped, delayed) = (
                v["vehicle"]["fault_usbl_jumped"].as_u64().expect("n"),
                v["vehicle"]["fault_fixes_delayed"].as_u64().expect("n"),
            );
            let i = &r["inputs"];
            eprintln!(
                "USBL over vcan (x2): {jumped} fixes jumped 10 m, {} rejected as outliers; {delayed} fixes sent 1.5 s late (4.5-8.5 s old on arrival), too old {}; true deviation max {:.3} m; final {} ({}); vehicle wake-ups {}",
                i["rejected_outlier"],
                i["rejected_too_old"],
                v["tracking"]["max_m"].as_f64().unwrap_or(f64::NAN),
                r["final_mode"],
                r["stop_reason"],
                v["wake"]
            );
            held.check(|| {
            assert!(jumped >= 3 && delayed >= 3, "{v}");
            // Per channel: the USBL's own gate rejected exactly the jumped fixes (the total in
            // `inputs` also counts heading samples the heading gate rejected).
            let usbl = &r["estimator"]["usbl"];
            eprintln!(
                "USBL channel: accepted {} rejected {} delayed {} too old {}; all channels rejected {}",
                usbl["accepted"],
                usbl["rejected_outliers"],
                usbl["delayed"],
                usbl["too_old"],
                i["rejected_outlier"]
            );
            assert_eq!(
                usbl["rejected_outliers"].as_u64(),
                Some(jumped),
                "every jump rejected, no genuine fix: {usbl}"
            );
            // Every USBL fix is late (3-7 s of acoustic latency, +1.5 s injected from 30 s):
            // all the accepted ones were applied in the past. The last fix the vehicle delayed
            // can still be in flight when the test stops both processes.
            assert!(
                usbl["delayed"] == usbl["accepted"]
                    && usbl["delayed"].as_u64() >= Some(delayed.saturating_sub(1)),
                "the late fixes were applied in the past: {usbl}"
            );
            assert_eq!(i["rejected_too_old"], 0, "late fixes used");
            assert_eq!(r["final_mode"], "tracking", "stop reason {}", r["stop_reason"]);
            assert!(v["tracking"]["max_m"].as_f64().expect("max") <= 0.6);
            });
        },
    );
}

#[test]
fn unknown_id_flood_at_10k_frames_per_second_misses_no_deadline_and_grows_no_memory() {
    timed(
        "unknown_id_flood_at_10k_frames_per_second_misses_no_deadline_and_grows_no_memory",
        Duration::from_millis(50),
        || {
            let _vcan = Vcan::new("bvcan13");
            let sniff = Sniffer::start("bvcan13");
            let safety = relaxed("flood", "");
            let machine = Window::start();
            let (run, vehicle) = pair("bvcan13", "case1-10hz.toml", "1", &safety, &[], &[]);
            sniff.wait_for("tracking", 0, Duration::from_secs(20), tracking);
            drop(sniff);
            std::thread::sleep(Duration::from_secs(2));
            let rss0 = rss_kib(run.pid());
            let flood = Flood::start("bvcan13", 0x7AB, 10_000);
            std::thread::sleep(Duration::from_secs(10));
            let (sent, refused) = flood.finish();
            std::thread::sleep(Duration::from_millis(500));
            let rss1 = rss_kib(run.pid());
            let (r, _) = stop(run, vehicle);
            let d = &r["deadline"];
            let ticks = r["ticks"].as_u64().expect("ticks");
            let (over, missed) = (
                d["overruns"].as_u64().expect("n"),
                d["missed_ticks"].as_u64().expect("n"),
            );
            let unknown = r["core"]["unknown_id"].as_u64().expect("n");
            eprintln!(
                "flood over vcan: {sent} unknown-id frames in 10 s ({refused} refused by the sender's socket), {unknown} reached run; {ticks} ticks, overruns {over}, missed {missed}; VmRSS {rss0} -> {rss1} KiB; tick->setpoint p99 {:.0} us",
                r["latency"]["tick_to_setpoint"]["p99_us"]
                    .as_f64()
                    .unwrap_or(f64::NAN)
            );
            // The sender runs at SCHED_IDLE (it takes only what the guest's CPU leaves): a
            // shortfall is the host's lack of CPU, not benthic's, and the flood did not test
            // what it claims. Measured again, not passed.
            assert!(
                sent >= 90_000,
                "{STALLED}: the flood sender reached {sent} frames in 10 s (9 000 a second \
                 needed); the guest's CPU left it too little"
            );
            // The run's socket has a CAN_RAW_FILTER on the contract's ids: the kernel drops the flood.
            assert_eq!(unknown, 0, "no flood frame reached the run");
            // None but those the machine's own stalls explain (10 Hz, real time).
            let deadline = Duration::from_secs_f64(d["deadline_us"].as_f64().expect("us") / 1e6);
            let (stall_missed, stall_late) =
                machine.explained(Duration::from_millis(100), deadline);
            assert!(
                missed <= stall_missed,
                "{missed} missed ticks, {stall_missed} explained by machine stalls ({})",
                machine.summary()
            );
            assert!(
                over * 100 <= ticks + 100 * stall_late,
                "overruns {over} of {ticks} ticks (bound 1 %, plus {stall_late} the machine's stalls explain)"
            );
            assert!(
                rss1 <= rss0 + 2048,
                "RSS {rss0} -> {rss1} KiB (bound +2 MiB)"
            );
            assert_eq!(r["final_mode"], "tracking");
        },
    );
}

#[test]
fn error_frames_and_bus_off_are_counted_and_the_loop_keeps_running() {
    timed(
        "error_frames_and_bus_off_are_counted_and_the_loop_keeps_running",
        Duration::from_millis(200),
        || {
            let _vcan = Vcan::new("bvcan14");
            let sniff = Sniffer::start("bvcan14");
            let safety = relaxed("err", "");
            let (run, vehicle) = pair("bvcan14", "case1-10hz.toml", "1", &safety, &[], &[]);
            let start = sniff.wait_for("tracking", 0, Duration::from_secs(20), tracking);
            // linux/can/error.h: 5 protocol (bus) errors, error passive, bus-off, restarted.
            const PROT: u32 = 0x008;
            const BUS_ERROR: u32 = 0x080;
            const CRTL: u32 = 0x004;
            const BUS_OFF: u32 = 0x040;
            const RESTARTED: u32 = 0x100;
            for _ in 0..5 {
                error_frame("bvcan14", PROT | BUS_ERROR, [0, 0, 0x08, 0, 0, 0, 0, 0]);
            }
            error_frame("bvcan14", CRTL, [0, 0x20, 0, 0, 0, 0, 0, 0]);
            error_frame("bvcan14", BUS_OFF, [0; 8]);
            std::thread::sleep(Duration::from_millis(600));
            let during = sniff.len();
            error_frame("bvcan14", RESTARTED, [0; 8]);
            std::thread::sleep(Duration::from_millis(500));
            let frames = sniff.frames();
            let sent_during = frames[start..during].iter().filter(|s| tracking(s)).count();
            let (r, _) = stop(run, vehicle);
            let l = &r["link"];
            eprintln!(
                "error frames over vcan: run counted {} error frames, {} bus-off, {} restarts; {sent_during} tracking setpoints meanwhile",
                l["error_frames"], l["bus_off_events"], l["restarts"]
            );
            assert_eq!(l["error_frames"], 8, "{l}");
            assert_eq!(l["bus_off_events"], 1);
            assert_eq!(l["restarts"], 1);
            assert!(
                sent_during >= 4,
                "the loop kept sending while bus-off was reported"
            );
            assert_eq!(r["final_mode"], "tracking");
        },
    );
}

#[test]
fn setpoints_not_acknowledged_by_the_drive_fast_stop_within_the_ack_timeout() {
    timed(
        "setpoints_not_acknowledged_by_the_drive_fast_stop_within_the_ack_timeout",
        Duration::from_millis(80),
        || {
            let _vcan = Vcan::new("bvcan15");
            let sniff = Sniffer::start("bvcan15");
            let safety = relaxed("ack", "");
            let (run, vehicle) = pair(
                "bvcan15",
                "case1-10hz.toml",
                "1",
                &safety,
                &[],
                &["--fault", "drive-stall@3"],
            );
            let start = sniff.wait_for("tracking", 0, Duration::from_secs(20), tracking);
            let zero = sniff.wait_for(
                "zero setpoint",
                start,
                Duration::from_secs(20),
                zero_setpoint,
            );
            std::thread::sleep(Duration::from_millis(300));
            let (r, _) = stop(run, vehicle);
            let frames = sniff.frames();
            let left = id_of(MessageKind::TrackEncoderLeft);
            // The left-encoder frame from which the wheels stayed more than the 2 rad/s
            // tolerance off the setpoint in force until the stop.
            let mut commanded = None;
            let mut diverged = None;
            // Up to the tick that tripped (its status leaves Tracking): after it the fast stop
            // lowers the setpoints towards the stalled wheels.
            let trip = frames[start..zero]
                .iter()
                .position(|s| status_mode_of(&s.frame).is_some_and(|m| m != StatusMode::Tracking))
                .map_or(zero, |i| start + i);
            for (i, s) in frames[start..trip].iter().enumerate() {
                match codec().decode(&s.frame, Duration::ZERO) {
                    Ok(Decoded::Setpoint(sp)) => commanded = Some(sp.left_rad_s),
                    Ok(Decoded::Sensor(benthic::inputs::SensorInput::Encoder {
                        wheel_speed_rad_s,
                        ..
                    })) if s.frame.id == left => {
                        // The start of the divergence that lasted to the stop: as the watchdog
                        // does, a frame back within the tolerance restarts it (the wheels lag
                        // the first setpoints after a slow start by more than 2 rad/s for a
                        // moment, and that is not the stall).
                        if commanded.is_some_and(|c| (c - wheel_speed_rad_s).abs() > 2.0) {
                            diverged.get_or_insert(start + i);
                        } else {
                            diverged = None;
                        }
                    }
                    _ => {}
                }
            }
            let diverged = diverged.unwrap_or_else(|| {
                panic!(
                    "no lasting divergence of the wheels before the stop: run ended {} ({}), mode ticks {}, inputs {}",
                    r["final_mode"], r["stop_reason"], r["mode_ticks"], r["inputs"]
                )
            });
            let reaction = wall(frames[diverged].at, frames[zero].at).as_secs_f64();
            eprintln!(
                "drive stall over vcan: zero setpoint {reaction:.3} s after the wheels left the 2 rad/s tolerance ({:.2} periods after the 1 s ack timeout)",
                (reaction - 1.0) / PERIOD_S
            );
            // The watchdog compares the previous tick's setpoint with the newest encoder frame (up to
            // a period behind the bus), then the fast stop takes ≤ 2 periods.
            assert!(reaction <= 1.0 + 3.0 * PERIOD_S + 0.1, "{reaction} s");
            assert_eq!(r["stop_reason"], "drive_unresponsive");
            assert_eq!(r["final_mode"], "fault");
            assert_eq!(r["inputs"]["drive_unresponsive"], 1);
        },
    );
}

#[test]
fn forced_solver_failures_bridge_three_cycles_then_ramp_stop_to_a_fault() {
    timed(
        "forced_solver_failures_bridge_three_cycles_then_ramp_stop_to_a_fault",
        Duration::from_millis(80),
        || {
            let _vcan = Vcan::new("bvcan16");
            let sniff = Sniffer::start("bvcan16");
            let safety = relaxed("solver", "");
            // Cycles 30-31 fail (bridged); from cycle 60 every cycle fails.
            let (run, vehicle) = pair(
                "bvcan16",
                "case1-10hz.toml",
                "1",
                &safety,
                &["--fault", "solver-fail@3+0.2", "--fault", "solver-fail@6"],
                &[],
            );
            let start = sniff.wait_for("tracking", 0, Duration::from_secs(20), tracking);
            let stopping = sniff.wait_for("Stopping", start, Duration::from_secs(30), |s| {
                status_is(s, StatusMode::Stopping)
            });
            let fault = sniff.wait_for("Fault", stopping, Duration::from_secs(30), |s| {
                status_is(s, StatusMode::Fault)
            });
            let (r, _) = stop(run, vehicle);
            let frames = sniff.frames();
            let cycle = |s: &Seen| match codec().decode(&s.frame, Duration::ZERO) {
                Ok(Decoded::Status(st)) => Some(st.cycle),
                _ => None,
            };
            let stop_cycle = cycle(&frames[stopping]).expect("status");
            let ramp = wall(frames[stopping].at, frames[fault].at).as_secs_f64();
            let i = &r["inputs"];
            eprintln!(
                "forced solver failure over vcan: fallbacks {} exhausted {}; Stopping at cycle {stop_cycle} (failures from 60), ramp stop {ramp:.2} s to Fault",
                i["solver_fallbacks"], i["solver_exhausted"]
            );
            assert_eq!(i["solver_fallbacks"], 2 + 3);
            assert_eq!(i["solver_exhausted"], 1);
            assert_eq!(stop_cycle, 60 + 3, "3 bridged cycles, stop at the 4th");
            assert!(
                frames[fault..]
                    .iter()
                    .filter_map(|s| setpoint_of(&s.frame))
                    .all(|sp| is_zero(&sp))
            );
            assert_eq!(r["stop_reason"], "solver_exhausted");
            assert_eq!(r["final_mode"], "fault");
        },
    );
}

#[test]
fn forced_solver_budget_exhaustion_takes_the_failure_path_to_a_ramp_stop() {
    timed(
        "forced_solver_budget_exhaustion_takes_the_failure_path_to_a_ramp_stop",
        Duration::from_millis(200),
        || {
            let _vcan = Vcan::new("bvcan17");
            let sniff = Sniffer::start("bvcan17");
            let safety = relaxed("budget", "");
            // Clarabel with one iteration: MaxIterations on every cycle, from the first.
            let (run, vehicle) = pair(
                "bvcan17",
                "case1-10hz-max-iter.toml",
                "1",
                &safety,
                &[],
                &[],
            );
            let stopping = sniff.wait_for("Stopping", 0, Duration::from_secs(20), |s| {
                status_is(s, StatusMode::Stopping)
            });
            let fault = sniff.wait_for("Fault", stopping, Duration::from_secs(30), |s| {
                status_is(s, StatusMode::Fault)
            });
            let (r, _) = stop(run, vehicle);
            let frames = sniff.frames();
            let tracked = frames[..stopping]
                .iter()
                .filter(|s| status_is(s, StatusMode::Tracking))
                .count();
            let ramp = wall(frames[stopping].at, frames[fault].at).as_secs_f64();
            eprintln!(
                "forced solver budget exhaustion over vcan: {tracked} Tracking status(es) before Stopping, ramp {ramp:.2} s to Fault; exhausted {}",
                r["inputs"]["solver_exhausted"]
            );
            assert_eq!(
                tracked, 0,
                "no plan to bridge with: stop at the first cycle"
            );
            assert!(r["inputs"]["solver_exhausted"].as_u64() >= Some(1));
            assert_eq!(r["stop_reason"], "solver_exhausted");
            assert_eq!(r["final_mode"], "fault");
        },
    );
}
