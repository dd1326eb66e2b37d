//! The CAN contract, pure: the DBC and its codec, frames, signals, value tables, CRC and rolling
//! counters, the candump format and the value types of a bus link (events, transmit outcomes,
//! error frames). No sockets and no clock: bytes in, typed values out. The sockets and the link
//! that use it are in `runtime`.
pub mod bus;
pub mod candump;
pub mod counter;
pub mod crc;
pub mod dbc;
pub mod frame;
pub mod signal;
pub mod values;
