//! The one integration-test binary (ripgrep style): closed-loop behaviour and the CLI.
mod bad_input;
mod calibrate;
mod cli;
mod closed_loop;
mod config;
mod damaged;
mod disturbance;
mod fuzz;
mod layers;
#[path = "../common/python.rs"]
mod python_env;
mod record;
mod record_python;
mod replan;
mod resolve;
mod security;
mod systemd;
