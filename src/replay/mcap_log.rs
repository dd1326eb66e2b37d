//! Reading benthic's MCAP recordings, tolerant of a killed writer: the top-level records are
//! walked by their length prefixes up to the last complete one (a chunk cut off mid-write and
//! everything after it is discarded and reported as [`Loss`]), chunks are decompressed, and the
//! messages of `/can/rx`, `/supervisor/tick` and `/can/tx` become the replay's events. `recover`
//! writes the readable part into a new, properly finished file.

use super::{Event, Format, Log, Loss, ReplayError, TickOutputs};
use crate::fsio::Replace;
use crate::node::recipe::RunRecipe;
use crate::record::channels;
use crate::record::mcap_sink::RECIPE_METADATA;
use crate::wire::frame::RawFrame;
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

/// (opcode, body, offset of the record in its buffer).
type RecordAt<'a> = (u8, &'a [u8], usize);

/// Splits `buf` into records; returns them and where the last complete one ends.
fn records_in(buf: &[u8]) -> (Vec<RecordAt<'_>>, usize) {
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
        out.push((buf[off], &buf[body_start..end], off));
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

/// Where a record sits: its byte offset in the file, or inside the chunk at that offset.
#[derive(Debug, Clone, Copy)]
enum At {
    File(usize),
    InChunk { chunk: usize },
}

impl std::fmt::Display for At {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            At::File(o) => write!(f, "byte {o}"),
            At::InChunk { chunk } => write!(f, "the chunk at byte {chunk}"),
        }
    }
}

fn on_record(
    scan: &mut Scan<'_>,
    opcode: u8,
    body: &[u8],
    at: At,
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
            let At::File(chunk_at) = at else {
                // MCAP forbids it; refusing it also keeps the walk flat (no recursion).
                return Err(bad(path, format!("{at}: a chunk inside a chunk")));
            };
            let Record::Chunk { header, data } = parse(opcode, body, path)? else {
                return Ok(None);
            };
            let inner: Cow<'_, [u8]> = match header.compression.as_str() {
                "" => data,
                "zstd" => Cow::Owned(
                    super::mcap_bounds::decompress_zstd(&data, header.uncompressed_size).map_err(
                        |e| {
                            bad(
                                path,
                                format!("chunk at byte {chunk_at}: damaged zstd data: {e}"),
                            )
                        },
                    )?,
                ),
                other => {
                    return Err(bad(
                        path,
                        format!("chunk compression {other:?} not supported"),
                    ));
                }
            };
            // 0: the writer did not compute one.
            if header.uncompressed_crc != 0 {
                let crc = crc32fast::hash(&inner);
                if crc != header.uncompressed_crc {
                    return Err(bad(
                        path,
                        format!(
                            "chunk at byte {chunk_at}: CRC mismatch (computed {crc:#010x}, recorded {:#010x}): the file is damaged",
                            header.uncompressed_crc
                        ),
                    ));
                }
            }
            let (recs, end) = records_in(&inner);
            if end != inner.len() {
                return Err(bad(
                    path,
                    format!("chunk at byte {chunk_at}: a record runs past the chunk's end"),
                ));
            }
            let mut last = None;
            let inside = At::InChunk { chunk: chunk_at };
            for (op, b, _) in recs {
                if let Some(t) = on_record(scan, op, b, inside, path, on_msg)? {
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
/// to `on_msg` in file order (chunks decompressed). Every CRC the writer stored is verified:
/// each chunk's, the data section's (in Data End) and the summary's (in the footer); a
/// mismatch is an error naming the offset. A file that ends in the closing magic but whose
/// records do not walk to its footer is damaged, not cut short by a killed writer.
pub fn scan_with<'a>(
    buf: &[u8],
    path: &Path,
    on_msg: &mut OnMessage<'_>,
) -> Result<Scan<'a>, ReplayError> {
    walk(buf, path, on_msg, None)
}

/// [`scan_with`], or with `salvage` given: a damaged record (a chunk whose CRC or data does not
/// verify, a section CRC mismatch) is skipped and its error pushed there, and the walk goes on.
fn walk<'a>(
    buf: &[u8],
    path: &Path,
    on_msg: &mut OnMessage<'_>,
    mut salvage: Option<&mut Vec<String>>,
) -> Result<Scan<'a>, ReplayError> {
    let mut fail = |e: ReplayError| match salvage.as_deref_mut() {
        Some(skipped) => {
            skipped.push(e.to_string());
            Ok(())
        }
        None => Err(e),
    };
    let magic = mcap::MAGIC.len();
    let body = buf
        .strip_prefix(mcap::MAGIC)
        .ok_or_else(|| bad(path, "no MCAP magic"))?;
    let mut s = Scan::default();
    let (recs, end) = records_in(body);
    let mut footer_at = None;
    let mut last_log = 0u64;
    for (i, &(opcode, b, off)) in recs.iter().enumerate() {
        let at = magic + off;
        match opcode {
            op::FOOTER => {
                check_summary_crc(buf, b, at, path).or_else(&mut fail)?;
                footer_at = Some(i);
                break;
            }
            op::DATA_END => check_data_crc(buf, b, at, path).or_else(&mut fail)?,
            _ => {}
        }
        match on_record(&mut s, opcode, b, At::File(at), path, on_msg) {
            Ok(Some(t)) => last_log = last_log.max(t),
            Ok(None) => {}
            Err(e) => fail(e)?,
        }
    }
    let closed = body[end..].ends_with(mcap::MAGIC);
    if footer_at.is_none() && closed && body.len() - end > magic {
        fail(bad(
            path,
            format!(
                "damaged record at byte {}: its length runs past the end of the file, which is finished (closing magic present)",
                magic + end
            ),
        ))?;
    }
    if footer_at.is_some() && !body[end..].starts_with(mcap::MAGIC) {
        // A killed writer never leaves a whole footer: what follows it was damaged.
        fail(bad(
            path,
            format!(
                "the footer is not followed by the closing magic at byte {}: the file is damaged",
                magic + end
            ),
        ))?;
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

/// Data End holds the CRC of every byte before it (0: not computed).
fn check_data_crc(buf: &[u8], body: &[u8], at: usize, path: &Path) -> Result<(), ReplayError> {
    let recorded = body
        .get(..4)
        .map_or(0, |b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]));
    if recorded == 0 {
        return Ok(());
    }
    let crc = crc32fast::hash(&buf[..at]);
    if crc != recorded {
        return Err(bad(
            path,
            format!(
                "data section CRC mismatch (computed {crc:#010x}, recorded {recorded:#010x} at byte {at}): the file is damaged"
            ),
        ));
    }
    Ok(())
}

/// The footer's CRC covers the summary section (from `summary_start`, or the footer itself when
/// there is none) through the footer's `summary_offset_start` (0: not computed).
fn check_summary_crc(buf: &[u8], body: &[u8], at: usize, path: &Path) -> Result<(), ReplayError> {
    let (Some(start), Some(crc_bytes)) = (u64_at(body, 0), body.get(16..20)) else {
        return Err(bad(path, format!("footer at byte {at}: too short")));
    };
    let recorded = u32::from_le_bytes([crc_bytes[0], crc_bytes[1], crc_bytes[2], crc_bytes[3]]);
    if recorded == 0 {
        return Ok(());
    }
    // Through summary_offset_start: the record's 9-byte header and two u64 fields.
    let covered_end = at + 9 + 16;
    let from = match usize::try_from(start) {
        Ok(0) => at,
        Ok(s) if s <= at => s,
        _ => {
            return Err(bad(
                path,
                format!("footer at byte {at}: summary_start {start} is past the footer"),
            ));
        }
    };
    let crc = crc32fast::hash(&buf[from..covered_end]);
    if crc != recorded {
        return Err(bad(
            path,
            format!(
                "summary CRC mismatch (computed {crc:#010x}, recorded {recorded:#010x} in the footer at byte {at}): the file is damaged"
            ),
        ));
    }
    Ok(())
}

/// [`scan`] keeping what verifies: damaged records are skipped, their errors returned.
pub fn scan_salvage<'a>(buf: &[u8], path: &Path) -> Result<(Scan<'a>, Vec<String>), ReplayError> {
    let mut msgs: Vec<RawMessage<'a>> = Vec::new();
    let mut skipped = Vec::new();
    let mut s = walk(
        buf,
        path,
        &mut |_, m| {
            msgs.push(RawMessage {
                data: Cow::Owned(m.data.into_owned()),
                ..m
            });
            Ok(())
        },
        Some(&mut skipped),
    )?;
    s.messages = msgs;
    Ok((s, skipped))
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

/// Which run a part belongs to and its number in it, from its `benthic.recipe` metadata
/// (`run`, or `started_unix_ns` in recordings made before parts carried a run id).
#[derive(Debug, Clone, PartialEq, Eq)]
struct PartId {
    run: Option<String>,
    part: Option<u32>,
}

fn part_id(s: &Scan<'_>) -> PartId {
    let m = s.metadata.iter().find(|m| m.name == RECIPE_METADATA);
    let get = |k: &str| m.and_then(|m| m.metadata.get(k)).cloned();
    PartId {
        run: get("run").or_else(|| get("started_unix_ns")),
        part: get("part").and_then(|p| p.parse().ok()),
    }
}

/// Reads one recording from the parts given, in order: each must be the next part of the same
/// run as the first (an error otherwise: files of two runs are not one log).
pub fn read(paths: &[PathBuf]) -> Result<Log, ReplayError> {
    let mut log = empty_log(paths);
    let mut first: Option<PartId> = None;
    for (i, path) in paths.iter().enumerate() {
        let buf = super::read_bytes(path)?;
        let id = read_part(&mut log, &buf, path)?;
        let first = first.get_or_insert_with(|| id.clone());
        if i > 0 && !follows(first, &id, i) {
            return Err(bad(
                path,
                format!(
                    "not part {i} of the run in {} (run {:?} part {:?}, expected run {:?} part {i})",
                    paths[0].display(),
                    id.run,
                    id.part,
                    first.run
                ),
            ));
        }
    }
    Ok(log)
}

fn follows(first: &PartId, id: &PartId, i: usize) -> bool {
    id.run.is_some() && id.run == first.run && id.part.map(|p| p as usize) == Some(i)
}

/// Reads the recording `first` and the rotated parts after it (`a-0001.mcap`, …) that belong to
/// its run; the first part that does not (a stale file of an older run under the same name)
/// ends the recording, with a warning naming it.
pub fn read_run(first: &Path) -> Result<Log, ReplayError> {
    let mut paths = vec![first.to_path_buf()];
    let mut log = empty_log(&paths);
    let buf = super::read_bytes(first)?;
    let head = read_part(&mut log, &buf, first)?;
    for (i, path) in super::following_parts(first).into_iter().enumerate() {
        let buf = super::read_bytes(&path)?;
        let mut part = empty_log(std::slice::from_ref(&path));
        let id = read_part(&mut part, &buf, &path)?;
        if !follows(&head, &id, i + 1) {
            tracing::warn!(
                "{} is not part {} of this run (run {:?} part {:?}): not read, nor any part after it",
                path.display(),
                i + 1,
                id.run,
                id.part
            );
            break;
        }
        log.events.append(&mut part.events);
        log.outputs.append(&mut part.outputs);
        log.messages += part.messages;
        log.losses.append(&mut part.losses);
        paths.push(path);
    }
    log.files = paths;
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

fn read_part(log: &mut Log, buf: &[u8], path: &Path) -> Result<PartId, ReplayError> {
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
            let recipe = RunRecipe::from_json(r).map_err(|e| bad(path, e))?;
            log.time_scale = recipe.time_scale;
            log.recipe = Some(recipe);
        }
    }
    let id = part_id(&s);
    if let Some(l) = s.loss {
        log.losses.push((path.to_path_buf(), l));
    }
    Ok(id)
}

/// What `--recover` wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Recovered {
    pub input: PathBuf,
    pub output: PathBuf,
    pub messages: u64,
    pub loss: Option<Loss>,
    /// Damaged records left out (each error, with its offset).
    pub skipped: Vec<String>,
}

/// Writes everything readable in `input` into `output`, finished (summary, footer): into an
/// exclusively created temporary file beside `output`, renamed into place when complete (an
/// existing `output` only with [`Replace::Allowed`]).
pub fn recover(input: &Path, output: &Path, replace: Replace) -> Result<Recovered, ReplayError> {
    let buf = super::read_bytes(input)?;
    let (s, skipped) = scan_salvage(&buf, input)?;
    for e in &skipped {
        tracing::warn!(error = %e, "recover: skipped a damaged record");
    }
    let io_err = |source| ReplayError::Io {
        path: output.to_path_buf(),
        source,
    };
    if replace == Replace::Never && std::fs::symlink_metadata(output).is_ok() {
        return Err(crate::fsio::FsError::Exists {
            path: output.to_path_buf(),
        }
        .into());
    }
    let dir = match output.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let mut tmp = tempfile::Builder::new()
        .prefix(".benthic-")
        .suffix(".tmp")
        .tempfile_in(dir)
        .map_err(io_err)?;
    let n = write_recovered(&s, tmp.as_file_mut(), output)?;
    tmp.as_file().sync_all().map_err(io_err)?;
    let persisted = match replace {
        Replace::Allowed => tmp.persist(output).map(drop),
        Replace::Never => tmp.persist_noclobber(output).map(drop),
    };
    persisted.map_err(|e| io_err(e.error))?;
    Ok(Recovered {
        input: input.to_path_buf(),
        output: output.to_path_buf(),
        messages: n,
        loss: s.loss,
        skipped,
    })
}

fn write_recovered(
    s: &Scan<'_>,
    file: &mut std::fs::File,
    output: &Path,
) -> Result<u64, ReplayError> {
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
    Ok(n)
}
