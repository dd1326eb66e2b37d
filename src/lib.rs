//! benthic: pure control core (model, MPC, estimators, correction, routes, supervisor) plus a thin I/O shell.
pub mod calibrate;
pub mod control;
pub mod correction;
pub mod estimate;
pub mod inputs;
pub mod io;
pub mod metrics;
pub mod model;
pub mod plan;
pub mod report;
pub mod route;
pub mod safety;
pub mod scenario;
pub mod sim;
pub mod supervisor;
