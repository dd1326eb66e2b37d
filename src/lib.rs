//! benthic: pure control core (model, MPC, estimators, correction, routes, supervisor) plus a thin I/O
//! shell (CAN codec and SocketCAN in `io`, the tokio runtime of `benthic run` and `vehicle-sim` in
//! `runtime`).
#![forbid(unsafe_code)]
pub mod auth;
pub mod calibrate;
pub mod config;
pub mod control;
pub mod correction;
pub mod estimate;
pub mod fsio;
pub mod inputs;
pub mod io;
pub mod logging;
pub mod metrics;
pub mod model;
pub mod notify;
pub mod plan;
pub mod ratelimit;
pub mod record;
pub mod replay;
pub mod report;
pub mod route;
pub mod runtime;
pub mod safety;
pub mod scenario;
pub mod sim;
pub mod supervisor;
