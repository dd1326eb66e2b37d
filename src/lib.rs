//! benthic: pure control core (model, MPC, estimators, correction, routes, supervisor), the CAN
//! contract (`wire`), what turns frames into ticks without async (`node`), and the tokio shell of
//! `benthic run` and `vehicle-sim` (`runtime`). The layers and their rules: docs/architecture.md.
#![forbid(unsafe_code)]
pub mod auth;
pub mod calibrate;
pub mod config;
pub mod control;
pub mod correction;
pub mod estimate;
pub mod fsio;
pub mod inputs;
pub mod logging;
pub mod metrics;
pub mod model;
pub mod node;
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
pub mod wire;
