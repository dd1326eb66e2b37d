//! The authenticated command path over kernel vcan (issue 15, docs/security.md): forged,
//! replayed and malformed commands change nothing, an EStop with a bad MAC still stops at the
//! next tick, a command captured before a restart is refused after it, and with the supervisor
//! SIGKILLed the drive node stops the tracks on its own timeout.

use crate::harness::*;
use crate::stall::timed;
use benthic::wire::dbc::MessageKind;
use benthic::wire::frame::{Decoded, RawFrame, StatusMode};
use benthic::wire::values::ModeRequest;
use std::time::Duration;

#[test]
fn estop_latches_and_forged_replayed_and_malformed_frames_are_ignored() {
    timed(
        "estop_latches_and_forged_replayed_and_malformed_frames_are_ignored",
        Duration::from_millis(40),
        || {
            let _vcan = Vcan::new("bvcan4");
            let sniff = Sniffer::start("bvcan4");
            let surface = Surface::open("bvcan4");
            let k = 1.0;
            let safety = relaxed_safety();
            let (run, vehicle) = loop_10hz("bvcan4", "1", Some(&safety), &[]);
            let start = sniff.wait_for("tracking", 0, Duration::from_secs(20), tracking);
            // Forged Hold and Stop (no valid MAC), an authentic no-op sent twice (a replay), a
            // wrong DLC on an encoder id and an id outside the contract.
            surface.raw(&surface.forged(ModeRequest::Hold, false, false));
            surface.raw(&surface.forged(ModeRequest::Stop, false, false));
            let keepalive = surface.command(ModeRequest::None, false, false);
            surface.raw(&keepalive);
            std::thread::sleep(Duration::from_millis(150));
            surface.raw(&keepalive);
            surface
                .raw(&RawFrame::new(id_of(MessageKind::TrackEncoderLeft), &[0; 3]).expect("valid"));
            surface.raw(&RawFrame::new(0x7AB, &[1, 2, 3]).expect("valid"));
            std::thread::sleep(Duration::from_millis(800));
            let n = sniff.len();
            let still = sniff
                .frames()
                .iter()
                .skip(start)
                .filter(|s| tracking(s))
                .count();
            assert!(still >= 5, "still tracking after the bad frames");
            assert!(
                sniff.frames()[start..n]
                    .iter()
                    .filter_map(|s| setpoint_of(&s.frame))
                    .all(|sp| sp.enable),
                "no stop from forged or replayed commands"
            );
            // An e-stop whose MAC does not verify: honoured all the same.
            surface.raw(&surface.forged(ModeRequest::None, true, false));
            let idx = sniff.wait_for("the e-stop frame", n, Duration::from_secs(5), |s| {
                codec()
                    .decode(&s.frame, Duration::ZERO)
                    .is_ok_and(|d| matches!(d, Decoded::Command(c) if c.estop))
            });
            let estop_at = sniff.frames()[idx].at;
            let zero = sniff.wait_for(
                "zero setpoint after the e-stop",
                idx,
                Duration::from_secs(5),
                |s| setpoint_of(&s.frame).is_some_and(|sp| is_zero(&sp)),
            );
            let frames = sniff.frames();
            let between: Vec<&Seen> = frames[idx..zero]
                .iter()
                .filter(|s| setpoint_of(&s.frame).is_some())
                .collect();
            let enabled_between = between.len();
            let reaction_s = wall(estop_at, frames[zero].at).as_secs_f64() * k;
            eprintln!(
                "e-stop (bad MAC) over vcan: zero setpoint {:.3} s (clock) after the e-stop frame; {} setpoint(s) in between",
                reaction_s, enabled_between
            );
            // Zero at the next tick that starts after the frame. The one setpoint allowed in
            // between is a tick's that was already being computed when the frame arrived (the
            // loop reads the bus between ticks): it leaves within one step's compute of the
            // frame (4-12 ms in the guest), never a period later.
            assert!(
                enabled_between <= 1,
                "zero at the next tick: {enabled_between} setpoints in between"
            );
            if let Some(s) = between.first() {
                let after = wall(estop_at, s.at).as_secs_f64() * k;
                eprintln!(
                    "e-stop: the setpoint in between left {:.1} ms after the frame (a tick already computing)",
                    after * 1e3
                );
                assert!(
                    after <= 0.03,
                    "a setpoint {after} s after the e-stop frame was not a tick already in progress"
                );
            }
            assert!(reaction_s <= 0.1 + 0.03 + 0.02, "{reaction_s} s");
            // Latched: a forged ClearEStop and a forged Track change nothing.
            surface.raw(&surface.forged(ModeRequest::Track, false, true));
            surface.raw(&surface.forged(ModeRequest::Track, false, false));
            std::thread::sleep(Duration::from_millis(400));
            let after = sniff.len();
            assert!(
                sniff.frames()[zero..after]
                    .iter()
                    .filter_map(|s| setpoint_of(&s.frame))
                    .all(|sp| is_zero(&sp)),
                "latched"
            );
            // The authentic ClearEStop, then Track: driving again.
            surface.raw(&surface.command(ModeRequest::None, false, true));
            let standby = sniff.wait_for(
                "Standby after ClearEStop",
                after,
                Duration::from_secs(5),
                |s| status_mode_of(&s.frame) == Some(StatusMode::Standby),
            );
            surface.raw(&surface.command(ModeRequest::Track, false, false));
            sniff.wait_for(
                "tracking after Track",
                standby,
                Duration::from_secs(5),
                tracking,
            );
            run.signal("-TERM");
            vehicle.signal("-TERM");
            let r = run.json(Duration::from_secs(10));
            let v = vehicle.json(Duration::from_secs(10));
            let c = &r["commands"];
            eprintln!(
                "refusals counted by run: bad_mac {} replayed {} estops {} (unauthenticated {}); wrong_dlc {} unknown_id {}; the drive's own e-stops {}",
                c["bad_mac"],
                c["replayed"],
                c["estops"],
                c["estops_unauthenticated"],
                r["codec"]["wrong_dlc"],
                r["core"]["unknown_id"],
                v["vehicle"]["drive_estops"]
            );
            assert_eq!(c["bad_mac"], 5, "{c}");
            assert_eq!(c["replayed"], 1, "{c}");
            assert_eq!(c["accepted"], 3, "{c}");
            assert_eq!(
                (c["estops"].as_u64(), c["estops_unauthenticated"].as_u64()),
                (Some(1), Some(1))
            );
            assert_eq!(r["codec"]["wrong_dlc"], 1);
            // Ids outside the contract are dropped by the kernel's CAN_RAW_FILTER: never seen.
            assert_eq!(r["core"]["unknown_id"], 0);
            assert_eq!(r["final_mode"], "tracking");
            assert!(
                r["service"]["command_auth"]["writes"].as_u64() >= Some(1),
                "{}",
                r["service"]
            );
        },
    );
}

/// A command captured before a restart is refused after it (the freshness reservation is on
/// disk), while the surface's next one is accepted; and with the supervisor SIGKILLed, the
/// drive node stops the tracks on its own setpoint timeout.
#[test]
fn a_command_replayed_after_a_restart_is_refused_and_a_killed_supervisor_stops_the_drive() {
    timed(
        "a_command_replayed_after_a_restart_is_refused_and_a_killed_supervisor_stops_the_drive",
        Duration::from_millis(100),
        || {
            let iface = "bvcan21";
            // an earlier attempt's mission is not this one's
            let _ = std::fs::remove_file(keys_for(iface).state_dir.join("mission-state.json"));
            let _vcan = Vcan::new(iface);
            let sniff = Sniffer::start(iface);
            let surface = Surface::open(iface);
            let safety = relaxed_safety();
            let (run, vehicle) = loop_10hz(iface, "1", Some(&safety), &[]);
            let start = sniff.wait_for("tracking", 0, Duration::from_secs(20), tracking);
            let hold = surface.command(ModeRequest::Hold, false, false);
            // captured, not sent; a keep-alive after it makes it stale for this run too
            surface.raw(&surface.command(ModeRequest::None, false, false));
            std::thread::sleep(Duration::from_millis(300));
            run.signal("-TERM");
            let first = run.json(Duration::from_secs(10));
            assert_eq!(first["commands"]["accepted"], 1, "{}", first["commands"]);
            let n = sniff.len();
            let restarted = run_10hz(iface, "1", Some(&safety));
            // The mission's progress is on disk: the restarted supervisor (auto-start or not)
            // waits in Standby for the surface to choose, and resumes on its Resume.
            let first_status = sniff.wait_for(
                "the restarted supervisor's status",
                n,
                Duration::from_secs(20),
                |s| status_mode_of(&s.frame).is_some(),
            );
            std::thread::sleep(Duration::from_millis(1500));
            let waited = sniff.len();
            let modes: Vec<StatusMode> = sniff.frames()[first_status..waited]
                .iter()
                .filter_map(|s| status_mode_of(&s.frame))
                .collect();
            assert!(
                modes.len() >= 10 && modes.iter().all(|m| *m == StatusMode::Standby),
                "the restarted supervisor did not wait for Resume: {modes:?}"
            );
            let again = command_until(
                &surface,
                &sniff,
                ModeRequest::Resume,
                "tracking after Resume",
                waited.max(start),
                Duration::from_secs(20),
                tracking,
            );
            surface.raw(&hold);
            std::thread::sleep(Duration::from_millis(600));
            let m = sniff.len();
            assert!(
                sniff.frames()[again..m]
                    .iter()
                    .filter_map(|s| status_mode_of(&s.frame))
                    .all(|mode| mode == StatusMode::Tracking),
                "the captured Hold replayed after the restart was acted on"
            );
            // the surface's next commands, sent by the real `benthic command`, are accepted
            let sent = send_command(iface, "hold");
            assert_eq!(sent["frames"], 1, "{sent}");
            sniff.wait_for(
                "Stopping after the real Hold",
                m,
                Duration::from_secs(5),
                |s| {
                    matches!(
                        status_mode_of(&s.frame),
                        Some(StatusMode::Stopping | StatusMode::Standby)
                    )
                },
            );
            // A Track while the ramp stop runs is not acted on (Stopping ends in Standby):
            // the surface asks once the vehicle is at rest.
            sniff.wait_for(
                "Standby after the Hold's ramp stop",
                m,
                Duration::from_secs(15),
                |s| status_mode_of(&s.frame) == Some(StatusMode::Standby),
            );
            let m = sniff.len();
            send_command(iface, "track");
            let tracking_again =
                sniff.wait_for("tracking after Track", m, Duration::from_secs(5), tracking);
            // SIGKILL: no last zero setpoint; the drive stops on its own timeout
            let killed_at = std::time::SystemTime::now();
            restarted.signal("-KILL");
            drop(restarted);
            let last_sp = {
                std::thread::sleep(Duration::from_millis(4000));
                let f = sniff.frames();
                f.iter()
                    .rposition(|s| setpoint_of(&s.frame).is_some())
                    .expect("setpoints before the kill")
            };
            let frames = sniff.frames();
            assert!(last_sp >= tracking_again);
            let last_at = frames[last_sp].at;
            let enc = id_of(MessageKind::TrackEncoderLeft);
            let speed_at_last = frames[..last_sp]
                .iter()
                .rev()
                .find(|s| s.frame.id == enc)
                .and_then(|s| encoder_speed_of(&s.frame))
                .expect("an encoder frame before the last setpoint");
            // The drive stops commanding the tracks on its timeout; the actuator then ramps them
            // down at its rate limit. Braking shows in the encoders as a 0.1 rad/s drop.
            let braking = frames[last_sp..]
                .iter()
                .find(|s| {
                    s.frame.id == enc
                        && encoder_speed_of(&s.frame).is_some_and(|w| w < speed_at_last - 0.1)
                })
                .expect("the drive braked after the kill");
            let at_rest = frames[last_sp..]
                .iter()
                .find(|s| {
                    s.frame.id == enc && encoder_speed_of(&s.frame).is_some_and(|w| w.abs() < 0.05)
                })
                .expect("the tracks came to rest after the kill");
            let braked_after = wall(last_at, braking.at).as_secs_f64();
            let rest_after = wall(last_at, at_rest.at).as_secs_f64();
            eprintln!(
                "SIGKILL: last setpoint {:.3} s after the kill signal; the drive braking {:.3} s after the last setpoint (its timeout: 2.5 periods = 0.25 s), tracks at rest after {:.3} s (from {:.2} rad/s)",
                wall(killed_at, last_at).as_secs_f64(),
                braked_after,
                rest_after,
                speed_at_last
            );
            vehicle.signal("-TERM");
            let v = vehicle.json(Duration::from_secs(10));
            // The braking is the vehicle node's own reaction (its drive's watchdog). Late by
            // no more than the node itself woke late between the last setpoint and the braking
            // (its summary lists its late wake-ups) is the machine's: on the vehicle the drive
            // is a computer of its own. A CI run beside a compile saw 0.457 s with the stall
            // watcher at 13 ms at worst.
            let bound = 0.25 + 0.1 + 0.1;
            if braked_after > bound {
                let held_ms = vehicle_late_between(&v, last_at, braking.at);
                let excess_ms = (braked_after - bound) * 1e3;
                assert!(
                    held_ms < excess_ms,
                    "{}: the drive braked {braked_after:.3} s after the last setpoint (bound {bound} s), and the vehicle node woke {held_ms:.0} ms late in between",
                    crate::stall::STALLED
                );
                panic!(
                    "the drive braked {braked_after:.3} s after the last setpoint (bound {bound} s); the vehicle node woke at most {held_ms:.0} ms late in between: not a held-back vehicle"
                );
            }
            assert!(
                v["vehicle"]["setpoint_timeouts"].as_u64() >= Some(1),
                "{}",
                v["vehicle"]
            );
        },
    );
}
