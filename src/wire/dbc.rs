//! The CAN contract: `can_dbc/benthic.dbc` parsed at run time into a [`Codec`] (message id →
//! signal layout and scaling); the raw/physical conversion itself is in `signal.rs`.
//!
//! Why run-time parsing with `can-dbc` rather than `dbc-codegen` at build time: the DBC stays the
//! single source of the bit layouts and is checked against what the Rust side expects each time a
//! codec is built (names, 11-bit ids, byte order, ranges on the scaling grid, counter/CRC shape,
//! value tables), so an edited DBC fails loudly with a typed error instead of silently generating
//! different code. The same code path accepts a DBC given at run time (`from_dbc_str`) for a test
//! bench. `dbc-codegen`'s setters truncate instead of rounding and carry physical values as f32
//! (can_dbc/benthic.dbc); here conversion is f64 and rounds to the nearest raw value. The cost is one parse
//! at start-up (the embedded file is 8.8 kB) and a table lookup per frame.
//!
//! Scope, deliberately narrow: classic CAN (DLC ≤ 8), standard ids, little-endian integer signals
//! of 1..=32 bits, no multiplexing. Anything else in the DBC is rejected, not half-supported.

use crate::wire::frame::RawFrame;
use crate::wire::signal::SignalSpec;
use can_dbc::{
    AttributeValue, ByteOrder, Dbc, MessageId, MultiplexIndicator, NumericValue, Signal,
    SignalExtendedValueType, ValueType,
};
use checks::{check_authentication, check_protection, check_value_tables};
use std::time::Duration;

mod checks;

/// The contract shipped with benthic.
pub const EMBEDDED_DBC: &str = include_str!("../../can_dbc/benthic.dbc");

/// Largest standard (11-bit) identifier.
pub const MAX_STANDARD_ID: u16 = 0x7FF;

const GRID_TOLERANCE_RAW: f64 = 1e-4;

/// Errors building a [`Codec`] from DBC text. `origin` names the file or "embedded".
#[derive(Debug, thiserror::Error)]
pub enum DbcError {
    #[error("{origin}: DBC does not parse: {source}")]
    Parse {
        origin: String,
        #[source]
        source: can_dbc::DbcError,
    },
    #[error("{origin}: message {message} is missing")]
    MissingMessage {
        origin: String,
        message: &'static str,
    },
    #[error("{origin}: message {message} (id {id:#x}) is not part of benthic's contract")]
    UnexpectedMessage {
        origin: String,
        message: String,
        id: u32,
    },
    #[error(
        "{origin}: message {message} has id {id:#x}; allowed: standard 11-bit ids 0x000..=0x7FF"
    )]
    BadId {
        origin: String,
        message: &'static str,
        id: u32,
    },
    #[error("{origin}: messages {first} and {second} share id {id:#x}")]
    DuplicateId {
        origin: String,
        id: u16,
        first: String,
        second: String,
    },
    #[error("{origin}: message {message} has DLC {dlc}; allowed 1..=8 (classic CAN)")]
    BadDlc {
        origin: String,
        message: &'static str,
        dlc: u64,
    },
    #[error("{origin}: {message}.{signal} is missing")]
    MissingSignal {
        origin: String,
        message: &'static str,
        signal: &'static str,
    },
    #[error("{origin}: {message}.{signal} is not part of benthic's contract")]
    UnexpectedSignal {
        origin: String,
        message: &'static str,
        signal: String,
    },
    #[error("{origin}: {message}.{signal}: {what} is not supported")]
    Unsupported {
        origin: String,
        message: &'static str,
        signal: &'static str,
        what: &'static str,
    },
    #[error("{origin}: {message}.{signal} bits {start_bit}..{end_bit} do not fit DLC {dlc}")]
    OutsideFrame {
        origin: String,
        message: &'static str,
        signal: &'static str,
        start_bit: u64,
        end_bit: u64,
        dlc: u8,
    },
    #[error("{origin}: {message}.{signal} overlaps another signal")]
    Overlap {
        origin: String,
        message: &'static str,
        signal: &'static str,
    },
    #[error(
        "{origin}: {message}.{signal} has factor {factor} offset {offset}; need a finite factor > 0 and a finite offset"
    )]
    BadScaling {
        origin: String,
        message: &'static str,
        signal: &'static str,
        factor: f64,
        offset: f64,
    },
    #[error("{origin}: {message}.{signal} range [{min}|{max}] is unusable: {reason}")]
    BadRange {
        origin: String,
        message: &'static str,
        signal: &'static str,
        min: f64,
        max: f64,
        reason: &'static str,
    },
    #[error("{origin}: {message}.{signal}: {reason}")]
    BadProtection {
        origin: String,
        message: &'static str,
        signal: &'static str,
        reason: &'static str,
    },
    #[error(
        "{origin}: {message}.{signal} value table: value {value} must be \"{expected}\", found {found:?}"
    )]
    ValueTable {
        origin: String,
        message: &'static str,
        signal: &'static str,
        value: i64,
        expected: &'static str,
        found: Option<String>,
    },
}

/// The messages of benthic's contract (docs/can.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MessageKind {
    SurfaceCommand = 0,
    MotorSetpoint = 1,
    TrackEncoderLeft = 2,
    TrackEncoderRight = 3,
    InsAttitude = 4,
    InsPosition = 5,
    UsblFix = 6,
    SupervisorStatus = 7,
    MissionProgress = 8,
}

const KIND_COUNT: usize = 9;

impl MessageKind {
    pub const ALL: [MessageKind; KIND_COUNT] = [
        Self::SurfaceCommand,
        Self::MotorSetpoint,
        Self::TrackEncoderLeft,
        Self::TrackEncoderRight,
        Self::InsAttitude,
        Self::InsPosition,
        Self::UsblFix,
        Self::SupervisorStatus,
        Self::MissionProgress,
    ];

    /// The `BO_` name in the DBC.
    pub fn dbc_name(self) -> &'static str {
        match self {
            Self::SurfaceCommand => "SurfaceCommand",
            Self::MotorSetpoint => "MotorSetpoint",
            Self::TrackEncoderLeft => "TrackEncoderLeft",
            Self::TrackEncoderRight => "TrackEncoderRight",
            Self::InsAttitude => "InsAttitude",
            Self::InsPosition => "InsPosition",
            Self::UsblFix => "UsblFix",
            Self::SupervisorStatus => "SupervisorStatus",
            Self::MissionProgress => "MissionProgress",
        }
    }

    /// The message's signals; [`MessageSpec::signals`] is in this order, and the typed layer
    /// (`frame.rs`) passes values positionally in this order.
    pub fn signal_names(self) -> &'static [&'static str] {
        match self {
            Self::SurfaceCommand => &["ModeRequest", "EStop", "ClearEStop", "Freshness", "Mac"],
            Self::MotorSetpoint => &["LeftSetpoint", "RightSetpoint", "Counter", "Enable", "Crc"],
            Self::TrackEncoderLeft | Self::TrackEncoderRight => &["WheelSpeed", "Ticks"],
            Self::InsAttitude => &["Heading", "YawRate", "Roll", "Pitch", "HeadingSigma"],
            Self::InsPosition | Self::UsblFix => &["East", "North", "Sigma", "Age"],
            Self::SupervisorStatus => &["Mode", "Faults", "LateralDeviation", "SolveTime", "Cycle"],
            Self::MissionProgress => &[
                "Progress",
                "RouteLength",
                "ResumeState",
                "SegmentsCompleted",
            ],
        }
    }

    /// Carries `Counter` (4 bits) and `Crc` (CRC-8, byte-aligned). SurfaceCommand is
    /// authenticated instead (`Freshness`, `Mac`: `crate::auth`).
    pub fn is_protected(self) -> bool {
        matches!(self, Self::MotorSetpoint)
    }
}

/// One message's layout, from the DBC.
#[derive(Debug, Clone, PartialEq)]
pub struct MessageSpec {
    pub kind: MessageKind,
    pub id: u16,
    pub dlc: u8,
    /// `GenMsgCycleTime`; `None` for event-driven messages (0 in the DBC).
    pub cycle_time: Option<Duration>,
    pub transmitter: Option<String>,
    /// In [`MessageKind::signal_names`] order.
    pub signals: Vec<SignalSpec>,
    /// Byte index of the CRC for protected messages.
    pub crc_byte: Option<usize>,
}

/// The parsed contract: typed encode/decode is in `frame.rs`.
#[derive(Debug)]
pub struct Codec {
    origin: String,
    messages: [MessageSpec; KIND_COUNT],
    pub(crate) counters: crate::wire::frame::Counters,
}

/// A clone decodes the same contract with its own reject counters, starting at zero (parsing
/// the DBC again costs ~1 ms; tests and the fuzzer build many cores).
impl Clone for Codec {
    fn clone(&self) -> Self {
        Self {
            origin: self.origin.clone(),
            messages: self.messages.clone(),
            counters: crate::wire::frame::Counters::default(),
        }
    }
}

impl Codec {
    /// The DBC shipped in `can_dbc/benthic.dbc`.
    pub fn embedded() -> Result<Self, DbcError> {
        Self::from_dbc_str(EMBEDDED_DBC, "embedded benthic.dbc")
    }

    /// Parses and checks `text`; `origin` (e.g. a path) is carried into every error.
    pub fn from_dbc_str(text: &str, origin: &str) -> Result<Self, DbcError> {
        let dbc = Dbc::try_from(text).map_err(|source| DbcError::Parse {
            origin: origin.to_string(),
            source,
        })?;
        let mut specs = Vec::with_capacity(KIND_COUNT);
        for kind in MessageKind::ALL {
            specs.push(message_spec(&dbc, origin, kind)?);
        }
        for m in &dbc.messages {
            if !MessageKind::ALL.iter().any(|k| k.dbc_name() == m.name) {
                return Err(DbcError::UnexpectedMessage {
                    origin: origin.to_string(),
                    message: m.name.clone(),
                    id: m.id.raw(),
                });
            }
        }
        for (i, a) in specs.iter().enumerate() {
            if let Some(b) = specs[i + 1..].iter().find(|b| b.id == a.id) {
                return Err(DbcError::DuplicateId {
                    origin: origin.to_string(),
                    id: a.id,
                    first: a.kind.dbc_name().to_string(),
                    second: b.kind.dbc_name().to_string(),
                });
            }
        }
        check_value_tables(&dbc, origin, &specs)?;
        let messages: [MessageSpec; KIND_COUNT] =
            specs
                .try_into()
                .map_err(|_: Vec<MessageSpec>| DbcError::MissingMessage {
                    origin: origin.to_string(),
                    message: "(message count)",
                })?;
        Ok(Self {
            origin: origin.to_string(),
            messages,
            counters: Default::default(),
        })
    }

    pub fn origin(&self) -> &str {
        &self.origin
    }

    /// `f` with the status frame's `SolveTime` signal (and its CRC byte, if the contract
    /// protects the status) zeroed; any other frame unchanged. The solve time is the one output
    /// of a tick that is a wall-clock measurement: replay compares the rest bit for bit.
    pub fn without_solve_time(&self, f: &RawFrame) -> RawFrame {
        let m = self.message(MessageKind::SupervisorStatus);
        let mut out = *f;
        if f.id == m.id {
            if let Some(s) = m.signals.iter().find(|s| s.name == "SolveTime") {
                s.insert(&mut out.data, 0);
            }
            if let Some(b) = m.crc_byte.filter(|b| *b < out.data.len()) {
                out.data[b] = 0;
            }
        }
        out
    }

    pub fn message(&self, kind: MessageKind) -> &MessageSpec {
        &self.messages[kind as usize]
    }

    pub fn messages(&self) -> &[MessageSpec] {
        &self.messages
    }

    /// The message with this 11-bit id, if it is part of the contract.
    pub fn kind_of(&self, id: u16) -> Option<MessageKind> {
        self.messages.iter().find(|m| m.id == id).map(|m| m.kind)
    }
}

fn find_message<'a>(
    dbc: &'a Dbc,
    origin: &str,
    kind: MessageKind,
) -> Result<&'a can_dbc::Message, DbcError> {
    dbc.messages
        .iter()
        .find(|m| m.name == kind.dbc_name())
        .ok_or_else(|| DbcError::MissingMessage {
            origin: origin.to_string(),
            message: kind.dbc_name(),
        })
}

fn message_spec(dbc: &Dbc, origin: &str, kind: MessageKind) -> Result<MessageSpec, DbcError> {
    let name = kind.dbc_name();
    let m = find_message(dbc, origin, kind)?;
    let id = match m.id {
        MessageId::Standard(id) if id <= MAX_STANDARD_ID => id,
        other => {
            return Err(DbcError::BadId {
                origin: origin.to_string(),
                message: name,
                id: other.raw(),
            });
        }
    };
    let dlc = match u8::try_from(m.size) {
        Ok(d @ 1..=8) => d,
        _ => {
            return Err(DbcError::BadDlc {
                origin: origin.to_string(),
                message: name,
                dlc: m.size,
            });
        }
    };
    if let Some(extra) = m
        .signals
        .iter()
        .find(|s| !kind.signal_names().contains(&s.name.as_str()))
    {
        return Err(DbcError::UnexpectedSignal {
            origin: origin.to_string(),
            message: name,
            signal: extra.name.clone(),
        });
    }
    let mut signals = Vec::with_capacity(kind.signal_names().len());
    let mut used_bits = 0u64;
    for &sig_name in kind.signal_names() {
        let s = m
            .signals
            .iter()
            .find(|s| s.name == sig_name)
            .ok_or_else(|| DbcError::MissingSignal {
                origin: origin.to_string(),
                message: name,
                signal: sig_name,
            })?;
        let float = dbc.extended_value_type_for_signal(m.id, sig_name);
        let spec = signal_spec(origin, name, sig_name, s, dlc, float)?;
        let bits = spec.mask() << spec.start_bit;
        if used_bits & bits != 0 {
            return Err(DbcError::Overlap {
                origin: origin.to_string(),
                message: name,
                signal: sig_name,
            });
        }
        used_bits |= bits;
        signals.push(spec);
    }
    let crc_byte = if kind.is_protected() {
        Some(check_protection(origin, name, &signals)?)
    } else {
        None
    };
    if kind == MessageKind::SurfaceCommand {
        check_authentication(origin, name, &signals)?;
    }
    Ok(MessageSpec {
        kind,
        id,
        dlc,
        cycle_time: cycle_time(dbc, m.id),
        transmitter: m.transmitter.clone(),
        signals,
        crc_byte,
    })
}

fn numeric(v: NumericValue) -> f64 {
    match v {
        NumericValue::Uint(u) => u as f64,
        NumericValue::Int(i) => i as f64,
        NumericValue::Double(d) => d,
    }
}

fn signal_spec(
    origin: &str,
    message: &'static str,
    name: &'static str,
    s: &Signal,
    dlc: u8,
    float: Option<&SignalExtendedValueType>,
) -> Result<SignalSpec, DbcError> {
    let unsupported = |what| DbcError::Unsupported {
        origin: origin.to_string(),
        message,
        signal: name,
        what,
    };
    if s.byte_order != ByteOrder::LittleEndian {
        return Err(unsupported("big-endian (Motorola) byte order"));
    }
    if s.multiplexer_indicator != MultiplexIndicator::Plain {
        return Err(unsupported("multiplexing"));
    }
    if matches!(
        float,
        Some(SignalExtendedValueType::IEEEfloat32Bit | SignalExtendedValueType::IEEEdouble64bit)
    ) {
        return Err(unsupported("an IEEE float signal"));
    }
    if !(1..=32).contains(&s.size) {
        return Err(unsupported("a signal length outside 1..=32 bits"));
    }
    let end_bit = s.start_bit.saturating_add(s.size);
    if end_bit > u64::from(dlc) * 8 {
        return Err(DbcError::OutsideFrame {
            origin: origin.to_string(),
            message,
            signal: name,
            start_bit: s.start_bit,
            end_bit,
            dlc,
        });
    }
    if !(s.factor.is_finite() && s.factor > 0.0 && s.offset.is_finite()) {
        return Err(DbcError::BadScaling {
            origin: origin.to_string(),
            message,
            signal: name,
            factor: s.factor,
            offset: s.offset,
        });
    }
    let (min, max) = (numeric(s.min), numeric(s.max));
    let bad_range = |reason| DbcError::BadRange {
        origin: origin.to_string(),
        message,
        signal: name,
        min,
        max,
        reason,
    };
    if !(min.is_finite() && max.is_finite() && min < max) {
        return Err(bad_range("need finite min < max"));
    }
    let on_grid = |v: f64| -> Option<i64> {
        let raw = (v - s.offset) / s.factor;
        ((raw - raw.round()).abs() <= GRID_TOLERANCE_RAW).then_some(raw.round() as i64)
    };
    let (Some(raw_min), Some(raw_max)) = (on_grid(min), on_grid(max)) else {
        return Err(bad_range(
            "min and max must be whole multiples of the factor (after offset)",
        ));
    };
    let signed = s.value_type == ValueType::Signed;
    let (lo, hi) = if signed {
        (-(1i64 << (s.size - 1)), (1i64 << (s.size - 1)) - 1)
    } else {
        (0, (1i64 << s.size) - 1)
    };
    if raw_min < lo || raw_max > hi {
        return Err(bad_range("not representable in the signal's bits"));
    }
    Ok(SignalSpec {
        name,
        // Both bounded by 64 through the OutsideFrame check above.
        start_bit: s.start_bit as u8,
        len: s.size as u8,
        signed,
        factor: s.factor,
        offset: s.offset,
        min,
        max,
        unit: s.unit.clone(),
        raw_min,
        raw_max,
    })
}

fn cycle_time(dbc: &Dbc, id: MessageId) -> Option<Duration> {
    let ms = match dbc.resolved_message_attribute(id, "GenMsgCycleTime")? {
        AttributeValue::Uint(u) => *u,
        AttributeValue::Int(i) => u64::try_from(*i).ok()?,
        AttributeValue::Double(d) if d.is_finite() && *d >= 0.0 => d.round() as u64,
        _ => return None,
    };
    (ms > 0).then(|| Duration::from_millis(ms))
}

#[cfg(test)]
mod tests;
