//! The MCAP sink: one file per part (`a.mcap`, then `a-0001.mcap`, … when rotating), each
//! starting with the `benthic.recipe` metadata record and its schemas and channels; messages in
//! zstd chunks. A chunk is closed and written out when 1 s of log time or 1 s of wall time
//! (whichever comes first) has passed since the last one, so a killed writer loses at most about
//! a second; [`Recorder::finish`] writes the summary and footer.
//!
//! Message times: `log_time` = `publish_time` = the runtime clock (ns since the run's start, the
//! time the core was given). The wall-clock start is in the metadata (`started_unix_ns`).

use super::channels::{self, CanFrameMsg, ChannelSpec, LogMsg};
use super::tick_msgs::{decoded_message, fault_names, frame_message, tick_messages};
use super::{Level, Observer, RecordError, RecordSummary, Recorder};
use crate::model::Pose;
use crate::node::clock::Clock;
use crate::node::core::Tick;
use crate::safety::Mode;
use crate::supervisor::Supervisor;
use crate::wire::bus::{LinkEvent, TxOutcome};
use crate::wire::candump::LogFrame;
use crate::wire::dbc::Codec;
use crate::wire::frame::{FaultBits, RawFrame};
use mcap::records::{MessageHeader, Metadata};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Name of the metadata record every part starts with.
pub const RECIPE_METADATA: &str = "benthic.recipe";

/// Which node recorded: decides the channel set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Node {
    /// `benthic run`: the supervisor's view.
    Supervisor,
    /// `benthic sim --record`: the supervisor's view plus the truth.
    Sim,
    /// `benthic vehicle-sim`: frames both ways, decoded, and the truth.
    Vehicle,
}

impl Node {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Supervisor => "supervisor",
            Self::Sim => "sim",
            Self::Vehicle => "vehicle",
        }
    }

    pub fn channels(self) -> Vec<ChannelSpec> {
        match self {
            Self::Supervisor => channels::ALL
                .into_iter()
                .filter(|c| *c != channels::TRUTH_POSE)
                .collect(),
            Self::Sim => channels::ALL.to_vec(),
            Self::Vehicle => vec![
                channels::CAN_RX,
                channels::CAN_TX,
                channels::DECODED_RX,
                channels::EVENTS,
                channels::TRUTH_POSE,
            ],
        }
    }
}

/// Settings of the MCAP sink.
#[derive(Debug, Clone, PartialEq)]
pub struct McapConfig {
    pub path: PathBuf,
    pub node: Node,
    /// Close the open chunk after this much log time…
    pub flush_log: Duration,
    /// …or this much wall time, whichever comes first.
    pub flush_wall: Duration,
    /// Start a new part when the current one reaches this many bytes.
    pub rotate_bytes: Option<u64>,
    /// Start a new part after this much log time.
    pub rotate_log: Option<Duration>,
    /// zstd level (1..=19).
    pub zstd_level: u32,
    /// Replace an existing recording (and ignore stale parts of an older one); otherwise an
    /// existing file refuses the recording before anything is written.
    pub replace: bool,
}

impl McapConfig {
    pub fn new(path: PathBuf, node: Node) -> Self {
        Self {
            path,
            node,
            flush_log: Duration::from_secs(1),
            flush_wall: Duration::from_secs(1),
            rotate_bytes: None,
            rotate_log: None,
            zstd_level: 3,
            replace: false,
        }
    }

    pub fn validate(&self) -> Result<(), RecordError> {
        let bad = |what, value: String, allowed| {
            Err(RecordError::Config {
                what,
                value,
                allowed,
            })
        };
        if let Some(b) = self.rotate_bytes
            && b < 64 * 1024
        {
            return bad("--rotate-mb", format!("{b} bytes"), ">= 64 KiB");
        }
        if let Some(t) = self.rotate_log
            && t < Duration::from_secs(1)
        {
            return bad("--rotate-s", format!("{t:?}"), ">= 1 s");
        }
        if !(1..=19).contains(&self.zstd_level) {
            return bad("zstd level", self.zstd_level.to_string(), "1..=19");
        }
        Ok(())
    }
}

/// Path of part `n` (0 is the given path itself).
pub fn part_path(base: &Path, n: u32) -> PathBuf {
    if n == 0 {
        return base.to_path_buf();
    }
    let stem = base.file_stem().map_or_else(
        || "recording".to_string(),
        |s| s.to_string_lossy().into_owned(),
    );
    base.with_file_name(format!("{stem}-{n:04}.mcap"))
}

type Writer = mcap::Writer<BufWriter<File>>;

struct Open {
    writer: Writer,
    path: PathBuf,
    ids: BTreeMap<&'static str, u16>,
    started_log: Duration,
}

/// See the module doc.
pub struct McapRecorder {
    cfg: McapConfig,
    recipe_json: String,
    started_unix_ns: u64,
    wall: Box<dyn Clock>,
    codec: Codec,
    open: Option<Open>,
    part: u32,
    seq: u32,
    last_flush_log: Duration,
    last_flush_wall: Duration,
    since_wall_check: u32,
    last_mode: Option<Mode>,
    last_faults: FaultBits,
    route_fingerprint: Option<(usize, u64, u64)>,
    obstacles: Vec<(f64, f64, f64)>,
    summary: RecordSummary,
    finished: bool,
    failure: Option<String>,
}

fn mcap_err(path: &Path, e: impl std::fmt::Display) -> RecordError {
    RecordError::Mcap {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

impl McapRecorder {
    /// Creates the first part. `recipe_json` is the run's [`crate::node::recipe::RunRecipe`] (empty
    /// for a node that has none); `wall` drives the wall-time flush; `obstacles` (x, y, radius)
    /// go into the route scene.
    pub fn create(
        cfg: McapConfig,
        recipe_json: String,
        started_unix_ns: u64,
        wall: Box<dyn Clock>,
        obstacles: Vec<(f64, f64, f64)>,
    ) -> Result<Self, RecordError> {
        cfg.validate()?;
        let stale = part_path(&cfg.path, 1);
        if !cfg.replace && std::fs::symlink_metadata(&stale).is_ok() {
            return Err(RecordError::Exists {
                path: stale,
                why: " (a part of an older recording under the same name)",
            });
        }
        let codec = Codec::embedded().map_err(|e| mcap_err(&cfg.path, e))?;
        let mut r = Self {
            cfg,
            recipe_json,
            started_unix_ns,
            last_flush_wall: wall.now(),
            wall,
            codec,
            open: None,
            part: 0,
            seq: 0,
            last_flush_log: Duration::ZERO,
            since_wall_check: 0,
            last_mode: None,
            last_faults: FaultBits::NONE,
            route_fingerprint: None,
            obstacles,
            summary: RecordSummary::default(),
            finished: false,
            failure: None,
        };
        r.open = Some(r.open_part(Duration::ZERO)?);
        Ok(r)
    }

    fn open_part(&mut self, at: Duration) -> Result<Open, RecordError> {
        let path = part_path(&self.cfg.path, self.part);
        let file = super::create_output(&path, self.cfg.replace)?;
        let opts = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(self.cfg.zstd_level)
            // On the recording thread, never on zstd worker threads (mcap's default is one per
            // physical CPU). The control loop runs at SCHED_FIFO with reset-on-fork
            // (systemd/benthic.service), so zstd's workers are ordinary threads that the loop,
            // waiting on them at a chunk's end, keeps from running. On one CPU they got only
            // the kernel's real-time throttling slack (50 ms a second): ticks held for whole
            // seconds, and the soak lost its mission. A chunk compressed here costs about
            // 0.1 ms natively and 1-2 ms in the User-Mode-Linux guest, once a second of log.
            .compression_threads(0)
            .chunk_size(Some(4 * 1024 * 1024))
            .profile("")
            .library(format!("benthic {}", env!("CARGO_PKG_VERSION")));
        let mut writer = Writer::with_options(BufWriter::with_capacity(1 << 16, file), opts)
            .map_err(|e| mcap_err(&path, e))?;
        let mut meta = BTreeMap::new();
        meta.insert("recipe".to_string(), self.recipe_json.clone());
        meta.insert("node".to_string(), self.cfg.node.as_str().to_string());
        meta.insert("version".to_string(), env!("CARGO_PKG_VERSION").to_string());
        meta.insert(
            "started_unix_ns".to_string(),
            self.started_unix_ns.to_string(),
        );
        meta.insert("part".to_string(), self.part.to_string());
        // Identifies this run's parts among stale ones an older run left under the same names.
        meta.insert(
            "run".to_string(),
            format!("{:016x}-{:x}", self.started_unix_ns, std::process::id()),
        );
        meta.insert(
            "part_start_ns".to_string(),
            (at.as_nanos() as u64).to_string(),
        );
        writer
            .write_metadata(&Metadata {
                name: RECIPE_METADATA.to_string(),
                metadata: meta,
            })
            .map_err(|e| mcap_err(&path, e))?;
        let mut ids = BTreeMap::new();
        for c in self.cfg.node.channels() {
            let schema = writer
                .add_schema(c.schema, "jsonschema", c.json_schema.as_bytes())
                .map_err(|e| mcap_err(&path, e))?;
            let id = writer
                .add_channel(schema, c.topic, "json", &BTreeMap::new())
                .map_err(|e| mcap_err(&path, e))?;
            ids.insert(c.topic, id);
        }
        writer.flush().map_err(|e| mcap_err(&path, e))?;
        self.summary.files.push(path.clone());
        self.route_fingerprint = None;
        Ok(Open {
            writer,
            path,
            ids,
            started_log: at,
        })
    }

    fn fail(&mut self, e: RecordError) {
        self.summary.errors += 1;
        if self.failure.is_none() {
            tracing::error!(error = %e, "recording stopped; the run goes on");
            self.failure = Some(e.to_string());
        }
        // Dropping the writer tries to finish the file; whatever was flushed stays readable.
        self.open = None;
    }

    fn write(&mut self, c: ChannelSpec, at: Duration, data: &[u8]) {
        let Some(o) = self.open.as_mut() else { return };
        let Some(&channel_id) = o.ids.get(c.topic) else {
            return;
        };
        let t = at.as_nanos() as u64;
        self.seq = self.seq.wrapping_add(1);
        let header = MessageHeader {
            channel_id,
            sequence: self.seq,
            log_time: t,
            publish_time: t,
        };
        if let Err(e) = o.writer.write_to_known_channel(&header, data) {
            let e = mcap_err(&o.path, e);
            self.fail(e);
            return;
        }
        self.summary.messages += 1;
        self.since_wall_check += 1;
        self.maybe_flush(at);
    }

    fn maybe_flush(&mut self, at: Duration) {
        let log_due = at.saturating_sub(self.last_flush_log) >= self.cfg.flush_log;
        let mut wall_due = false;
        if !log_due && self.since_wall_check >= 64 {
            self.since_wall_check = 0;
            wall_due = self.wall.now().saturating_sub(self.last_flush_wall) >= self.cfg.flush_wall;
        }
        if log_due || wall_due {
            self.flush(at);
        }
    }

    fn flush(&mut self, at: Duration) {
        self.last_flush_log = at;
        self.last_flush_wall = self.wall.now();
        self.since_wall_check = 0;
        let Some(o) = self.open.as_mut() else { return };
        if let Err(e) = o.writer.flush() {
            let e = mcap_err(&o.path, e);
            self.fail(e);
            return;
        }
        self.summary.flushes += 1;
        let size = o.writer_len();
        let rotate = self.cfg.rotate_bytes.is_some_and(|b| size >= b)
            || self
                .cfg
                .rotate_log
                .is_some_and(|d| at.saturating_sub(o.started_log) >= d);
        if rotate {
            self.rotate(at);
        }
    }

    fn rotate(&mut self, at: Duration) {
        if let Some(o) = self.open.take()
            && let Err(e) = finish_open(o, &mut self.summary)
        {
            self.fail(e);
            return;
        }
        self.part += 1;
        match self.open_part(at) {
            Ok(o) => {
                self.open = Some(o);
                tracing::info!(part = self.part, "recording rotated to a new part");
            }
            Err(e) => self.fail(e),
        }
    }

    fn route(&mut self, at: Duration, sup: &Supervisor) {
        let r = sup.reference();
        let poses = r.poses();
        let last = poses.last().copied().unwrap_or_default();
        let fp = (poses.len(), last.x_m.to_bits(), last.y_m.to_bits());
        if self.route_fingerprint == Some(fp) {
            return;
        }
        self.route_fingerprint = Some(fp);
        let scene = channels::route_scene(at, poses, &self.obstacles);
        let data = serde_json::to_vec(&scene).unwrap_or_default();
        self.write(channels::ROUTE, at, &data);
    }

    /// Where the recording failed, if it did.
    pub fn failure(&self) -> Option<&str> {
        self.failure.as_deref()
    }
}

impl Open {
    /// Bytes written to the file so far (the buffered writer was just flushed).
    fn writer_len(&self) -> u64 {
        std::fs::metadata(&self.path).map_or(0, |m| m.len())
    }
}

fn finish_open(mut o: Open, summary: &mut RecordSummary) -> Result<(), RecordError> {
    o.writer.finish().map_err(|e| mcap_err(&o.path, e))?;
    let mut inner = o.writer.into_inner();
    std::io::Write::flush(&mut inner).map_err(|error| RecordError::Io {
        path: o.path.clone(),
        error,
    })?;
    summary.bytes += std::fs::metadata(&o.path).map_or(0, |m| m.len());
    Ok(())
}

impl Observer for McapRecorder {
    fn rx(&mut self, f: &RawFrame, at: Duration) {
        self.summary.frames_rx += 1;
        self.write(channels::CAN_RX, at, &frame_message(f));
        if let Some(d) = decoded_message(&self.codec, f, at) {
            self.write(channels::DECODED_RX, at, &d);
        }
    }

    fn tx(&mut self, f: &RawFrame, at: Duration) {
        self.summary.frames_tx += 1;
        self.write(channels::CAN_TX, at, &frame_message(f));
    }

    fn tx_dropped(&mut self, f: &RawFrame, at: Duration, outcome: TxOutcome) {
        self.summary.frames_tx_dropped += 1;
        let m = serde_json::to_vec(&channels::dropped_frame(f, outcome)).unwrap_or_default();
        self.write(channels::CAN_TX, at, &m);
    }

    fn link(&mut self, at: Duration, event: &LinkEvent) {
        self.summary.link_events += 1;
        let frame = |f: &LogFrame| serde_json::to_vec(&CanFrameMsg::from(f)).unwrap_or_default();
        match event {
            LinkEvent::Up => self.event(at, Level::Info, "CAN link up"),
            LinkEvent::Down => self.event(at, Level::Warning, "CAN link down; re-opening"),
            LinkEvent::Error(ef) => {
                self.write(channels::CAN_RX, at, &frame(&ef.as_log_frame()));
                if ef.bus_off() {
                    self.event(at, Level::Warning, "CAN bus-off");
                }
            }
            LinkEvent::Foreign(f) => self.write(channels::CAN_RX, at, &frame(f)),
            LinkEvent::Frame { .. } => {}
        }
    }

    fn tick(&mut self, now: Duration, t: &Tick, sup: &Supervisor) {
        let index = self.summary.ticks;
        self.summary.ticks += 1;
        if self.summary.ticks == 1 {
            self.route(now, sup);
        }
        for (c, data) in tick_messages(index, now, t, sup) {
            self.write(c, now, &data);
        }
        if self.last_mode != Some(t.out.mode) {
            let msg = match self.last_mode {
                None => format!("mode {}", t.out.mode.as_str()),
                Some(m) => format!("mode {} -> {}", m.as_str(), t.out.mode.as_str()),
            };
            self.last_mode = Some(t.out.mode);
            let level = if t.out.mode == Mode::Fault {
                Level::Error
            } else {
                Level::Info
            };
            self.event(now, level, &msg);
        }
        if t.out.faults != self.last_faults {
            let names = fault_names(t.out.faults);
            self.last_faults = t.out.faults;
            let level = if names.is_empty() {
                Level::Info
            } else {
                Level::Warning
            };
            self.event(now, level, &format!("faults: [{}]", names.join(", ")));
        }
        self.route(now, sup);
        self.poll(now);
    }

    fn truth(&mut self, at: Duration, pose: &Pose) {
        let m = channels::PoseInFrame::new(at, pose);
        let data = serde_json::to_vec(&m).unwrap_or_default();
        self.write(channels::TRUTH_POSE, at, &data);
    }

    fn event(&mut self, at: Duration, level: Level, message: &str) {
        let m = LogMsg::new(at, level, message.to_string());
        let data = serde_json::to_vec(&m).unwrap_or_default();
        self.write(channels::EVENTS, at, &data);
    }

    fn poll(&mut self, at: Duration) {
        if self.open.is_some()
            && self.wall.now().saturating_sub(self.last_flush_wall) >= self.cfg.flush_wall
        {
            self.flush(at);
        }
    }
}

impl Recorder for McapRecorder {
    fn finish(&mut self) -> Result<RecordSummary, RecordError> {
        if !self.finished {
            self.finished = true;
            if let Some(o) = self.open.take() {
                finish_open(o, &mut self.summary)?;
            }
        }
        match &self.failure {
            Some(f) => Err(RecordError::Mcap {
                path: self.cfg.path.clone(),
                message: format!("recording failed during the run: {f}"),
            }),
            None => Ok(self.summary.clone()),
        }
    }
}

impl Drop for McapRecorder {
    fn drop(&mut self) {
        if !self.finished
            && let Err(e) = self.finish()
        {
            tracing::error!(error = %e, "recording could not be finished");
        }
    }
}
