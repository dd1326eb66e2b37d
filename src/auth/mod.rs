//! Authentication of surface commands, in the spirit of AUTOSAR SecOC: a 32-bit truncated
//! AES-128-CMAC over the identifier, the command byte and a 64-bit freshness value of which the
//! frame carries the low 24 bits. The receiver reconstructs the full value, accepts only what
//! is newer than the last authentic command and moves its reference only on success. Pure: no
//! files, no clock (key files and the persisted freshness are in `keyfile.rs` / `state.rs`).
//! The protocol and the threat model: docs/security.md.

mod keyfile;
mod state;

pub use keyfile::{KeyFileError, generate_key_file, load_key_ring, parse_key_ring};
pub use state::{FreshnessState, RECEIVER_FILE, RESERVE_STEP, StateError, load_state, save_state};

use aes::Aes128;
use cmac::digest::KeyInit;
use cmac::digest::generic_array::GenericArray;
use cmac::{Cmac, Mac};
use serde::{Deserialize, Serialize};
use std::fmt;

/// Bits of the freshness value a frame carries (its low bits).
pub const FRESHNESS_BITS: u32 = 24;
/// Mask of the transmitted freshness bits.
pub const FRESHNESS_MASK: u64 = (1 << FRESHNESS_BITS) - 1;

/// Short public fingerprint of a key (the first 4 bytes of its CMAC of a fixed label): names a
/// key in logs, state files and recordings without revealing it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct KeyId(pub u32);

impl fmt::Display for KeyId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:08x}", self.0)
    }
}

/// An AES-128 command key, keyed once. `Debug` shows only its [`KeyId`].
#[derive(Clone)]
pub struct CommandKey {
    mac: Cmac<Aes128>,
    id: KeyId,
}

impl fmt::Debug for CommandKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "CommandKey({})", self.id)
    }
}

impl CommandKey {
    pub fn from_bytes(bytes: [u8; 16]) -> Self {
        let mac = <Cmac<Aes128> as KeyInit>::new(&GenericArray::from(bytes));
        let mut m = mac.clone();
        m.update(b"benthic command key id");
        let t = m.finalize().into_bytes();
        Self {
            mac,
            id: KeyId(u32::from_be_bytes([t[0], t[1], t[2], t[3]])),
        }
    }

    pub fn id(&self) -> KeyId {
        self.id
    }

    /// The CMAC state over `msg` (the whole message; tests check it against RFC 4493).
    fn over(&self, msg: &[u8]) -> Cmac<Aes128> {
        let mut m = self.mac.clone();
        m.update(msg);
        m
    }

    fn keyed(&self, id: u16, command: u8, freshness: u64) -> Cmac<Aes128> {
        self.over(&mac_message(id, command, freshness))
    }

    /// The MAC a sender puts in the frame: the leftmost 32 bits of the CMAC.
    pub fn tag(&self, id: u16, command: u8, freshness: u64) -> u32 {
        let t = self.keyed(id, command, freshness).finalize().into_bytes();
        u32::from_be_bytes([t[0], t[1], t[2], t[3]])
    }

    /// Constant-time check of a received truncated MAC.
    pub fn verifies(&self, id: u16, command: u8, freshness: u64, mac: u32) -> bool {
        self.keyed(id, command, freshness)
            .verify_truncated_left(&mac.to_be_bytes())
            .is_ok()
    }
}

/// What the MAC covers, 11 bytes: the identifier (2 bytes, little-endian), the command byte,
/// the full 64-bit freshness value (little-endian).
pub fn mac_message(id: u16, command: u8, freshness: u64) -> [u8; 11] {
    let mut m = [0u8; 11];
    m[..2].copy_from_slice(&id.to_le_bytes());
    m[2] = command;
    m[3..].copy_from_slice(&freshness.to_le_bytes());
    m
}

/// The keys a receiver accepts: the current one and, during a rollover, the previous one,
/// which is retired by the first command authentic under the current key.
#[derive(Debug, Clone)]
pub struct KeyRing {
    pub current: CommandKey,
    pub previous: Option<CommandKey>,
}

/// The authenticated fields of a surface command, as the frame carries them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Authenticated {
    /// The command byte (mode request, EStop, ClearEStop) as encoded.
    pub command: u8,
    /// The low [`FRESHNESS_BITS`] of the sender's freshness value.
    pub freshness_low: u32,
    pub mac: u32,
}

/// The full freshness value `low` stands for: the smallest value above `last` whose low bits
/// are `low`.
pub fn reconstruct(last: u64, low: u32) -> u64 {
    let low = u64::from(low) & FRESHNESS_MASK;
    let c = (last & !FRESHNESS_MASK) | low;
    if c > last {
        c
    } else {
        c.saturating_add(FRESHNESS_MASK + 1)
    }
}

/// Which key authenticated a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeySlot {
    Current,
    Previous,
}

/// Why a command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    #[error("no command key is configured: only EStop is honoured")]
    NoKey,
    #[error("MAC does not verify (forged, corrupted, or under a key not accepted here)")]
    BadMac,
    #[error("authentic, but freshness {got} is not newer than {last}: replayed or delayed")]
    Replayed { last: u64, got: u64 },
}

/// What [`Verifier::check`] decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Authentic { freshness: u64, key: KeySlot },
    Refused(Refusal),
}

/// Receiver side: the key ring and the freshness of the last authentic command.
#[derive(Debug, Clone)]
pub struct Verifier {
    keys: Option<KeyRing>,
    last: u64,
    /// The previous key was retired during this run (the state file must record it).
    retired: Option<KeyId>,
}

impl Verifier {
    /// Accepts only freshness values above `last` (the persisted reservation after a restart).
    pub fn new(keys: KeyRing, last: u64) -> Self {
        Self {
            keys: Some(keys),
            last,
            retired: None,
        }
    }

    /// No key: every command is refused ([`Refusal::NoKey`]); EStop is still honoured by the
    /// caller, which does not need a verdict for it.
    pub fn without_key() -> Self {
        Self {
            keys: None,
            last: 0,
            retired: None,
        }
    }

    pub fn has_key(&self) -> bool {
        self.keys.is_some()
    }

    /// Freshness of the last authentic command (or the starting reference).
    pub fn last(&self) -> u64 {
        self.last
    }

    pub fn key_ids(&self) -> Option<(KeyId, Option<KeyId>)> {
        self.keys
            .as_ref()
            .map(|k| (k.current.id(), k.previous.as_ref().map(CommandKey::id)))
    }

    /// The previous key this run retired, if any.
    pub fn retired(&self) -> Option<KeyId> {
        self.retired
    }

    /// Verifies one command received on `id`. Only an authentic, newer command moves the
    /// reference; a refused one changes nothing.
    pub fn check(&mut self, id: u16, a: &Authenticated) -> Verdict {
        let Some(keys) = self.keys.as_mut() else {
            return Verdict::Refused(Refusal::NoKey);
        };
        let f = reconstruct(self.last, a.freshness_low);
        let slot = if keys.current.verifies(id, a.command, f, a.mac) {
            KeySlot::Current
        } else if keys
            .previous
            .as_ref()
            .is_some_and(|k| k.verifies(id, a.command, f, a.mac))
        {
            KeySlot::Previous
        } else {
            // Authentic under the current epoch's value at or below `last`: a replay (told
            // apart from a forgery only for the count and the log; both are refused).
            let old = (self.last & !FRESHNESS_MASK) | (u64::from(a.freshness_low) & FRESHNESS_MASK);
            let replayed = old <= self.last
                && (keys.current.verifies(id, a.command, old, a.mac)
                    || keys
                        .previous
                        .as_ref()
                        .is_some_and(|k| k.verifies(id, a.command, old, a.mac)));
            return Verdict::Refused(if replayed {
                Refusal::Replayed {
                    last: self.last,
                    got: old,
                }
            } else {
                Refusal::BadMac
            });
        };
        if slot == KeySlot::Current
            && let Some(old) = keys.previous.take()
        {
            tracing::warn!(
                retired = %old.id(),
                current = %keys.current.id(),
                "first command under the new key: the previous key is retired"
            );
            self.retired = Some(old.id());
        }
        self.last = f;
        Verdict::Authentic {
            freshness: f,
            key: slot,
        }
    }
}

/// Sender side: the key and the next freshness value (the caller persists a reservation
/// ahead of it, see [`FreshnessState`]).
#[derive(Debug, Clone)]
pub struct Signer {
    key: CommandKey,
    next: u64,
}

impl Signer {
    pub fn new(key: CommandKey, next: u64) -> Self {
        Self { key, next }
    }

    pub fn next_freshness(&self) -> u64 {
        self.next
    }

    /// Signs `command` for `id` with the next freshness value and advances it.
    pub fn sign(&mut self, id: u16, command: u8) -> Authenticated {
        let f = self.next;
        self.next = self.next.saturating_add(1);
        Authenticated {
            command,
            freshness_low: (f & FRESHNESS_MASK) as u32,
            mac: self.key.tag(id, command, f),
        }
    }
}

#[cfg(test)]
mod tests;
