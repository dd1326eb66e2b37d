//! What turns frames and sensor samples into control ticks, with no async and no wall clock:
//! `spec` (the one resolver of scenario, terrain and calibration files), `recipe` (the typed
//! description of a run and the only builder of its supervisor core), `mission` (a scenario
//! prepared for a run, with its typed start mode), `core` (frames ↔ the pure supervisor),
//! `vehicle` (the truth model as a CAN node), the closed loops on virtual time (`runner`: the
//! paper loop of `benthic sim`; `inproc`: the frame loop), `inject` (fault injection), `clock`
//! (the clock trait) and `observe` (what the loops report to). `runtime` drives the same pieces
//! from tokio and SocketCAN.
pub mod clock;
pub mod core;
pub mod inject;
pub mod inproc;
pub mod mission;
pub mod observe;
pub mod recipe;
pub mod runner;
pub mod spec;
pub mod vehicle;
