//! Reading benthic's MCAP recordings, tolerant of a killed writer: the top-level records are
//! walked by their length prefixes up to the last complete one (a chunk cut off mid-write and
//! everything after it is discarded and reported as [`Loss`]), chunks are decompressed, and the
//! messages of `/can/rx`, `/supervisor/tick` and `/can/tx` become the replay's events. `recover`
//! writes the readable part into a new, properly finished file.

use super::{Event, Format, Log, Loss, ReplayError, TickOutputs};
use crate::io::frame::RawFrame;
use crate::record::channels;
use crate::record::mcap_sink::RECIPE_METADATA;
use crate::record::recipe::RunRecipe;
use mcap::records::{self, Record, op};
use serde::Deserialize;
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A message as read back.
#[derive(Debug, Clone)]
pub struct RawMessage<'a> {
    pub channel_id: u16,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Cow<'a, [u8]>,
}

/// Everything readable in one file.
#[derive(Debug, Default)]
pub struct Scan<'a> {
    pub schemas: BTreeMap<u16, (records::SchemaHeader, Vec<u8>)>,
    pub channels: BTreeMap<u16, records::Channel>,
    pub metadata: Vec<records::Metadata>,
    pub messages: Vec<RawMessage<'a>>,
    pub loss: Option<Loss>,
}

fn bad(path: &Path, message: impl std::fmt::Display) -> ReplayError {
    ReplayError::Mcap {
        path: path.to_path_buf(),
        message: message.to_string(),
    }
}

fn on_record<'a>(scan: &mut Scan<'a>, rec: Record<'a>, path: &Path) -> Result<(), ReplayError> {
    match rec {
        Record::Schema { header, data } => {
            scan.schemas.insert(header.id, (header, data.into_owned()));
        }
        Record::Channel(c) => {
            scan.channels.insert(c.id, c);
        }
        Record::Metadata(m) => scan.metadata.push(m),
        Record::Message { header, data } => scan.messages.push(RawMessage {
            channel_id: header.channel_id,
            sequence: header.sequence,
            log_time: header.log_time,
            publish_time: header.publish_time,
            data,
        }),
        Record::Chunk { header, data } => {
            let reader = mcap::read::ChunkReader::new(header, &data).map_err(|e| bad(path, e))?;
            for r in reader {
                let r = r.map_err(|e| bad(path, format!("damaged chunk: {e}")))?;
                on_record(scan, r.into_owned(), path)?;
            }
        }
        _ => {}
    }
    Ok(())
}

/// Walks `buf` (one MCAP file) to its last complete record.
pub fn scan<'a>(buf: &'a [u8], path: &Path) -> Result<Scan<'a>, ReplayError> {
    if !buf.starts_with(mcap::MAGIC) {
        return Err(bad(path, "no MCAP magic"));
    }
    let mut s = Scan::default();
    let mut off = mcap::MAGIC.len();
    let mut footer = false;
    let mut last_log = 0u64;
    while off < buf.len() {
        if buf.len() - off < 9 {
            break;
        }
        let opcode = buf[off];
        let mut len8 = [0u8; 8];
        len8.copy_from_slice(&buf[off + 1..off + 9]);
        let len = u64::from_le_bytes(len8);
        let body_start = off + 9;
        let Some(end) = usize::try_from(len)
            .ok()
            .and_then(|l| body_start.checked_add(l))
            .filter(|&e| e <= buf.len())
        else {
            break;
        };
        let body = &buf[body_start..end];
        if opcode == op::FOOTER {
            footer = true;
            off = end;
            break;
        }
        if matches!(
            opcode,
            op::SCHEMA | op::CHANNEL | op::MESSAGE | op::CHUNK | op::METADATA
        ) {
            let rec = mcap::read::parse_record(opcode, body).map_err(|e| {
                bad(
                    path,
                    format!("record at byte {off} (opcode {opcode:#04x}): {e}"),
                )
            })?;
            let before = s.messages.len();
            on_record(&mut s, rec, path)?;
            if let Some(m) = s.messages[before..].iter().map(|m| m.log_time).max() {
                last_log = last_log.max(m);
            }
        }
        off = end;
    }
    let truncated = (buf.len() - off) as u64;
    let complete = footer && buf[off..].starts_with(mcap::MAGIC);
    if !complete {
        s.loss = Some(Loss {
            unfinished: true,
            truncated_bytes: if footer { 0 } else { truncated },
            last_message_s: Duration::from_nanos(last_log).as_secs_f64(),
        });
    }
    Ok(s)
}

#[derive(Deserialize)]
struct FrameJson<'a> {
    id: u32,
    extended: bool,
    kind: &'a str,
    #[serde(borrow)]
    data: Cow<'a, str>,
}

fn hex_byte(b: &[u8]) -> Option<u8> {
    let v = |c: u8| (c as char).to_digit(16).map(|d| d as u8);
    Some((v(b[0])? << 4) | v(b[1])?)
}

/// A `/can/rx` or `/can/tx` message as a frame of the contract (`None`: not one).
pub fn frame_of(data: &[u8]) -> Option<RawFrame> {
    let j: FrameJson = serde_json::from_slice(data).ok()?;
    if j.extended || j.kind != "data" {
        return None;
    }
    let hex = j.data.as_bytes();
    if hex.len() % 2 != 0 || hex.len() > 16 {
        return None;
    }
    let mut bytes = [0u8; 8];
    for (i, pair) in hex.chunks(2).enumerate() {
        bytes[i] = hex_byte(pair)?;
    }
    RawFrame::new(u16::try_from(j.id).ok()?, &bytes[..hex.len() / 2])
}

/// Reads one recording (all its parts, in order) into a [`Log`].
pub fn read(paths: &[PathBuf]) -> Result<Log, ReplayError> {
    let mut log = Log {
        format: Format::Mcap,
        files: paths.to_vec(),
        recipe: None,
        node: None,
        events: Vec::new(),
        outputs: Vec::new(),
        time_scale: 1.0,
        messages: 0,
        losses: Vec::new(),
    };
    for path in paths {
        let buf = super::read_bytes(path)?;
        let s = scan(&buf, path)?;
        if log.recipe.is_none()
            && let Some(m) = s.metadata.iter().find(|m| m.name == RECIPE_METADATA)
        {
            log.node = m.metadata.get("node").cloned();
            if let Some(r) = m.metadata.get("recipe").filter(|r| !r.is_empty()) {
                let recipe = RunRecipe::from_json(r)?;
                log.time_scale = recipe.time_scale;
                log.recipe = Some(recipe);
            }
        }
        let topic_of = |id: u16| s.channels.get(&id).map(|c| c.topic.as_str());
        let (mut rx, mut tx, mut tick) = (None, None, None);
        for (id, c) in &s.channels {
            match c.topic.as_str() {
                t if t == channels::CAN_RX.topic => rx = Some(*id),
                t if t == channels::CAN_TX.topic => tx = Some(*id),
                t if t == channels::TICKS.topic => tick = Some(*id),
                _ => {}
            }
        }
        for m in &s.messages {
            log.messages += 1;
            let at = Duration::from_nanos(m.log_time);
            let id = Some(m.channel_id);
            if id == rx {
                if let Some(frame) = frame_of(&m.data) {
                    log.events.push(Event::Rx { frame, at });
                }
            } else if id == tick {
                log.events.push(Event::Tick { now: at });
                log.outputs.push(TickOutputs::default());
            } else if id == tx {
                let (Some(f), Some(last)) = (frame_of(&m.data), log.outputs.last_mut()) else {
                    continue;
                };
                match f.id {
                    0x020 => last.setpoint = Some(f),
                    0x200 => last.status = Some(f),
                    _ => {}
                }
            } else if topic_of(m.channel_id).is_none() {
                return Err(bad(
                    path,
                    format!("message on unknown channel {}", m.channel_id),
                ));
            }
        }
        if let Some(l) = s.loss {
            log.losses.push((path.clone(), l));
        }
    }
    Ok(log)
}

/// What `--recover` wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Recovered {
    pub input: PathBuf,
    pub output: PathBuf,
    pub messages: u64,
    pub loss: Option<Loss>,
}

/// Writes everything readable in `input` into `output`, finished (summary, footer).
pub fn recover(input: &Path, output: &Path) -> Result<Recovered, ReplayError> {
    let buf = super::read_bytes(input)?;
    let s = scan(&buf, input)?;
    let file = std::fs::File::create(output).map_err(|source| ReplayError::Io {
        path: output.to_path_buf(),
        source,
    })?;
    let opts = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile("")
        .library(format!("benthic {} (recovered)", env!("CARGO_PKG_VERSION")));
    let mut w = mcap::Writer::with_options(std::io::BufWriter::new(file), opts)
        .map_err(|e| bad(output, e))?;
    for m in &s.metadata {
        w.write_metadata(m).map_err(|e| bad(output, e))?;
    }
    let mut schema_ids = BTreeMap::new();
    for (id, (h, data)) in &s.schemas {
        let new = w
            .add_schema(&h.name, &h.encoding, data)
            .map_err(|e| bad(output, e))?;
        schema_ids.insert(*id, new);
    }
    let mut channel_ids = BTreeMap::new();
    for (id, c) in &s.channels {
        let schema = schema_ids.get(&c.schema_id).copied().unwrap_or(0);
        let new = w
            .add_channel(schema, &c.topic, &c.message_encoding, &c.metadata)
            .map_err(|e| bad(output, e))?;
        channel_ids.insert(*id, new);
    }
    let mut n = 0u64;
    for m in &s.messages {
        let Some(&channel_id) = channel_ids.get(&m.channel_id) else {
            continue;
        };
        let header = records::MessageHeader {
            channel_id,
            sequence: m.sequence,
            log_time: m.log_time,
            publish_time: m.publish_time,
        };
        w.write_to_known_channel(&header, &m.data)
            .map_err(|e| bad(output, e))?;
        n += 1;
    }
    w.finish().map_err(|e| bad(output, e))?;
    Ok(Recovered {
        input: input.to_path_buf(),
        output: output.to_path_buf(),
        messages: n,
        loss: s.loss,
    })
}
