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

/// Everything readable in one file (messages only when collected by [`scan`]).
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

fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    let s = b.get(at..at + 8)?;
    let mut a = [0u8; 8];
    a.copy_from_slice(s);
    Some(u64::from_le_bytes(a))
}

/// A message record's body, parsed by hand (the hot path: ~300 000 messages per hour).
fn message_body(body: &[u8]) -> Option<RawMessage<'_>> {
    let channel_id = u16::from_le_bytes([*body.first()?, *body.get(1)?]);
    let sequence = u32::from_le_bytes(body.get(2..6)?.try_into().ok()?);
    Some(RawMessage {
        channel_id,
        sequence,
        log_time: u64_at(body, 6)?,
        publish_time: u64_at(body, 14)?,
        data: Cow::Borrowed(body.get(22..)?),
    })
}

/// Splits `buf` into (opcode, body) records; returns them and where the last complete one ends.
fn records_in(buf: &[u8]) -> (Vec<(u8, &[u8])>, usize) {
    let mut out = Vec::new();
    let mut off = 0usize;
    while buf.len() - off >= 9 {
        let Some(len) = u64_at(buf, off + 1) else {
            break;
        };
        let body_start = off + 9;
        let Some(end) = usize::try_from(len)
            .ok()
            .and_then(|l| body_start.checked_add(l))
            .filter(|&e| e <= buf.len())
        else {
            break;
        };
        out.push((buf[off], &buf[body_start..end]));
        off = end;
    }
    (out, off)
}

type OnMessage<'f> = dyn FnMut(&Scan<'_>, RawMessage<'_>) -> Result<(), ReplayError> + 'f;

fn parse<'b>(op: u8, b: &'b [u8], path: &Path) -> Result<Record<'b>, ReplayError> {
    if !super::mcap_bounds::lengths_fit(op, b) {
        return Err(bad(
            path,
            format!("record {op:#04x}: a length field runs past the record"),
        ));
    }
    mcap::read::parse_record(op, b).map_err(|e| bad(path, format!("record {op:#04x}: {e}")))
}

fn on_record(
    scan: &mut Scan<'_>,
    opcode: u8,
    body: &[u8],
    path: &Path,
    on_msg: &mut OnMessage<'_>,
) -> Result<Option<u64>, ReplayError> {
    match opcode {
        op::MESSAGE => {
            let m = message_body(body).ok_or_else(|| bad(path, "short message record"))?;
            let t = m.log_time;
            on_msg(scan, m)?;
            return Ok(Some(t));
        }
        op::SCHEMA => {
            if let Record::Schema { header, data } = parse(opcode, body, path)? {
                scan.schemas.insert(header.id, (header, data.into_owned()));
            }
        }
        op::CHANNEL => {
            if let Record::Channel(c) = parse(opcode, body, path)? {
                scan.channels.insert(c.id, c);
            }
        }
        op::METADATA => {
            if let Record::Metadata(m) = parse(opcode, body, path)? {
                scan.metadata.push(m);
            }
        }
        op::CHUNK => {
            let Record::Chunk { header, data } = parse(opcode, body, path)? else {
                return Ok(None);
            };
            let inner: Cow<'_, [u8]> = match header.compression.as_str() {
                "" => data,
                "zstd" => Cow::Owned(
                    super::mcap_bounds::decompress_zstd(&data, header.uncompressed_size)
                        .map_err(|e| bad(path, format!("damaged zstd chunk: {e}")))?,
                ),
                other => {
                    return Err(bad(
                        path,
                        format!("chunk compression {other:?} not supported"),
                    ));
                }
            };
            let (recs, end) = records_in(&inner);
            if end != inner.len() {
                return Err(bad(path, "damaged chunk: a record runs past its end"));
            }
            let mut last = None;
            for (op, b) in recs {
                if let Some(t) = on_record(scan, op, b, path, on_msg)? {
                    last = Some(last.map_or(t, |l: u64| l.max(t)));
                }
            }
            return Ok(last);
        }
        _ => {}
    }
    Ok(None)
}

/// Walks `buf` (one MCAP file) to its last complete top-level record, handing every message
/// to `on_msg` in file order (chunks decompressed).
pub fn scan_with<'a>(
    buf: &[u8],
    path: &Path,
    on_msg: &mut OnMessage<'_>,
) -> Result<Scan<'a>, ReplayError> {
    let body = buf
        .strip_prefix(mcap::MAGIC)
        .ok_or_else(|| bad(path, "no MCAP magic"))?;
    let mut s = Scan::default();
    let (recs, end) = records_in(body);
    let mut footer_at = None;
    let mut last_log = 0u64;
    for (i, (opcode, b)) in recs.iter().enumerate() {
        if *opcode == op::FOOTER {
            footer_at = Some(i);
            break;
        }
        if let Some(t) = on_record(&mut s, *opcode, b, path, on_msg)? {
            last_log = last_log.max(t);
        }
    }
    let complete = footer_at.is_some() && body[end..].starts_with(mcap::MAGIC);
    if !complete {
        s.loss = Some(Loss {
            unfinished: true,
            truncated_bytes: if footer_at.is_some() {
                0
            } else {
                (body.len() - end) as u64
            },
            last_message_s: Duration::from_nanos(last_log).as_secs_f64(),
        });
    }
    Ok(s)
}

/// [`scan_with`] collecting every message.
pub fn scan<'a>(buf: &[u8], path: &Path) -> Result<Scan<'a>, ReplayError> {
    let mut msgs: Vec<RawMessage<'a>> = Vec::new();
    let mut s = scan_with(buf, path, &mut |_, m| {
        msgs.push(RawMessage {
            data: Cow::Owned(m.data.into_owned()),
            ..m
        });
        Ok(())
    })?;
    s.messages = msgs;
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
    if !hex.len().is_multiple_of(2) || hex.len() > 16 {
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
    let mut log = empty_log(paths);
    for path in paths {
        let buf = super::read_bytes(path)?;
        read_part(&mut log, &buf, path)?;
    }
    Ok(log)
}

/// Parses one recording part held in memory (`origin` names it in errors): the reader path of
/// `benthic replay` without the file system, for tests and the fuzzer. Never panics on any
/// input; a damaged file is an error or a [`Loss`].
pub fn from_bytes(buf: &[u8], origin: &Path) -> Result<Log, ReplayError> {
    let mut log = empty_log(&[origin.to_path_buf()]);
    read_part(&mut log, buf, origin)?;
    Ok(log)
}

fn empty_log(paths: &[PathBuf]) -> Log {
    Log {
        format: Format::Mcap,
        files: paths.to_vec(),
        recipe: None,
        node: None,
        events: Vec::new(),
        outputs: Vec::new(),
        time_scale: 1.0,
        messages: 0,
        losses: Vec::new(),
    }
}

fn read_part(log: &mut Log, buf: &[u8], path: &Path) -> Result<(), ReplayError> {
    let mut ids: Option<[Option<u16>; 3]> = None;
    let (events, outputs, messages) = (&mut log.events, &mut log.outputs, &mut log.messages);
    let s = scan_with(buf, path, &mut |scan, m| {
        *messages += 1;
        // Channels come before their messages; look the three up once they are known.
        let [rx, tick, tx] = *ids.get_or_insert_with(|| {
            let id = |topic: &str| {
                scan.channels
                    .values()
                    .find(|c| c.topic == topic)
                    .map(|c| c.id)
            };
            [
                id(channels::CAN_RX.topic),
                id(channels::TICKS.topic),
                id(channels::CAN_TX.topic),
            ]
        });
        let at = Duration::from_nanos(m.log_time);
        let id = Some(m.channel_id);
        if id == rx {
            if let Some(frame) = frame_of(&m.data) {
                events.push(Event::Rx { frame, at });
            }
        } else if id == tick {
            events.push(Event::Tick { now: at });
            outputs.push(TickOutputs::default());
        } else if id == tx
            && let (Some(f), Some(last)) = (frame_of(&m.data), outputs.last_mut())
        {
            match f.id {
                0x020 => last.setpoint = Some(f),
                0x200 => last.status = Some(f),
                _ => {}
            }
        } else if !scan.channels.contains_key(&m.channel_id) {
            return Err(bad(
                path,
                format!("message on unknown channel {}", m.channel_id),
            ));
        }
        Ok(())
    })?;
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
    if let Some(l) = s.loss {
        log.losses.push((path.to_path_buf(), l));
    }
    Ok(())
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
