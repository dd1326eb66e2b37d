//! Recording: an observer at the edge of the loops. The loops (`benthic run`, `vehicle-sim`, the
//! in-process loop of `benthic sim --record`) hand every frame received and sent, every control
//! tick (with what the supervisor produced) and their housekeeping calls to an [`Observer`]
//! (`node::observe`); a [`Recorder`] is an observer that writes files; [`NoRecorder`] when not
//! recording. The sinks are MCAP files (`mcap_sink`,
//! chunked, zstd, flushed on a timer, rotated, finished cleanly) and `candump -l` logs
//! (`candump_sink`). The recording's contract (channels, schemas, replay) is docs/recording.md.

pub mod candump_sink;
pub mod channels;
pub mod mcap_sink;
mod tick_msgs;

use crate::model::Pose;
use crate::node::core::Tick;
pub use crate::node::observe::{Level, NoObserver, Observer, record_send};
use crate::supervisor::Supervisor;
use crate::wire::bus::{LinkEvent, TxOutcome};
use crate::wire::frame::RawFrame;
use serde::Serialize;
use std::path::PathBuf;
use std::time::Duration;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum RecordError {
    /// The I/O error is in the message (not a `source`): printed once, by logs and the CLI.
    #[error("recording {path}: {error}")]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{path}: MCAP: {message}")]
    Mcap { path: PathBuf, message: String },
    #[error("{what} = {value} is out of range; allowed {allowed}")]
    Config {
        what: &'static str,
        value: String,
        allowed: &'static str,
    },
    #[error("{path} already exists{why} (use --force to replace it)")]
    Exists { path: PathBuf, why: &'static str },
}

/// Opens a recording file for writing: created exclusively unless `replace` (no existing
/// recording is overwritten by accident; `--force` asks for it).
pub(crate) fn create_output(
    path: &std::path::Path,
    replace: bool,
) -> Result<std::fs::File, RecordError> {
    let mut o = std::fs::OpenOptions::new();
    o.write(true);
    if replace {
        o.create(true).truncate(true);
    } else {
        o.create_new(true);
    }
    o.open(path).map_err(|source| {
        if source.kind() == std::io::ErrorKind::AlreadyExists {
            RecordError::Exists {
                path: path.to_path_buf(),
                why: "",
            }
        } else {
            RecordError::Io {
                path: path.to_path_buf(),
                error: source,
            }
        }
    })
}

/// What a recorder wrote, printed at the end of a run.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RecordSummary {
    pub files: Vec<PathBuf>,
    pub messages: u64,
    pub frames_rx: u64,
    pub frames_tx: u64,
    /// Frames the node sent that did not reach the bus (recorded with their outcome).
    pub frames_tx_dropped: u64,
    /// Link up/down, error frames and frames outside the contract.
    pub link_events: u64,
    pub ticks: u64,
    pub flushes: u64,
    pub bytes: u64,
    /// Write failures (the first one stops the recording; the run goes on).
    pub errors: u64,
}

/// A recorder: an [`Observer`] of the loops that writes files, finished at the end of a run.
/// A recorder never fails the loop: a write error is logged, counted and ends the recording.
pub trait Recorder: Observer {
    /// Flushes and closes the files (idempotent).
    fn finish(&mut self) -> Result<RecordSummary, RecordError>;
}

/// Not recording.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoRecorder;

impl Observer for NoRecorder {
    fn rx(&mut self, _: &RawFrame, _: Duration) {}
    fn tx(&mut self, _: &RawFrame, _: Duration) {}
    fn tick(&mut self, _: Duration, _: &Tick, _: &Supervisor) {}
}

impl Recorder for NoRecorder {
    fn finish(&mut self) -> Result<RecordSummary, RecordError> {
        Ok(RecordSummary::default())
    }
}

/// Several recorders at once (`benthic run --record a.mcap --candump a.log`).
#[derive(Default)]
pub struct Tee(pub Vec<Box<dyn Recorder>>);

impl Observer for Tee {
    fn rx(&mut self, f: &RawFrame, at: Duration) {
        self.0.iter_mut().for_each(|r| r.rx(f, at));
    }
    fn tx(&mut self, f: &RawFrame, at: Duration) {
        self.0.iter_mut().for_each(|r| r.tx(f, at));
    }
    fn tx_dropped(&mut self, f: &RawFrame, at: Duration, o: TxOutcome) {
        self.0.iter_mut().for_each(|r| r.tx_dropped(f, at, o));
    }
    fn link(&mut self, at: Duration, e: &LinkEvent) {
        self.0.iter_mut().for_each(|r| r.link(at, e));
    }
    fn tick(&mut self, now: Duration, t: &Tick, sup: &Supervisor) {
        self.0.iter_mut().for_each(|r| r.tick(now, t, sup));
    }
    fn truth(&mut self, at: Duration, p: &Pose) {
        self.0.iter_mut().for_each(|r| r.truth(at, p));
    }
    fn event(&mut self, at: Duration, level: Level, m: &str) {
        self.0.iter_mut().for_each(|r| r.event(at, level, m));
    }
    fn poll(&mut self, at: Duration) {
        self.0.iter_mut().for_each(|r| r.poll(at));
    }
}

impl Recorder for Tee {
    /// Finishes every recorder; the summaries are merged, the first error is returned.
    fn finish(&mut self) -> Result<RecordSummary, RecordError> {
        let mut total = RecordSummary::default();
        let mut first_err = None;
        for r in &mut self.0 {
            match r.finish() {
                Ok(s) => {
                    total.files.extend(s.files);
                    total.messages += s.messages;
                    total.frames_rx = total.frames_rx.max(s.frames_rx);
                    total.frames_tx = total.frames_tx.max(s.frames_tx);
                    total.frames_tx_dropped = total.frames_tx_dropped.max(s.frames_tx_dropped);
                    total.link_events = total.link_events.max(s.link_events);
                    total.ticks = total.ticks.max(s.ticks);
                    total.flushes += s.flushes;
                    total.bytes += s.bytes;
                    total.errors += s.errors;
                }
                Err(e) => {
                    if first_err.is_none() {
                        first_err = Some(e);
                    }
                }
            }
        }
        first_err.map_or(Ok(total), Err)
    }
}
