//! The one integration-test binary (ripgrep style): closed-loop behaviour and the CLI.
mod calibrate;
mod cli;
mod closed_loop;
mod record;
mod record_python;
mod replan;
