//! Tests on real kernel CAN (vcan): the socket layer, and `benthic run` + `benthic vehicle-sim`
//! as two processes on one vcan interface. Run through `scripts/vcan/test.sh`, natively where the
//! host can create vcan interfaces and inside a User-Mode-Linux guest otherwise.
//!
//! Every test creates its own interface (bvcan0, bvcan1, ...: prefixed, so a host's own vcan0
//! is never touched) and deletes it at the end. A test
//! that cannot create its interface FAILS: these tests never skip (the harness decides where
//! they run; `BENTHIC_SKIP_VCAN=1` skips the whole step there, not here).
//!
//! Times: the sniffer stamps frames with the kernel's receive time (wall clock); with
//! `--time-scale K` a wall interval × K is the interval on the processes' clocks. Timing numbers
//! are printed (`--nocapture` shows them); the assertions bound reactions in control periods,
//! with slack for scheduling under emulation, never latencies.

mod auth;
mod codec;
mod faults;
mod harness;
mod inject;
#[path = "../common/python.rs"]
mod python_env;
mod realtime;
mod replay;
mod restart;
mod service;
mod soak;
mod stall;

use benthic::runtime::link::{Link, LinkConfig, LinkEvent};
use benthic::runtime::socket::{BusEvent, CanBus, SocketCanBus, SocketCanOpener, is_link_down};
use benthic::wire::dbc::MessageKind;
use benthic::wire::frame::{RawFrame, StatusMode};
use benthic::wire::values::ModeRequest;
use harness::*;
use serde_json::Value;
use stall::timed;
use std::time::{Duration, Instant, SystemTime};

// ---------------------------------------------------------------------------------------------
// Socket layer

#[test]
fn socket_layer_round_trip_timestamps_and_link_recovery() {
    let vcan = Vcan::new("bvcan0");
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(async {
        let a = SocketCanBus::open("bvcan0").expect("open a");
        let b = SocketCanBus::open("bvcan0").expect("open b");
        assert!(b.has_kernel_timestamps());
        let f = RawFrame::new(0x100, &[1, 2, 3, 4, 5, 6]).expect("valid");
        let before = SystemTime::now();
        a.try_send(&f).expect("sent");
        match tokio::time::timeout(Duration::from_secs(2), b.recv()).await {
            Ok(Ok(BusEvent::Frame { frame, kernel_time })) => {
                assert_eq!(frame, f);
                let ts = kernel_time.expect("kernel timestamp");
                let lag = wall(before, ts);
                assert!(lag < Duration::from_secs(1), "stamp {lag:?} after the send");
            }
            other => panic!("{other:?}"),
        }
        // Down: the bound socket reports ENETDOWN, a new one cannot be opened.
        vcan.set_up(false);
        match tokio::time::timeout(Duration::from_secs(2), b.recv()).await {
            Ok(Err(e)) => assert!(is_link_down(&e), "{e}"),
            other => panic!("expected ENETDOWN, got {other:?}"),
        }
        let e = SocketCanBus::open("bvcan0").expect_err("down");
        assert!(is_link_down(&e), "{e}");
        assert!(is_link_down(
            &SocketCanBus::open("bvcan99").expect_err("missing")
        ));
        // A Link re-opens by itself once the interface is back.
        let mut link = Link::new(
            SocketCanOpener {
                iface: "bvcan0".into(),
                ids: Vec::new(),
            },
            LinkConfig::default(),
        );
        assert!(!link.try_open());
        let up_after = tokio::time::sleep(Duration::from_millis(300));
        tokio::pin!(up_after);
        let t0 = Instant::now();
        let ev = tokio::select! {
            ev = link.next() => ev,
            () = &mut up_after => {
                vcan.set_up(true);
                tokio::time::timeout(Duration::from_secs(3), link.next()).await.expect("re-opened")
            }
        };
        assert_eq!(ev, LinkEvent::Up, "after {:?}", t0.elapsed());
        assert!(link.stats().open_failures >= 1);
        let g = RawFrame::new(0x7AB, &[9]).expect("valid");
        a.try_send(&g).ok();
        let a2 = SocketCanBus::open("bvcan0").expect("open again");
        a2.try_send(&g).expect("sent");
        match tokio::time::timeout(Duration::from_secs(2), link.next()).await {
            Ok(LinkEvent::Frame { frame, .. }) => assert_eq!(frame, g),
            other => panic!("{other:?}"),
        }
        let _ = a;
    });
}

// ---------------------------------------------------------------------------------------------
// Closed loop and latency

#[test]
fn closed_loop_case1_over_vcan_stays_in_the_corridor() {
    timed(
        "closed_loop_case1_over_vcan_stays_in_the_corridor",
        Duration::from_millis(200),
        || {
            let _vcan = Vcan::new("bvcan1");
            let k = "2";
            let vehicle = Proc::spawn(
                "vehicle-sim",
                &args(&[
                    "vehicle-sim",
                    "--iface",
                    "bvcan1",
                    "--time-scale",
                    k,
                    "--exit-on-done",
                    "--max-duration-s",
                    "300",
                ]),
            );
            std::thread::sleep(Duration::from_millis(200));
            let safety = relaxed_safety();
            let run = Proc::spawn(
                "run",
                &args(&[
                    "run",
                    "--iface",
                    "bvcan1",
                    "--time-scale",
                    k,
                    "--auto-start",
                    "--exit-on-done",
                    // The mission takes ~115 s of clock: a run that faults instead still ends
                    // (at 100 s of wall), so its summary says why.
                    "--max-duration-s",
                    "200",
                    "--safety",
                    &safety,
                ]),
            );
            let r = run.json(Duration::from_secs(120));
            let v = vehicle.json(Duration::from_secs(30));
            let t = &v["tracking"];
            eprintln!(
                "closed loop Case 1 over vcan (x{k}): true deviation max {:.3} m, rms {:.3} m, lat max {:.3} m over {} cycles; supervisor step p50 {:.0} us p99 {:.0} us; overruns {}; vehicle wake-ups late {}",
                t["max_m"].as_f64().unwrap_or(f64::NAN),
                t["rms_m"].as_f64().unwrap_or(f64::NAN),
                t["lat_max_m"].as_f64().unwrap_or(f64::NAN),
                v["cycles_compared"],
                r["latency"]["step"]["p50_us"].as_f64().unwrap_or(f64::NAN),
                r["latency"]["step"]["p99_us"].as_f64().unwrap_or(f64::NAN),
                r["deadline"]["overruns"],
                v["wake"],
            );
            assert_eq!(r["final_mode"], "done", "{r}");
            assert_eq!(r["stop_reason"], "route_complete");
            assert_eq!(v["cycles_compared"], 100, "{v}");
            assert_eq!(v["final_status_mode"], "Done");
            // Measured over 10 runs (idle and loaded): max 0.428–0.465 m, RMS 0.286–0.293 m;
            // the bounds leave room for timing jitter, not for a controller that got worse.
            let max = t["max_m"].as_f64().expect("max_m");
            assert!(max <= 0.55, "max deviation {max} m > 0.55 m: {v}");
            let rms = t["rms_m"].as_f64().expect("rms_m");
            assert!(rms <= 0.33, "RMS deviation {rms} m > 0.33 m: {v}");
            assert_eq!(r["core"]["rejected"], 0, "{r}");
            assert_eq!(r["inputs"]["solver_exhausted"], 0);
        },
    );
}

#[test]
fn latency_encoder_to_setpoint_over_1000_ticks() {
    timed(
        "latency_encoder_to_setpoint_over_1000_ticks",
        Duration::from_millis(500),
        || {
            let _vcan = Vcan::new("bvcan2");
            // Latency is a wall-time figure, and at x2 (a 50 ms wall period; the solver's wall
            // budget halves with it, its p99 in the guest is ~5 ms) the 1000 ticks take 50 s
            // instead of 100 s of the suite. The run is at real-time priority as on the vehicle
            // (harness.rs), so a tick waits for no other process in the guest.
            let k = "2";
            let safety = relaxed_safety();
            let machine = stall::Window::start();
            let (run, vehicle) = loop_10hz("bvcan2", k, Some(&safety), &["--exit-on-done"]);
            // The run is told to stop by its vehicle's end: signal it once the vehicle saw Done.
            let v = vehicle.json(Duration::from_secs(90));
            run.signal("-TERM");
            let r = run.json(Duration::from_secs(10));
            let l = &r["latency"];
            let p = |x: &Value| {
                format!(
                    "p50 {:.0} us p99 {:.0} us max {:.0} us (n {})",
                    x["p50_us"].as_f64().unwrap_or(f64::NAN),
                    x["p99_us"].as_f64().unwrap_or(f64::NAN),
                    x["max_us"].as_f64().unwrap_or(f64::NAN),
                    x["n"]
                )
            };
            eprintln!(
                "latency over vcan, 10 Hz x{k} (wall time): encoder frame arrival -> setpoint of the tick that used it: {}; tick due -> setpoint: {}; step: {}; overruns {} missed {}; 10 Hz deviation max {:.3} m; worst tick {}",
                p(&l["encoder_to_setpoint"]),
                p(&l["tick_to_setpoint"]),
                p(&l["step"]),
                r["deadline"]["overruns"],
                r["deadline"]["missed_ticks"],
                v["tracking"]["max_m"].as_f64().unwrap_or(f64::NAN),
                r["worst_tick"],
            );
            // Every tick measured but those a machine stall skipped (each counted as missed).
            let n = l["encoder_to_setpoint"]["n"].as_u64().expect("n");
            let missed = r["deadline"]["missed_ticks"].as_u64().expect("missed");
            assert!(n + missed >= 1000, "{n} ticks measured, {missed} missed");
            let (explained, _) =
                machine.explained(Duration::from_millis(50), Duration::from_millis(50));
            assert!(
                missed <= explained,
                "{missed} missed ticks, {explained} explained by machine stalls ({})",
                machine.summary()
            );
            assert_eq!(v["final_status_mode"], "Done");
        },
    );
}

// ---------------------------------------------------------------------------------------------
// Faults

#[test]
fn encoder_silence_zeroes_setpoints_within_two_periods() {
    timed(
        "encoder_silence_zeroes_setpoints_within_two_periods",
        Duration::from_millis(40),
        || {
            let _vcan = Vcan::new("bvcan3");
            let sniff = Sniffer::start("bvcan3");
            let k = 1.0;
            // Default safety: the encoder timeout is what this test is about.
            let (run, vehicle) =
                loop_10hz("bvcan3", "1", None, &["--silence-encoders-after-s", "3"]);
            let enc = [
                id_of(MessageKind::TrackEncoderLeft),
                id_of(MessageKind::TrackEncoderRight),
            ];
            let start = sniff.wait_for("tracking", 0, Duration::from_secs(20), tracking);
            // The encoders stop: wait for the stop, then a little longer.
            let zero = sniff.wait_for(
                "zero setpoint after the encoder silence",
                start,
                Duration::from_secs(20),
                |s| setpoint_of(&s.frame).is_some_and(|sp| is_zero(&sp)),
            );
            std::thread::sleep(Duration::from_millis(300));
            run.signal("-TERM");
            vehicle.signal("-TERM");
            let r = run.json(Duration::from_secs(10));
            let _ = vehicle.json(Duration::from_secs(10));
            let frames = sniff.frames();
            let last_enc = frames[..zero]
                .iter()
                .rev()
                .find(|s| enc.contains(&s.frame.id))
                .expect("encoder frames before the stop");
            let zero_at = frames[zero].at;
            let silence_s = wall(last_enc.at, zero_at).as_secs_f64() * k;
            let timeout_s = 0.2;
            let period_s = 0.1;
            eprintln!(
                "encoder silence over vcan: last encoder frame -> first zero setpoint {:.3} s (clock), i.e. {:.3} s = {:.2} periods after the {timeout_s} s timeout",
                silence_s,
                silence_s - timeout_s,
                (silence_s - timeout_s) / period_s
            );
            assert!(
                silence_s - timeout_s <= 2.0 * period_s + 0.05,
                "zero setpoints {silence_s} s after the last encoder frame"
            );
            // No enabled setpoint after the zero one: a fault, latched.
            assert!(
                frames[zero..]
                    .iter()
                    .filter_map(|s| setpoint_of(&s.frame))
                    .all(|sp| is_zero(&sp))
            );
            assert_eq!(r["final_mode"], "fault");
            assert_eq!(r["stop_reason"], "encoder_timeout");
        },
    );
}

#[test]
fn interface_down_and_up_the_runtime_recovers_and_resumes() {
    timed(
        "interface_down_and_up_the_runtime_recovers_and_resumes",
        Duration::from_millis(100),
        || {
            let vcan = Vcan::new("bvcan5");
            let sniff = Sniffer::start("bvcan5");
            let safety = relaxed_safety();
            let (run, vehicle) = loop_10hz("bvcan5", "1", Some(&safety), &[]);
            let start = sniff.wait_for("tracking", 0, Duration::from_secs(20), tracking);
            std::thread::sleep(Duration::from_millis(300));
            vcan.set_up(false);
            let down_at = SystemTime::now();
            // 1.5 s: longer than the relaxed 1 s encoder timeout.
            std::thread::sleep(Duration::from_millis(1500));
            vcan.set_up(true);
            let up_at = SystemTime::now();
            let before = sniff.len();
            // Setpoints on the bus again (the run re-opened its socket) ...
            let back = sniff.wait_for(
                "setpoints after the interface came up",
                before,
                Duration::from_secs(5),
                |s| setpoint_of(&s.frame).is_some(),
            );
            let back_at = sniff.frames()[back].at;
            eprintln!(
                "interface down {:?}, then setpoints back {:?} after `ip link set up`",
                wall(down_at, up_at),
                wall(up_at, back_at)
            );
            // Both processes re-open with a back-off doubling from 20 ms to at most 500 ms
            // (runtime::link::LinkConfig): the setpoints are back within one back-off step and one
            // period of `up`.
            let resume = wall(up_at, back_at);
            assert!(
                resume <= Duration::from_millis(500 + 100 + 100),
                "setpoints back {resume:?} after `up` (bound: 500 ms back-off + a period + 100 ms)"
            );
            // ... the encoder loss during the outage stopped it (fault); reset and resume.
            let surface = Surface::open("bvcan5");
            sniff.wait_for(
                "Fault status after the outage",
                back,
                Duration::from_secs(5),
                |s| status_mode_of(&s.frame) == Some(StatusMode::Fault),
            );
            // The two processes re-open on their own back-off schedules: the vehicle's sensors
            // can return hundreds of ms after the supervisor's setpoints. A Track request while
            // the encoders are still silent is refused (no pose to track with, as documented),
            // so the surface waits for the sensors, as an operator would.
            let enc = id_of(MessageKind::TrackEncoderLeft);
            let sensors = sniff.wait_for(
                "encoder frames after the outage",
                back,
                Duration::from_secs(5),
                |s| s.frame.id == enc,
            );
            eprintln!(
                "interface up: the vehicle's encoders back {:?} after `up`",
                wall(up_at, sniff.frames()[sensors].at)
            );
            std::thread::sleep(Duration::from_millis(300));
            surface.raw(&surface.command(ModeRequest::Standby, false, false));
            std::thread::sleep(Duration::from_millis(100));
            surface.raw(&surface.command(ModeRequest::Track, false, false));
            sniff.wait_for(
                "tracking after Standby + Track",
                back,
                Duration::from_secs(5),
                tracking,
            );
            run.signal("-TERM");
            vehicle.signal("-TERM");
            let r = run.json(Duration::from_secs(10));
            let v = vehicle.json(Duration::from_secs(10));
            assert!(start < back);
            assert!(r["link"]["downs"].as_u64() >= Some(1), "{}", r["link"]);
            assert!(r["link"]["opens"].as_u64() >= Some(2), "{}", r["link"]);
            assert!(
                v["link"]["opens"].as_u64() >= Some(2),
                "vehicle-sim recovered too: {}",
                v["link"]
            );
            assert_eq!(r["final_mode"], "tracking");
        },
    );
}
