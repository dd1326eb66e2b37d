//! `benthic replay`: logs (MCAP recordings and `candump -l` files) read back into one ordered
//! list of core events — a frame received at a time, a tick at a time — plus the outputs the
//! recorded run sent at each tick; the deterministic replay driver and its `--check`
//! (`driver`), recovery of a file whose writer was killed (`mcap_log`), and playing the inputs
//! onto a (v)can interface with their original timing (`onto`).

pub mod candump_log;
pub mod driver;
pub mod mcap_bounds;
pub mod mcap_log;

use crate::node::recipe::RunRecipe;
use crate::wire::frame::RawFrame;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Duration;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ReplayError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not an MCAP file or a candump log (first bytes {head:?})")]
    UnknownFormat { path: PathBuf, head: String },
    #[error("{path}: {message}")]
    Mcap { path: PathBuf, message: String },
    #[error("{path}: {source}")]
    Candump {
        path: PathBuf,
        #[source]
        source: crate::wire::candump::CandumpError,
    },
    #[error("{path}: {message}")]
    Content { path: PathBuf, message: String },
    #[error(transparent)]
    Recipe(#[from] crate::node::recipe::RecipeError),
    #[error("{0}")]
    Usage(String),
    #[error(transparent)]
    File(#[from] crate::fsio::FsError),
}

/// The log formats `benthic replay` reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Format {
    Mcap,
    Candump,
}

/// One thing that happened to the recorded core, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    /// `RuntimeCore::on_frame(frame, at)`.
    Rx { frame: RawFrame, at: Duration },
    /// `RuntimeCore::tick(now)`.
    Tick { now: Duration },
}

/// What the recorded run sent at one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TickOutputs {
    pub setpoint: Option<RawFrame>,
    pub status: Option<RawFrame>,
}

/// What a killed writer left behind.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Loss {
    /// The file has no footer: its writer did not finish.
    pub unfinished: bool,
    /// Bytes after the last complete record (a chunk that was being written), discarded.
    pub truncated_bytes: u64,
    /// Log time of the last message read, s.
    pub last_message_s: f64,
}

/// A log read into memory.
#[derive(Debug, Clone)]
pub struct Log {
    pub format: Format,
    pub files: Vec<PathBuf>,
    pub recipe: Option<RunRecipe>,
    /// Recording node (`supervisor`, `sim`, `vehicle`) of an MCAP file.
    pub node: Option<String>,
    pub events: Vec<Event>,
    /// One entry per `Event::Tick`, in order.
    pub outputs: Vec<TickOutputs>,
    /// Clock time per wall second of the recorded run (the recipe's `--time-scale`).
    pub time_scale: f64,
    pub messages: u64,
    /// Per-file losses (files whose writer was killed).
    pub losses: Vec<(PathBuf, Loss)>,
}

impl Log {
    pub fn ticks(&self) -> usize {
        self.outputs.len()
    }

    pub fn rx_frames(&self) -> usize {
        self.events
            .iter()
            .filter(|e| matches!(e, Event::Rx { .. }))
            .count()
    }

    /// Clock time from the first to the last event.
    pub fn duration(&self) -> Duration {
        let t = |e: &Event| match e {
            Event::Rx { at, .. } => *at,
            Event::Tick { now } => *now,
        };
        let first = self.events.iter().map(t).min().unwrap_or_default();
        let last = self.events.iter().map(t).max().unwrap_or_default();
        last.saturating_sub(first)
    }
}

/// Detects the format by content: MCAP magic bytes, or a first non-blank line that parses as
/// candump.
pub fn detect(path: &Path, head: &[u8]) -> Result<Format, ReplayError> {
    if head.starts_with(mcap::MAGIC) {
        return Ok(Format::Mcap);
    }
    let text = String::from_utf8_lossy(&head[..head.len().min(4096)]);
    let first = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
    if crate::wire::candump::parse_line(first, 1).is_ok_and(|l| l.is_some()) {
        return Ok(Format::Candump);
    }
    Err(ReplayError::UnknownFormat {
        path: path.to_path_buf(),
        head: text.chars().take(24).collect(),
    })
}

/// One recording part, whole (a regular file within [`crate::fsio::limit::RECORDING_BYTES`]).
pub fn read_bytes(path: &Path) -> Result<Vec<u8>, ReplayError> {
    Ok(crate::fsio::read_bytes(
        path,
        "recording",
        crate::fsio::limit::RECORDING_BYTES,
    )?)
}

/// The rotated parts that follow `first` (`a.mcap` → `a-0001.mcap`, `a-0002.mcap`, …).
pub fn following_parts(first: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for n in 1..10_000 {
        let p = crate::record::mcap_sink::part_path(first, n);
        if !p.exists() {
            break;
        }
        out.push(p);
    }
    out
}
