//! The I/O shell: clocks, the CAN contract (DBC), its frame codec and the safety-frame checks.
//! The codec itself is pure (bytes in, typed values out); SocketCAN (`socket`) and the
//! self-healing link with its transmit queue (`link`) sit on top of it.
pub mod candump;
pub mod clock;
pub mod counter;
pub mod crc;
pub mod dbc;
pub mod frame;
pub mod link;
pub mod signal;
pub mod socket;
pub mod values;
