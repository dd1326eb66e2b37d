//! The contract checks a DBC must pass beyond parsing: the protected message's counter and
//! CRC shape, the authenticated command's freshness and MAC shape, and the value tables the
//! Rust enums name.

use super::{DbcError, MessageKind, MessageSpec};
use crate::wire::signal::SignalSpec;
use crate::wire::values::{FaultBits, ModeRequest, ResumeState, StatusMode};
use can_dbc::{Dbc, MessageId};

fn raw_shape(s: &SignalSpec, len: u8, max: i64) -> bool {
    s.len == len
        && !s.signed
        && s.factor == 1.0
        && s.offset == 0.0
        && s.raw_min == 0
        && s.raw_max == max
}

/// The authenticated command's `Freshness` and `Mac` must be the raw integers `crate::auth`
/// computes with: the MAC is over the full value, and a scaled or narrower signal would change
/// what is sent.
pub(super) fn check_authentication(
    origin: &str,
    message: &'static str,
    signals: &[SignalSpec],
) -> Result<(), DbcError> {
    let bad = |signal, reason| DbcError::BadProtection {
        origin: origin.to_string(),
        message,
        signal,
        reason,
    };
    for s in signals {
        match s.name {
            "Freshness" if !raw_shape(s, 24, (1 << 24) - 1) => {
                return Err(bad(
                    "Freshness",
                    "must be 24 bits unsigned, factor 1, range [0|16777215]",
                ));
            }
            "Mac" if !raw_shape(s, 32, (1 << 32) - 1) => {
                return Err(bad(
                    "Mac",
                    "must be 32 bits unsigned, factor 1, range [0|4294967295]",
                ));
            }
            _ => {}
        }
    }
    Ok(())
}

pub(super) fn check_protection(
    origin: &str,
    message: &'static str,
    signals: &[SignalSpec],
) -> Result<usize, DbcError> {
    let bad = |signal, reason| DbcError::BadProtection {
        origin: origin.to_string(),
        message,
        signal,
        reason,
    };
    for s in signals {
        match s.name {
            "Counter" if !raw_shape(s, 4, 15) => {
                return Err(bad(
                    "Counter",
                    "must be 4 bits unsigned, factor 1, range [0|15]",
                ));
            }
            "Crc" if !raw_shape(s, 8, 255) => {
                return Err(bad(
                    "Crc",
                    "must be 8 bits unsigned, factor 1, range [0|255]",
                ));
            }
            "Crc" if s.start_bit % 8 != 0 => {
                return Err(bad("Crc", "must start on a byte boundary"));
            }
            "Crc" => return Ok(usize::from(s.start_bit / 8)),
            _ => {}
        }
    }
    Err(bad("Crc", "protected message without a Crc signal"))
}

pub(super) fn check_value_tables(
    dbc: &Dbc,
    origin: &str,
    specs: &[MessageSpec],
) -> Result<(), DbcError> {
    let modes: Vec<(i64, &'static str)> = ModeRequest::ALL
        .iter()
        .map(|m| (*m as i64, m.dbc_name()))
        .collect();
    let status: Vec<(i64, &'static str)> = StatusMode::ALL
        .iter()
        .map(|m| (*m as i64, m.dbc_name()))
        .collect();
    let faults: Vec<(i64, &'static str)> = FaultBits::NAMED
        .iter()
        .map(|(bit, name)| (i64::from(bit.bits()), *name))
        .collect();
    let resume: Vec<(i64, &'static str)> = ResumeState::ALL
        .iter()
        .map(|m| (*m as i64, m.dbc_name()))
        .collect();
    let tables = [
        (MessageKind::SurfaceCommand, "ModeRequest", modes),
        (MessageKind::SupervisorStatus, "Mode", status),
        (MessageKind::SupervisorStatus, "Faults", faults),
        (MessageKind::MissionProgress, "ResumeState", resume),
    ];
    for (kind, signal, expected) in tables {
        let Some(spec) = specs.iter().find(|s| s.kind == kind) else {
            continue;
        };
        let table = dbc
            .value_descriptions_for_signal(MessageId::Standard(spec.id), signal)
            .unwrap_or(&[]);
        for (value, name) in expected {
            let found = table
                .iter()
                .find(|d| d.id == value)
                .map(|d| d.description.clone());
            if found.as_deref() != Some(name) {
                return Err(DbcError::ValueTable {
                    origin: origin.to_string(),
                    message: kind.dbc_name(),
                    signal,
                    value,
                    expected: name,
                    found,
                });
            }
        }
    }
    Ok(())
}
