//! The `candump -l` log format of can-utils (also python-can's `.log`): one frame per line,
//! `(SECONDS.MICROSECONDS) IFACE ID#DATA`, pure parse and format (no files here).
//!
//! Ids: 3 hex digits for an 11-bit id, 8 for a 29-bit one; an 8-digit id with bit 0x20000000
//! (`CAN_ERR_FLAG`) set is an error frame whose low bits are the error class. Data: hex byte pairs
//! (`.` separators are accepted); `R` (optionally followed by a DLC digit) is a remote frame.
//! An optional trailing `R`/`T` token (receive/transmit, written by newer can-utils with `-x`)
//! is kept. CAN FD lines (`ID##FDATA`) and the `_DLC` suffix are refused with a clear error.

use crate::wire::frame::RawFrame;
use std::fmt;
use std::time::Duration;
use thiserror::Error;

/// `CAN_ERR_FLAG` of `linux/can.h`: marks an error frame's id.
pub const ERR_FLAG: u32 = 0x2000_0000;
/// Largest 29-bit id.
pub const MAX_EXTENDED_ID: u32 = 0x1FFF_FFFF;

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CandumpError {
    #[error("line {line}: expected `(SECONDS.MICROSECONDS) IFACE ID#DATA`, got {text:?}")]
    Shape { line: usize, text: String },
    #[error("line {line}: bad timestamp {text:?}; expected e.g. (1436509052.249713)")]
    Timestamp { line: usize, text: String },
    #[error("line {line}: bad CAN id {text:?}; expected 3 hex digits (11-bit) or 8 (29-bit)")]
    Id { line: usize, text: String },
    #[error("line {line}: bad data {text:?}; expected up to 8 hex byte pairs or R[DLC]")]
    Data { line: usize, text: String },
    #[error("line {line}: CAN FD frames are not supported")]
    Fd { line: usize },
    #[error(
        "line {line}: bad interface name {text:?}; expected 1–15 printable characters without '/'"
    )]
    Iface { line: usize, text: String },
}

/// What kind of frame a line carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FrameKind {
    Data,
    /// Remote transmission request: `len` is the requested DLC, no data.
    Remote,
    /// Error frame: `id` holds the error class bits (without `ERR_FLAG`).
    Error,
}

/// Direction marker some writers append.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Direction {
    Rx,
    Tx,
}

/// One classic CAN frame as candump sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct LogFrame {
    /// 11- or 29-bit id; for an error frame the class bits.
    pub id: u32,
    pub extended: bool,
    pub kind: FrameKind,
    pub len: u8,
    /// Bytes at `len..` are zero.
    pub data: [u8; 8],
}

impl LogFrame {
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len.min(8))]
    }

    /// A standard data frame of benthic's contract; `None` for anything else.
    pub fn to_raw(&self) -> Option<RawFrame> {
        if self.kind != FrameKind::Data || self.extended {
            return None;
        }
        let id = u16::try_from(self.id).ok()?;
        RawFrame::new(id, self.payload())
    }

    pub fn from_raw(f: &RawFrame) -> Self {
        Self {
            id: u32::from(f.id),
            extended: false,
            kind: FrameKind::Data,
            len: f.len.min(8),
            data: f.data,
        }
    }
}

/// One line of a log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogLine {
    /// Time stamp as written (usually wall time since the Unix epoch), microsecond resolution.
    pub time: Duration,
    pub iface: String,
    pub frame: LogFrame,
    pub dir: Option<Direction>,
}

fn hex_val(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'a'..=b'f' => Some(c - b'a' + 10),
        b'A'..=b'F' => Some(c - b'A' + 10),
        _ => None,
    }
}

fn parse_time(t: &str, line: usize) -> Result<Duration, CandumpError> {
    let err = || CandumpError::Timestamp {
        line,
        text: t.to_string(),
    };
    let inner = t
        .strip_prefix('(')
        .and_then(|s| s.strip_suffix(')'))
        .ok_or_else(err)?;
    let (sec, frac) = inner.split_once('.').ok_or_else(err)?;
    if sec.is_empty()
        || frac.is_empty()
        || frac.len() > 9
        || !sec.bytes().all(|b| b.is_ascii_digit())
        || !frac.bytes().all(|b| b.is_ascii_digit())
    {
        return Err(err());
    }
    let secs: u64 = sec.parse().map_err(|_| err())?;
    // Microsecond resolution, as candump writes it: further digits (other writers' nanoseconds)
    // are cut off, so that a parsed line prints back to the same time stamp.
    let micro = &frac[..frac.len().min(6)];
    let mut micros: u32 = micro.parse().map_err(|_| err())?;
    for _ in micro.len()..6 {
        micros *= 10;
    }
    Ok(Duration::new(secs, micros * 1000))
}

fn parse_frame(s: &str, line: usize) -> Result<LogFrame, CandumpError> {
    let (id_s, rest) = s.split_once('#').ok_or_else(|| CandumpError::Shape {
        line,
        text: s.to_string(),
    })?;
    if rest.starts_with('#') {
        return Err(CandumpError::Fd { line });
    }
    let id_err = || CandumpError::Id {
        line,
        text: id_s.to_string(),
    };
    if !(id_s.len() == 3 || id_s.len() == 8) || !id_s.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(id_err());
    }
    let raw = u32::from_str_radix(id_s, 16).map_err(|_| id_err())?;
    let extended = id_s.len() == 8;
    // Bits above the error flag (RTR, EFF flags of `can_id`) are never printed by candump.
    if raw > (ERR_FLAG | MAX_EXTENDED_ID) {
        return Err(id_err());
    }
    let (kind, id) = if extended && raw & ERR_FLAG != 0 {
        (FrameKind::Error, raw & MAX_EXTENDED_ID)
    } else if extended {
        (FrameKind::Data, raw)
    } else {
        if raw > 0x7FF {
            return Err(id_err());
        }
        (FrameKind::Data, raw)
    };
    let data_err = || CandumpError::Data {
        line,
        text: rest.to_string(),
    };
    let mut data = [0u8; 8];
    if let Some(dlc) = rest.strip_prefix(['R', 'r']) {
        if kind == FrameKind::Error {
            return Err(data_err());
        }
        let len = match dlc.as_bytes() {
            [] => 0,
            [d] if d.is_ascii_digit() && *d <= b'8' => d - b'0',
            _ => return Err(data_err()),
        };
        return Ok(LogFrame {
            id,
            extended,
            kind: FrameKind::Remote,
            len,
            data,
        });
    }
    if rest.contains('_') {
        return Err(data_err());
    }
    let mut len = 0usize;
    let mut digits = rest.bytes().filter(|&b| b != b'.');
    while let Some(hi) = digits.next() {
        let lo = digits.next().ok_or_else(data_err)?;
        let (Some(h), Some(l)) = (hex_val(hi), hex_val(lo)) else {
            return Err(data_err());
        };
        if len == 8 {
            return Err(data_err());
        }
        data[len] = (h << 4) | l;
        len += 1;
    }
    Ok(LogFrame {
        id,
        extended,
        kind,
        len: len as u8,
        data,
    })
}

/// Parses one line (`line` is its 1-based number, for errors). Blank lines and `#` comments
/// give `Ok(None)`.
pub fn parse_line(text: &str, line: usize) -> Result<Option<LogLine>, CandumpError> {
    let t = text.trim();
    if t.is_empty() || t.starts_with('#') {
        return Ok(None);
    }
    let mut parts = t.split_ascii_whitespace();
    let shape = || CandumpError::Shape {
        line,
        text: t.to_string(),
    };
    let (Some(ts), Some(iface), Some(frame)) = (parts.next(), parts.next(), parts.next()) else {
        return Err(shape());
    };
    let dir = match parts.next() {
        None => None,
        Some("R") => Some(Direction::Rx),
        Some("T") => Some(Direction::Tx),
        Some(_) => return Err(shape()),
    };
    if parts.next().is_some() {
        return Err(shape());
    }
    // Linux interface names: at most IFNAMSIZ − 1 = 15 bytes, no '/', no whitespace.
    if iface.len() > 15 || !iface.bytes().all(|b| b.is_ascii_graphic() && b != b'/') {
        return Err(CandumpError::Iface {
            line,
            text: iface.to_string(),
        });
    }
    Ok(Some(LogLine {
        time: parse_time(ts, line)?,
        iface: iface.to_string(),
        frame: parse_frame(frame, line)?,
        dir,
    }))
}

/// Every line of a log; the first error ends the parse.
pub fn parse_log(text: &str) -> Result<Vec<LogLine>, CandumpError> {
    let mut out = Vec::new();
    for (i, l) in text.lines().enumerate() {
        if let Some(x) = parse_line(l, i + 1)? {
            out.push(x);
        }
    }
    Ok(out)
}

/// `ID#DATA` as candump writes it.
impl fmt::Display for LogFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.kind {
            FrameKind::Error => write!(f, "{:08X}#", (self.id & MAX_EXTENDED_ID) | ERR_FLAG)?,
            _ if self.extended => write!(f, "{:08X}#", self.id & MAX_EXTENDED_ID)?,
            _ => write!(f, "{:03X}#", self.id & 0x7FF)?,
        }
        if self.kind == FrameKind::Remote {
            return if self.len > 0 {
                write!(f, "R{}", self.len.min(8))
            } else {
                write!(f, "R")
            };
        }
        for b in self.payload() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

/// The line (without newline) as `candump -l` writes it: microsecond time stamp.
impl fmt::Display for LogLine {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "({}.{:06}) {} {}",
            self.time.as_secs(),
            self.time.subsec_micros(),
            self.iface,
            self.frame
        )?;
        match self.dir {
            Some(Direction::Rx) => write!(f, " R"),
            Some(Direction::Tx) => write!(f, " T"),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
#[path = "candump_tests.rs"]
mod tests;
