//! SIGHUP: what a re-read configuration may change in a running supervisor.
//!
//! The new file is validated in full first (an invalid file changes nothing). Then its effective
//! configuration is compared leaf by leaf with the running one: if only [`TUNABLES`] differ they
//! are applied between two ticks; any other difference (horizons, period, interface, controller
//! kind, mission, calibration, …) refuses the whole reload, which is logged, and the running
//! configuration stays.
//!
//! The tunables are the values that change no dimension, no timing and no identity: the MPC's
//! cost weights, the safety timeouts and the estimator's process noises.

use super::effective::Effective;
use super::{ConfigError, DeployConfig, Overrides};
use crate::control::MpcConfig;
use crate::estimate::EstimatorConfig;
use crate::safety::SafetyConfig;
use serde::Serialize;
use std::path::PathBuf;

/// Effective-config keys a reload may change (every other change is refused).
pub const TUNABLES: [&str; 15] = [
    "controller.mpc.q",
    "controller.mpc.r",
    "controller.mpc.rho",
    "controller.mpc.slack_linear_weight",
    "safety.encoder_timeout_s",
    "safety.ins_timeout_s",
    "safety.dead_reckoning_s",
    "safety.link_timeout_s",
    "safety.command_max_age_s",
    "safety.fast_stop_ticks",
    "estimator.along_track_var_m2_per_m",
    "estimator.cross_track_var_m2_per_m",
    "estimator.position_var_m2_per_s",
    "estimator.heading_var_rad2_per_s",
    "estimator.heading_var_rad2_per_rad",
];

/// Leaves that describe where the config came from, not what it says.
const IGNORED: [&str; 1] = ["config"];

/// The values a reload hands to the running supervisor (the whole sections; only the tunable
/// keys can differ from the running ones).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Tunables {
    pub mpc: MpcConfig,
    pub estimator: EstimatorConfig,
    pub safety: SafetyConfig,
}

impl Tunables {
    pub fn of(c: &DeployConfig) -> Self {
        Self {
            mpc: c.mission.scenario.mpc.clone(),
            estimator: c.mission.scenario.estimator,
            safety: c.safety.clone(),
        }
    }
}

/// One changed key.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Change {
    pub field: String,
    pub old: serde_json::Value,
    pub new: serde_json::Value,
}

impl std::fmt::Display for Change {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {} -> {}", self.field, self.old, self.new)
    }
}

/// Lists changes as one log-friendly string.
pub fn describe(changes: &[Change]) -> String {
    changes
        .iter()
        .map(Change::to_string)
        .collect::<Vec<_>>()
        .join("; ")
}

/// What to do with a re-read configuration.
#[derive(Debug, Clone)]
pub enum ReloadPlan {
    Unchanged,
    /// Only tunables changed.
    Apply {
        changes: Vec<Change>,
        tunables: Box<Tunables>,
    },
    /// Something structural changed: refused as a whole (`tunable` lists the tunable changes
    /// that came with it and were not applied either).
    Refused {
        structural: Vec<Change>,
        tunable: Vec<Change>,
    },
}

/// Compares two validated configs.
pub fn plan(running: &DeployConfig, new: &DeployConfig) -> ReloadPlan {
    let old = Effective::of(running).leaves();
    let fresh = Effective::of(new).leaves();
    let old_map: std::collections::BTreeMap<_, _> = old.into_iter().collect();
    let mut structural = Vec::new();
    let mut tunable = Vec::new();
    let mut seen = std::collections::BTreeSet::new();
    for (k, v) in fresh {
        seen.insert(k.clone());
        if IGNORED.contains(&k.as_str()) {
            continue;
        }
        let before = old_map.get(&k).cloned().unwrap_or(serde_json::Value::Null);
        if before == v {
            continue;
        }
        let c = Change {
            field: k.clone(),
            old: before,
            new: v,
        };
        if TUNABLES.contains(&k.as_str()) {
            tunable.push(c);
        } else {
            structural.push(c);
        }
    }
    for (k, v) in old_map {
        if !seen.contains(&k) && !IGNORED.contains(&k.as_str()) {
            structural.push(Change {
                field: k,
                old: v,
                new: serde_json::Value::Null,
            });
        }
    }
    if !structural.is_empty() {
        ReloadPlan::Refused {
            structural,
            tunable,
        }
    } else if tunable.is_empty() {
        ReloadPlan::Unchanged
    } else {
        ReloadPlan::Apply {
            changes: tunable,
            tunables: Box::new(Tunables::of(new)),
        }
    }
}

/// The outcome of one reload request.
#[derive(Debug)]
pub enum ReloadOutcome {
    /// The file does not read or validate.
    Invalid(ConfigError),
    Plan(ReloadPlan),
}

/// Something the control loop can ask for a reload (the config file in production, a script in
/// tests).
pub trait Reload {
    /// Reads and validates the configuration again and decides; changes nothing yet.
    fn check(&mut self) -> ReloadOutcome;
    /// The running supervisor took the last `Apply`: it is the running configuration now.
    fn commit(&mut self);
}

/// Reloads a config file, with the same command-line overrides as at start.
pub struct ConfigReloader {
    path: PathBuf,
    overrides: Overrides,
    running: DeployConfig,
    pending: Option<DeployConfig>,
}

impl ConfigReloader {
    pub fn new(path: PathBuf, overrides: Overrides, running: DeployConfig) -> Self {
        Self {
            path,
            overrides,
            running,
            pending: None,
        }
    }

    pub fn running(&self) -> &DeployConfig {
        &self.running
    }
}

impl Reload for ConfigReloader {
    fn check(&mut self) -> ReloadOutcome {
        self.pending = None;
        match DeployConfig::load(&self.path, &self.overrides) {
            Err(e) => ReloadOutcome::Invalid(e),
            Ok(new) => {
                let p = plan(&self.running, &new);
                if matches!(p, ReloadPlan::Apply { .. }) {
                    self.pending = Some(new);
                }
                ReloadOutcome::Plan(p)
            }
        }
    }

    fn commit(&mut self) {
        if let Some(n) = self.pending.take() {
            self.running = n;
        }
    }
}

#[cfg(test)]
#[path = "reload_tests.rs"]
mod tests;
