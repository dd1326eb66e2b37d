//! benthic: pure control core (model, MPC, estimators, correction, routes, supervisor) plus a thin I/O shell.
pub mod model;
pub mod inputs;
