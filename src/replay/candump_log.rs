//! `candump -l` logs as replay input. A candump log has no tick times and no configuration: the
//! configuration comes from the command line, and each `MotorSetpoint` (0x020) line marks a tick
//! at its time stamp (the following `SupervisorStatus`, 0x200, is that tick's status). Every
//! other classic 11-bit data frame is an input; remote, error and 29-bit frames are skipped and
//! counted. The supervisor did not exist before its first tick, so input lines before the first
//! setpoint line are not fed, and clock time = (stamp − first setpoint's stamp) × time scale.

use super::{Event, Format, Log, ReplayError, TickOutputs};
use crate::io::candump::{LogLine, parse_line};
use std::path::PathBuf;
use std::time::Duration;

/// Setpoint and status ids of the contract: the supervisor's outputs.
pub const SETPOINT_ID: u16 = 0x020;
pub const STATUS_ID: u16 = 0x200;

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
    let mut before_first_tick = 0u64;
    let mut first: Option<Duration> = None;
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
            let Some(frame) = line.frame.to_raw() else {
                skipped += 1;
                continue;
            };
            if first.is_none() && frame.id != SETPOINT_ID {
                before_first_tick += 1;
                continue;
            }
            let t0 = *first.get_or_insert(line.time);
            let at = line.time.saturating_sub(t0).mul_f64(k);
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
                _ => log.events.push(Event::Rx { frame, at }),
            }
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
            "(100.000000) vcan0 100#000000000000\n\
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
        assert_eq!(
            log.rx_frames(),
            1,
            "the input before the first tick is not fed"
        );
        assert!(log.outputs[0].status.is_some());
        assert_eq!(
            log.events[0],
            Event::Tick {
                now: Duration::ZERO
            }
        );
        match log.events[1] {
            Event::Rx { at, frame } => {
                assert_eq!(frame.id, 0x101);
                assert_eq!(at, Duration::from_millis(60));
            }
            e => panic!("{e:?}"),
        }
    }
}
