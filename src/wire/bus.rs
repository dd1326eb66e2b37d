//! The value types of a CAN bus link, pure: its queue and back-off settings, what it reports
//! (frames, error frames, frames outside the contract, up/down), what became of a frame sent, the
//! error-frame classes of `linux/can/error.h`, and the interface-name rule. The sockets and the
//! link itself are `runtime::socket` and `runtime::link`; recordings and replays use these types
//! without them.

use crate::wire::candump::{FrameKind, LogFrame};
use crate::wire::frame::RawFrame;
use std::time::{Duration, SystemTime};
use thiserror::Error;

/// A CAN interface name the kernel would not accept (empty, too long, a path).
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("interface name {iface:?} is not valid; expected e.g. can0 or vcan0")]
pub struct InvalidIface {
    pub iface: String,
}

/// Checks a CAN interface name (what the kernel accepts, no path tricks).
pub fn check_iface(iface: &str) -> Result<(), InvalidIface> {
    let ok = !iface.is_empty()
        && iface.len() < 16
        && iface
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
        && !iface.starts_with('.');
    if ok {
        Ok(())
    } else {
        Err(InvalidIface {
            iface: iface.to_string(),
        })
    }
}

/// Error classes of `linux/can/error.h` (the bits of an error frame's id).
pub mod err_class {
    pub const TX_TIMEOUT: u32 = 0x001;
    pub const LOST_ARBITRATION: u32 = 0x002;
    pub const CONTROLLER: u32 = 0x004;
    pub const PROTOCOL: u32 = 0x008;
    pub const TRANSCEIVER: u32 = 0x010;
    pub const NO_ACK: u32 = 0x020;
    pub const BUS_OFF: u32 = 0x040;
    pub const BUS_ERROR: u32 = 0x080;
    pub const RESTARTED: u32 = 0x100;
    /// `data[1]` bits of a controller-problem frame: error passive (rx or tx).
    pub const CTRL_PASSIVE: u8 = 0x10 | 0x20;
    /// Every class: the error mask the socket subscribes to.
    pub const ALL: u32 = 0x1FFF_FFFF;
}

/// A received error frame, reduced to what the runtime acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ErrorFrame {
    /// Error class bits ([`err_class`]).
    pub class: u32,
    /// Controller detail byte (`data[1]`).
    pub controller: u8,
}

impl ErrorFrame {
    pub fn bus_off(&self) -> bool {
        self.class & err_class::BUS_OFF != 0
    }
    pub fn restarted(&self) -> bool {
        self.class & err_class::RESTARTED != 0
    }
    pub fn error_passive(&self) -> bool {
        self.class & err_class::CONTROLLER != 0 && self.controller & err_class::CTRL_PASSIVE != 0
    }

    /// As the error frame a capture shows (`id` = the class bits, the controller byte at 1).
    pub fn as_log_frame(&self) -> LogFrame {
        LogFrame {
            id: self.class,
            extended: false,
            kind: FrameKind::Error,
            len: 8,
            data: [0, self.controller, 0, 0, 0, 0, 0, 0],
        }
    }
}

/// Queue and back-off of a bus link (`runtime::link::Link`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkConfig {
    /// Frames held while the socket's send buffer is full.
    pub tx_queue: usize,
    /// First re-open delay after a failure (doubles up to `backoff_max`).
    pub backoff_min: Duration,
    pub backoff_max: Duration,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            tx_queue: 32,
            backoff_min: Duration::from_millis(20),
            backoff_max: Duration::from_millis(500),
        }
    }
}

impl LinkConfig {
    /// The back-off for a loop running `k` times faster than real time (`--time-scale K`):
    /// the re-open delays are a recovery time of the loop, so they shrink with it (at ×16 a
    /// 500 ms wall back-off would be 8 s of the mission, long past any sensor timeout).
    /// Never below 1 ms; `k` outside (0, ∞) leaves the config as it is.
    pub fn scaled(self, k: f64) -> Self {
        if !(k.is_finite() && k > 0.0) {
            return self;
        }
        let floor = Duration::from_millis(1);
        Self {
            backoff_min: self.backoff_min.div_f64(k).max(floor),
            backoff_max: self.backoff_max.div_f64(k).max(floor),
            ..self
        }
    }
}

/// What a bus link reports (`runtime::link::Link::next`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LinkEvent {
    Frame {
        frame: RawFrame,
        kernel_time: Option<SystemTime>,
    },
    Error(ErrorFrame),
    /// A frame outside the contract (29-bit id, remote frame), as it was on the bus.
    Foreign(LogFrame),
    /// The bus was (re-)opened.
    Up,
    /// The bus failed; a re-open is scheduled.
    Down,
}

/// What became of a frame handed to a bus link (`runtime::link::Link::send`) (recorded with it: a recording shows what
/// reached the bus, not what the core wished to send).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TxOutcome {
    /// Handed to the kernel.
    Sent,
    /// Waiting in the bounded queue for the socket's buffer (dropped if the link goes down
    /// first: counted in `tx_dropped_link_down`).
    Queued,
    /// Not sent: the link is down.
    DroppedLinkDown,
    /// Not sent: the kernel's transmit queue is full (ENOBUFS).
    DroppedNoBuffer,
    /// Not sent: another send error.
    Failed,
}

impl TxOutcome {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Sent => "sent",
            Self::Queued => "queued",
            Self::DroppedLinkDown => "dropped_link_down",
            Self::DroppedNoBuffer => "dropped_no_buffer",
            Self::Failed => "failed",
        }
    }

    /// Sent or on its way.
    pub fn reaches_bus(self) -> bool {
        matches!(self, Self::Sent | Self::Queued)
    }
}
