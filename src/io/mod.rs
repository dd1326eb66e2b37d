//! The I/O shell: clocks, the CAN contract (DBC), its frame codec and the safety-frame checks.
//! The codec itself is pure (bytes in, typed values out); sockets and files come on top of it.
pub mod clock;
pub mod counter;
pub mod crc;
pub mod dbc;
pub mod frame;
pub mod signal;
pub mod values;
