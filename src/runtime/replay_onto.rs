//! `benthic replay LOG --onto IFACE [--rate R]`: the log's input frames (what the recorded node
//! received) sent onto a (v)can interface with their original wall timing, R times faster.
//! Timing: frame i leaves at start + (tᵢ − t₀) / (time scale × R), where t is the recorded clock
//! time and the time scale the recorded run's (candump stamps are wall time already: scale 1 per
//! [`crate::replay::candump_log`]'s mapping); a late send is not made up by skipping.

use crate::replay::{Event, Log, ReplayError};
use crate::runtime::socket::{CanBus, SocketCanBus};
use crate::wire::frame::RawFrame;
use serde::Serialize;
use std::time::Duration;
use tokio::time::Instant;

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OntoSummary {
    pub iface: String,
    pub frames: u64,
    pub send_errors: u64,
    pub rate: f64,
    /// Wall time the recorded frames spanned, divided by the rate.
    pub planned_s: f64,
    pub wall_s: f64,
    /// Latest a frame left after its planned time, ms.
    pub late_max_ms: f64,
}

/// The input frames and their wall offsets from the first one at rate 1.
pub fn schedule(log: &Log) -> Vec<(Duration, RawFrame)> {
    let k = if log.time_scale > 0.0 {
        log.time_scale
    } else {
        1.0
    };
    let mut out = Vec::new();
    let mut t0 = None;
    for e in &log.events {
        if let Event::Rx { frame, at } = *e {
            let first = *t0.get_or_insert(at);
            out.push((at.saturating_sub(first).div_f64(k), frame));
        }
    }
    out
}

/// Sends `frames` on `bus` at their offsets divided by `rate`.
pub async fn play<B: CanBus>(
    bus: &B,
    iface: &str,
    frames: &[(Duration, RawFrame)],
    rate: f64,
) -> OntoSummary {
    let start = Instant::now();
    let mut errors = 0u64;
    let mut late = Duration::ZERO;
    let mut planned = Duration::ZERO;
    for (offset, f) in frames {
        let due = start + offset.div_f64(rate);
        planned = planned.max(offset.div_f64(rate));
        tokio::time::sleep_until(due).await;
        late = late.max(Instant::now().saturating_duration_since(due));
        if let Err(e) = bus.send(f).await {
            errors += 1;
            if errors.is_power_of_two() {
                tracing::warn!(error = %e, count = errors, "replay --onto: send failed");
            }
        }
    }
    OntoSummary {
        iface: iface.to_string(),
        frames: frames.len() as u64,
        send_errors: errors,
        rate,
        planned_s: planned.as_secs_f64(),
        wall_s: start.elapsed().as_secs_f64(),
        late_max_ms: late.as_secs_f64() * 1e3,
    }
}

/// Plays `log` onto the SocketCAN interface `iface`.
pub fn play_onto(log: &Log, iface: &str, rate: f64) -> Result<OntoSummary, ReplayError> {
    if !(rate.is_finite() && (0.001..=1000.0).contains(&rate)) {
        return Err(ReplayError::Usage(format!(
            "--rate = {rate} is out of range; allowed 0.001..=1000"
        )));
    }
    let frames = schedule(log);
    let io = |source| ReplayError::Io {
        path: iface.into(),
        source,
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(io)?;
    rt.block_on(async {
        let bus = SocketCanBus::open(iface).map_err(io)?;
        Ok(play(&bus, iface, &frames, rate).await)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::{Format, TickOutputs};
    use crate::runtime::socket::{BusOpener, FakeOpener};

    fn log(events: Vec<Event>) -> Log {
        Log {
            format: Format::Mcap,
            files: vec![],
            recipe: None,
            node: None,
            outputs: vec![TickOutputs::default()],
            events,
            time_scale: 2.0,
            messages: 0,
            losses: vec![],
        }
    }

    #[tokio::test(flavor = "current_thread", start_paused = true)]
    async fn frames_leave_at_their_recorded_offsets() {
        let f = |id| RawFrame::new(id, &[1, 2]).expect("frame");
        let l = log(vec![
            Event::Rx {
                frame: f(0x100),
                at: Duration::from_secs(10),
            },
            Event::Tick {
                now: Duration::from_secs(11),
            },
            Event::Rx {
                frame: f(0x101),
                at: Duration::from_secs(12),
            },
            Event::Rx {
                frame: f(0x110),
                at: Duration::from_secs(14),
            },
        ]);
        let s = schedule(&l);
        // Clock time at scale 2: 2 s and 4 s of clock are 1 s and 2 s of wall.
        assert_eq!(
            s.iter().map(|(t, _)| *t).collect::<Vec<_>>(),
            vec![
                Duration::ZERO,
                Duration::from_secs(1),
                Duration::from_secs(2)
            ]
        );
        let (mut opener, handle) = FakeOpener::new();
        handle.set_up(true);
        let bus = opener.open().expect("fake bus");
        let t0 = Instant::now();
        let sum = play(&bus, "fake", &s, 4.0).await;
        assert_eq!(
            t0.elapsed(),
            Duration::from_millis(500),
            "2 s of wall at rate 4"
        );
        assert_eq!(sum.frames, 3);
        assert_eq!(sum.send_errors, 0);
        let sent: Vec<u16> = handle.take_sent().iter().map(|f| f.id).collect();
        assert_eq!(sent, vec![0x100, 0x101, 0x110]);
    }
}
