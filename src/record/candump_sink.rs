//! The `candump -l` sink of `benthic run --candump FILE`: every frame received and sent, one
//! line each, in the order the node saw them. Time stamps are wall time (Unix epoch), as
//! candump writes them: the run's wall-clock start plus the clock time divided by the time
//! scale, so `canplayer` replays the bus with its original wall timing. Flushed on the same 1 s
//! wall timer as the MCAP sink.

use super::{Observer, RecordError, RecordSummary, Recorder};
use crate::node::clock::Clock;
use crate::node::core::Tick;
use crate::supervisor::Supervisor;
use crate::wire::bus::{LinkEvent, TxOutcome};
use crate::wire::candump::{LogFrame, LogLine};
use crate::wire::frame::RawFrame;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::time::Duration;

pub struct CandumpRecorder {
    path: PathBuf,
    iface: String,
    started_unix: Duration,
    time_scale: f64,
    out: Option<BufWriter<File>>,
    wall: Box<dyn Clock>,
    last_flush_wall: Duration,
    summary: RecordSummary,
    failure: Option<String>,
}

impl CandumpRecorder {
    /// `started_unix`: wall time of the runtime clock's zero; `time_scale`: the clock's K.
    /// An existing file is refused unless `replace`.
    pub fn create(
        path: PathBuf,
        iface: &str,
        started_unix: Duration,
        time_scale: f64,
        wall: Box<dyn Clock>,
        replace: bool,
    ) -> Result<Self, RecordError> {
        let file = super::create_output(&path, replace)?;
        Ok(Self {
            summary: RecordSummary {
                files: vec![path.clone()],
                ..RecordSummary::default()
            },
            path,
            iface: iface.to_string(),
            started_unix,
            time_scale: if time_scale.is_finite() && time_scale > 0.0 {
                time_scale
            } else {
                1.0
            },
            out: Some(BufWriter::with_capacity(1 << 16, file)),
            last_flush_wall: wall.now(),
            wall,
            failure: None,
        })
    }

    fn io_fail(&mut self, e: std::io::Error) {
        self.summary.errors += 1;
        if self.failure.is_none() {
            tracing::error!(path = %self.path.display(), error = %e, "candump log stopped; the run goes on");
            self.failure = Some(e.to_string());
        }
        self.out = None;
    }

    fn line(&mut self, f: &RawFrame, at: Duration) {
        self.log_frame(LogFrame::from_raw(f), at);
    }

    fn log_frame(&mut self, frame: LogFrame, at: Duration) {
        let Some(out) = self.out.as_mut() else { return };
        let line = LogLine {
            time: self.started_unix + at.div_f64(self.time_scale),
            iface: self.iface.clone(),
            frame,
            dir: None,
        };
        if let Err(e) = writeln!(out, "{line}") {
            self.io_fail(e);
            return;
        }
        self.summary.messages += 1;
    }
}

impl Observer for CandumpRecorder {
    fn rx(&mut self, f: &RawFrame, at: Duration) {
        self.summary.frames_rx += 1;
        self.line(f, at);
    }

    fn tx(&mut self, f: &RawFrame, at: Duration) {
        self.summary.frames_tx += 1;
        self.line(f, at);
    }

    /// A candump log holds what was on the bus: a dropped frame is counted, not written (the
    /// MCAP recording keeps it, with its outcome).
    fn tx_dropped(&mut self, _f: &RawFrame, _at: Duration, _outcome: TxOutcome) {
        self.summary.frames_tx_dropped += 1;
    }

    /// Error frames and frames outside the contract are written as candump shows them; link
    /// up/down are not bus traffic (they are in the MCAP log channel).
    fn link(&mut self, at: Duration, event: &LinkEvent) {
        self.summary.link_events += 1;
        match event {
            LinkEvent::Error(ef) => self.log_frame(ef.as_log_frame(), at),
            LinkEvent::Foreign(f) => self.log_frame(*f, at),
            LinkEvent::Up | LinkEvent::Down | LinkEvent::Frame { .. } => {}
        }
    }

    fn tick(&mut self, now: Duration, _: &Tick, _: &Supervisor) {
        self.summary.ticks += 1;
        self.poll(now);
    }

    fn poll(&mut self, _at: Duration) {
        let now = self.wall.now();
        if now.saturating_sub(self.last_flush_wall) < Duration::from_secs(1) {
            return;
        }
        self.last_flush_wall = now;
        if let Some(out) = self.out.as_mut() {
            match out.flush() {
                Ok(()) => self.summary.flushes += 1,
                Err(e) => self.io_fail(e),
            }
        }
    }
}

impl Recorder for CandumpRecorder {
    fn finish(&mut self) -> Result<RecordSummary, RecordError> {
        if let Some(mut out) = self.out.take() {
            out.flush().map_err(|error| RecordError::Io {
                path: self.path.clone(),
                error,
            })?;
            self.summary.bytes = std::fs::metadata(&self.path).map_or(0, |m| m.len());
        }
        match &self.failure {
            Some(f) => Err(RecordError::Io {
                path: self.path.clone(),
                error: std::io::Error::other(f.clone()),
            }),
            None => Ok(self.summary.clone()),
        }
    }
}
