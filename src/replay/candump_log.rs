//! `candump -l` logs as replay input. A candump log has no tick times and no configuration: the
//! configuration comes from the command line, and each `MotorSetpoint` (0x020) line marks a tick
//! at its time stamp (the following `SupervisorStatus`, 0x200, is that tick's status;
//! `MissionProgress`, 0x201, is skipped). Every other classic 11-bit data frame is an input; remote, error and 29-bit frames are skipped and
//! counted. The supervisor ticks at once when it starts, so inputs stamped more than
//! [`STARTUP_WINDOW`] before the first setpoint line predate it (a capture started before the
//! supervisor) and are not fed; clock time = (stamp − first fed stamp) × time scale.

use super::{Event, Format, Log, ReplayError, TickOutputs};
use crate::wire::candump::{LogLine, parse_line};
use std::path::PathBuf;
use std::time::Duration;

/// Setpoint, status and progress ids of the contract: the supervisor's outputs.
pub const SETPOINT_ID: u16 = 0x020;
pub const STATUS_ID: u16 = 0x200;
pub const PROGRESS_ID: u16 = 0x201;
/// Inputs this long (wall) before the first setpoint line are fed: they arrived while the first
/// tick computed (or, in `run --candump` logs, share its stamp).
pub const STARTUP_WINDOW: Duration = Duration::from_millis(20);

/// Longest time a log may span (~32 years): its offsets, scaled by any allowed time scale and
/// rate, stay representable as durations and deadlines.
pub const MAX_SPAN: Duration = Duration::from_secs(1_000_000_000);

/// Reads the log(s) in order; `time_scale` is the recorded run's `--time-scale`.
pub fn read(paths: &[PathBuf], time_scale: f64) -> Result<(Log, u64), ReplayError> {
    let k = if time_scale.is_finite() && time_scale > 0.0 {
        time_scale
    } else {
        1.0
    };
    let mut log = Log {
        format: Format::Candump,
        files: paths.to_vec(),
        recipe: None,
        node: None,
        events: Vec::new(),
        outputs: Vec::new(),
        time_scale: k,
        messages: 0,
        losses: Vec::new(),
    };
    let mut skipped = 0u64;
    let mut lines: Vec<(Duration, crate::wire::frame::RawFrame)> = Vec::new();
    for path in paths {
        let text =
            String::from_utf8(super::read_bytes(path)?).map_err(|_| ReplayError::Content {
                path: path.clone(),
                message: "not UTF-8 text".into(),
            })?;
        for (i, l) in text.lines().enumerate() {
            let line: LogLine = match parse_line(l, i + 1) {
                Ok(Some(x)) => x,
                Ok(None) => continue,
                Err(source) => {
                    return Err(ReplayError::Candump {
                        path: path.clone(),
                        source,
                    });
                }
            };
            log.messages += 1;
            match line.frame.to_raw() {
                Some(frame) => lines.push((line.time, frame)),
                None => skipped += 1,
            }
        }
    }
    let (lo, hi) = lines
        .iter()
        .fold((Duration::MAX, Duration::ZERO), |(lo, hi), (t, _)| {
            (lo.min(*t), hi.max(*t))
        });
    let span = hi.saturating_sub(lo);
    if span > MAX_SPAN {
        return Err(ReplayError::Content {
            path: paths.first().cloned().unwrap_or_default(),
            message: format!(
                "timestamps span {:.0} s (from {:.6} to {:.6}); allowed at most {} s",
                span.as_secs_f64(),
                lo.as_secs_f64(),
                hi.as_secs_f64(),
                MAX_SPAN.as_secs()
            ),
        });
    }
    let first_tick = lines
        .iter()
        .find(|(_, f)| f.id == SETPOINT_ID)
        .map(|(t, _)| *t);
    let from = first_tick.map_or(Duration::ZERO, |t| t.saturating_sub(STARTUP_WINDOW));
    let mut before_first_tick = 0u64;
    let mut t0: Option<Duration> = None;
    for (time, frame) in lines {
        if time < from {
            before_first_tick += 1;
            continue;
        }
        let t0 = *t0.get_or_insert(time);
        let at = time.saturating_sub(t0).mul_f64(k);
        match frame.id {
            SETPOINT_ID => {
                log.events.push(Event::Tick { now: at });
                log.outputs.push(TickOutputs {
                    setpoint: Some(frame),
                    status: None,
                });
            }
            STATUS_ID => {
                if let Some(o) = log.outputs.last_mut() {
                    o.status = Some(frame);
                }
            }
            // The supervisor's own output, not an input (the replay does not compare it).
            PROGRESS_ID => {}
            _ => log.events.push(Event::Rx { frame, at }),
        }
    }
    if before_first_tick > 0 {
        tracing::info!(
            before_first_tick,
            "candump: inputs before the first tick not fed"
        );
    }
    Ok((log, skipped))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn setpoints_mark_ticks_and_other_frames_are_inputs() {
        let dir = tempfile::tempdir().expect("dir");
        let p = dir.path().join("a.log");
        std::fs::write(
            &p,
            "(99.900000) vcan0 111#0000000000000000\n\
             (100.000000) vcan0 100#000000000000\n\
             (100.010000) vcan0 020#000000000000\n\
             (100.010100) vcan0 200#0000000000000000\n\
             (100.020000) vcan0 12345678#00\n\
             (100.030000) vcan0 110#R\n\
             (100.040000) vcan0 101#000000000000\n",
        )
        .expect("write");
        let (log, skipped) = read(&[p], 2.0).expect("reads");
        assert_eq!(skipped, 2);
        assert_eq!(log.ticks(), 1);
        // 99.9 s predates the supervisor (100 ms before its first setpoint); 100.0 s arrived
        // while its first tick computed.
        assert_eq!(log.rx_frames(), 2);
        assert!(log.outputs[0].status.is_some());
        assert!(matches!(
            log.events[0],
            Event::Rx {
                at: Duration::ZERO,
                ..
            }
        ));
        assert_eq!(
            log.events[1],
            Event::Tick {
                now: Duration::from_millis(20)
            }
        );
        match log.events[2] {
            Event::Rx { at, frame } => {
                assert_eq!(frame.id, 0x101);
                assert_eq!(at, Duration::from_millis(80));
            }
            e => panic!("{e:?}"),
        }
    }
}
