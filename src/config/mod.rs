//! The deployment configuration (`/etc/benthic/benthic.toml`): one TOML file with `[vehicle]`,
//! `calibration = "…"`, `[mission]`, `[controller]` (+ `[controller.mpc]`, `[controller.nmpc]`),
//! `[estimator]`, `[safety]`, `[can]` and `[recording]`, parsed with unknown keys rejected and
//! validated into [`DeployConfig`], reusing the modules' validated types (Scenario, MpcConfig,
//! EstimatorConfig, SafetyConfig, Calibration, the DBC codec). Every problem is reported, each
//! naming the file, the field and the allowed range (`collect.rs` says how).
//!
//! Layering: `[vehicle]` geometry, `[controller.mpc]`, `[controller.nmpc]` and `[estimator]` keys
//! override the mission scenario's own `[vehicle]`, `[mpc]`, `[nmpc]` and `[estimator]` key by
//! key; command-line flags override the file ([`Overrides`]). Relative paths in the file are
//! relative to the file's directory.
//!
//! Files are read through [`FileSource`], so parsing and validation stay testable without a disk.

pub mod collect;
pub mod effective;
pub mod flags;
pub mod reload;
pub mod sections;

use crate::control::{ControlError, MpcConfig, NmpcConfig};
use crate::correction::Calibration;
use crate::estimate::{EstimateError, EstimatorConfig};
use crate::model::{ModelError, VehicleParams};
use crate::node::mission::Mission;
use crate::node::spec::{self, Source};
use crate::safety::{SafetyConfig, SafetyError};
use crate::scenario::Scenario;
use crate::wire::dbc::Codec;
use collect::{Issue, Issues, Validator, key_of_field, section};
use sections::{
    CanSection, ControllerSection, FieldError, MissionSection, RecordingConfig, SecuritySection,
    VehicleIdentity,
};
use std::path::{Path, PathBuf};
use std::time::Duration;
use thiserror::Error;

/// Where the unit file expects the configuration.
pub const DEFAULT_PATH: &str = "/etc/benthic/benthic.toml";

const TOP_LEVEL: [&str; 9] = [
    "calibration",
    "vehicle",
    "mission",
    "controller",
    "estimator",
    "safety",
    "can",
    "recording",
    "security",
];

#[derive(Debug, Error)]
pub enum ConfigError {
    /// `message` names the file.
    #[error("{message}")]
    Read { origin: String, message: String },
    #[error("{}", render_issues(origin, issues))]
    Invalid { origin: String, issues: Vec<Issue> },
}

fn render_issues(origin: &str, issues: &[Issue]) -> String {
    let lines: Vec<String> = issues
        .iter()
        .map(|i| format!("{origin}: {}: {}", i.field, i.message))
        .collect();
    format!(
        "{} problem(s) in the configuration:\n{}",
        issues.len(),
        lines.join("\n")
    )
}

pub use crate::node::spec::{FileSource, Fs};

/// Values set on the command line, laid over the file (dotted path → value). Paths given here
/// must already be absolute or relative to the working directory the caller resolved.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overrides(pub Vec<(String, toml::Value)>);

impl Overrides {
    pub fn set(&mut self, path: &str, value: impl Into<toml::Value>) {
        self.0.push((path.to_string(), value.into()));
    }

    /// Lays a whole table (e.g. a `--safety FILE`) under `path`.
    pub fn set_table(&mut self, path: &str, table: toml::Table) {
        self.0.push((path.to_string(), toml::Value::Table(table)));
    }

    fn apply(&self, root: &mut toml::Table) {
        for (path, value) in &self.0 {
            let mut t = toml::Table::new();
            let mut parts: Vec<&str> = path.split('.').collect();
            let Some(last) = parts.pop() else { continue };
            t.insert(last.to_string(), value.clone());
            for p in parts.iter().rev() {
                let mut outer = toml::Table::new();
                outer.insert((*p).to_string(), toml::Value::Table(t));
                t = outer;
            }
            collect::merge(root, &t);
        }
    }
}

/// A validated deployment configuration.
#[derive(Debug, Clone)]
pub struct DeployConfig {
    /// The file it came from (or `(command line)`).
    pub origin: String,
    pub vehicle: VehicleIdentity,
    pub calibration: Calibration,
    /// Where the calibration came from (this file's `calibration`, the scenario's own, or the
    /// embedded paper-2024 calibration), with its text.
    pub calibration_source: Source,
    pub mission_section: MissionSection,
    /// The scenario `[mission] scenario` names, with the files it names (what a recording of
    /// this config stores).
    pub scenario_source: Source,
    /// The scenario with the file's vehicle, MPC, NMPC and estimator settings laid over it,
    /// resampled to the control period.
    pub mission: Mission,
    pub controller: ControllerSection,
    pub safety: SafetyConfig,
    pub can: CanSection,
    /// DBC text when `[can] dbc` names a file (checked at load).
    pub dbc: Option<(PathBuf, String)>,
    pub recording: RecordingConfig,
    /// `command_key` resolved against the config file's directory.
    pub security: SecuritySection,
}

fn model_key(e: &ModelError) -> Option<String> {
    match e {
        ModelError::OutOfRange { field, .. } => Some(key_of_field(field, "vehicle.")),
    }
}

fn control_key(e: &ControlError) -> Option<String> {
    match e {
        ControlError::OutOfRange { field, .. } => Some(key_of_field(field, "mpc.")),
        _ => None,
    }
}

fn nmpc_key(e: &ControlError) -> Option<String> {
    match e {
        ControlError::OutOfRange { field, .. } => Some(key_of_field(field, "nmpc.")),
        _ => None,
    }
}

fn estimate_key(e: &EstimateError) -> Option<String> {
    match e {
        EstimateError::OutOfRange { field, .. } => Some(key_of_field(field, "estimator.")),
        _ => None,
    }
}

fn safety_key(e: &SafetyError) -> Option<String> {
    match e {
        SafetyError::OutOfRange { field, .. } => Some(key_of_field(field, "safety.")),
    }
}

fn field_key(e: &FieldError) -> Option<String> {
    Some(e.field.to_string())
}

fn string_at<'a>(issues: &mut Issues, field: &str, v: &'a toml::Value) -> Option<&'a str> {
    match v.as_str() {
        Some(s) => Some(s),
        None => {
            issues.push(
                field,
                format!("expected a string (a file path), found a {}", v.type_str()),
            );
            None
        }
    }
}

/// The scenario `[mission] scenario` names (relative to the config file), as `node::spec`
/// resolves every scenario spec.
fn load_scenario(
    spec_text: &str,
    base_dir: &Path,
    files: &dyn FileSource,
) -> Result<(Scenario, Source), String> {
    let source = spec::scenario_source(spec_text, base_dir, files).map_err(|e| e.to_string())?;
    let s = source.scenario().map_err(|e| e.to_string())?;
    Ok((s, source))
}

impl DeployConfig {
    /// Reads `path` from the file system and validates it with `overrides` laid over it.
    pub fn load(path: &Path, overrides: &Overrides) -> Result<Self, ConfigError> {
        let origin = path.display().to_string();
        let text = Fs
            .read(path, "config")
            .map_err(|message| ConfigError::Read {
                origin: origin.clone(),
                message,
            })?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Self::from_toml_str(&text, &origin, &base, &Fs, overrides)
    }

    /// Built from the command line alone (no file): the defaults with `overrides` laid over.
    pub fn from_overrides(overrides: &Overrides) -> Result<Self, ConfigError> {
        Self::from_toml_str("", "(command line)", Path::new("."), &Fs, overrides)
    }

    /// Parses and validates config text. `origin` names it in every issue; relative paths in it
    /// are taken from `base_dir`.
    pub fn from_toml_str(
        text: &str,
        origin: &str,
        base_dir: &Path,
        files: &dyn FileSource,
        overrides: &Overrides,
    ) -> Result<Self, ConfigError> {
        let invalid = |issues: Vec<Issue>| ConfigError::Invalid {
            origin: origin.to_string(),
            issues,
        };
        let mut root: toml::Table = toml::from_str(text).map_err(|e| {
            invalid(vec![Issue {
                field: "(syntax)".into(),
                message: e.to_string().trim().replace('\n', " "),
            }])
        })?;
        overrides.apply(&mut root);
        let mut issues = Issues::default();
        for k in root.keys() {
            if !TOP_LEVEL.contains(&k.as_str()) {
                issues.push(
                    k.as_str(),
                    format!("unknown key `{k}`; allowed: {}", TOP_LEVEL.join(", ")),
                );
            }
        }

        // Calibration: this file's, else the scenario's own (below), else the embedded one.
        let mut explicit_calibration: Option<Option<Source>> = Some(None);
        if let Some(v) = root.get("calibration") {
            explicit_calibration = None;
            if let Some(p) = string_at(&mut issues, "calibration", v) {
                match spec::calibration_source(Some(Path::new(p)), base_dir, files) {
                    Ok(src) => explicit_calibration = Some(Some(src)),
                    Err(e) => issues.push("calibration", e),
                }
            }
        }

        // Mission: the scenario gives the bases of the vehicle, MPC and estimator sections.
        let mission_section = section(
            &mut issues,
            "mission",
            &MissionSection::default(),
            root.get("mission"),
            &Validator {
                validate: &MissionSection::validate,
                key_of: &field_key,
            },
        );
        let scenario = mission_section.as_ref().and_then(|m| {
            match load_scenario(&m.scenario, base_dir, files) {
                Ok(s) => Some(s),
                Err(e) => {
                    issues.push("mission.scenario", e);
                    None
                }
            }
        });
        let calibration_source = match (&explicit_calibration, &scenario) {
            (Some(explicit), Some((_, scenario_source))) => Some(spec::effective_calibration(
                explicit.clone(),
                scenario_source,
            )),
            _ => None,
        };
        let calibration = calibration_source.as_ref().and_then(|c| {
            let field = if matches!(explicit_calibration, Some(Some(_))) {
                "calibration"
            } else {
                "mission.scenario"
            };
            c.calibration().map_err(|e| issues.push(field, e)).ok()
        });
        let (base_vehicle, base_mpc, base_nmpc, base_est) = match &scenario {
            Some((s, _)) => (s.vehicle, s.mpc.clone(), s.nmpc.clone(), s.estimator),
            None => Default::default(),
        };

        // [vehicle]: the name, and the geometry over the scenario's.
        let mut vehicle_table = match root.get("vehicle") {
            Some(toml::Value::Table(t)) => t.clone(),
            Some(other) => {
                issues.push(
                    "vehicle",
                    format!("expected a table [vehicle], found a {}", other.type_str()),
                );
                toml::Table::new()
            }
            None => toml::Table::new(),
        };
        let mut name_table = toml::Table::new();
        if let Some(n) = vehicle_table.remove("name") {
            name_table.insert("name".into(), n);
        }
        let identity = section(
            &mut issues,
            "vehicle",
            &VehicleIdentity::default(),
            Some(&toml::Value::Table(name_table)),
            &Validator {
                validate: &VehicleIdentity::validate,
                key_of: &field_key,
            },
        );
        let vehicle = section(
            &mut issues,
            "vehicle",
            &base_vehicle,
            Some(&toml::Value::Table(vehicle_table)),
            &Validator {
                validate: &VehicleParams::validate,
                key_of: &model_key,
            },
        );

        // [controller] and its solver tables.
        let mut controller_table = match root.get("controller") {
            Some(toml::Value::Table(t)) => t.clone(),
            Some(other) => {
                issues.push(
                    "controller",
                    format!(
                        "expected a table [controller], found a {}",
                        other.type_str()
                    ),
                );
                toml::Table::new()
            }
            None => toml::Table::new(),
        };
        let mpc_table = controller_table.remove("mpc");
        let nmpc_table = controller_table.remove("nmpc");
        let controller = section(
            &mut issues,
            "controller",
            &ControllerSection::default(),
            Some(&toml::Value::Table(controller_table)),
            &Validator {
                validate: &ControllerSection::validate,
                key_of: &field_key,
            },
        );
        let mpc = section(
            &mut issues,
            "controller.mpc",
            &base_mpc,
            mpc_table.as_ref(),
            &Validator {
                validate: &MpcConfig::validate,
                key_of: &control_key,
            },
        );
        let nmpc = section(
            &mut issues,
            "controller.nmpc",
            &base_nmpc,
            nmpc_table.as_ref(),
            &Validator {
                validate: &NmpcConfig::validate,
                key_of: &nmpc_key,
            },
        );
        let estimator = section(
            &mut issues,
            "estimator",
            &base_est,
            root.get("estimator"),
            &Validator {
                validate: &EstimatorConfig::validate,
                key_of: &estimate_key,
            },
        );
        let safety = section(
            &mut issues,
            "safety",
            &SafetyConfig::default(),
            root.get("safety"),
            &Validator {
                validate: &SafetyConfig::validate,
                key_of: &safety_key,
            },
        );
        let can = section(
            &mut issues,
            "can",
            &CanSection::default(),
            root.get("can"),
            &Validator {
                validate: &CanSection::validate,
                key_of: &field_key,
            },
        );
        let mut dbc = None;
        if let Some(spec) = can.as_ref().and_then(|c| c.dbc.clone()) {
            let path = base_dir.join(&spec);
            match files.read(&path, "DBC file") {
                Err(e) => issues.push("can.dbc", e),
                Ok(t) => match Codec::from_dbc_str(&t, &path.display().to_string()) {
                    Ok(_) => dbc = Some((path, t)),
                    Err(e) => issues.push("can.dbc", e),
                },
            }
        }
        let recording = section(
            &mut issues,
            "recording",
            &RecordingConfig::default(),
            root.get("recording"),
            &Validator {
                validate: &RecordingConfig::validate,
                key_of: &field_key,
            },
        );
        let security = section(
            &mut issues,
            "security",
            &SecuritySection::default(),
            root.get("security"),
            &Validator {
                validate: &SecuritySection::validate,
                key_of: &field_key,
            },
        )
        .map(|mut s| {
            s.command_key = s
                .command_key
                .map(|k| base_dir.join(k).display().to_string());
            s
        });

        let (
            Some(calibration),
            Some(calibration_source),
            Some(mission_section),
            Some((mut scenario, scenario_source)),
            Some(vehicle_id),
            Some(vehicle),
            Some(controller),
            Some(mpc),
            Some(nmpc),
            Some(estimator),
            Some(safety),
            Some(can),
            Some(recording),
            Some(security),
            true,
        ) = (
            calibration,
            calibration_source,
            mission_section,
            scenario,
            identity,
            vehicle,
            controller,
            mpc,
            nmpc,
            estimator,
            safety,
            can,
            recording,
            security,
            issues.is_empty(),
        )
        else {
            return Err(invalid(issues.0));
        };

        // Across sections: what only the assembled supervisor can check.
        // Both validated finite.
        if scenario.speed_mps > vehicle.max_speed_mps {
            issues.push(
                "vehicle.max_speed_mps",
                format!(
                    "{} is below the mission speed {} m/s; allowed >= the scenario's speed_mps",
                    vehicle.max_speed_mps, scenario.speed_mps
                ),
            );
            return Err(invalid(issues.0));
        }
        if let Some(seed) = mission_section.seed {
            scenario.seed = seed;
        }
        scenario.vehicle = vehicle;
        scenario.mpc = mpc;
        scenario.nmpc = nmpc;
        scenario.estimator = estimator;
        let start = mission_section.start;
        let period = mission_section.period_ms.map(Duration::from_millis);
        let mission = Mission::new(scenario, period, start).map_err(|e| {
            invalid(vec![Issue {
                field: "mission".into(),
                message: e.to_string(),
            }])
        })?;
        if let Err(e) = mission.supervisor(
            controller.kind,
            controller.correction,
            &calibration,
            &safety,
            1.0,
        ) {
            return Err(invalid(vec![Issue {
                field: "(assembled supervisor)".into(),
                message: e.to_string(),
            }]));
        }
        Ok(Self {
            origin: origin.to_string(),
            vehicle: vehicle_id,
            calibration,
            calibration_source,
            mission_section,
            scenario_source,
            mission,
            controller,
            safety,
            can,
            dbc,
            recording,
            security,
        })
    }

    /// The recipe of a run of this configuration (what its recording stores): the scenario and
    /// calibration exactly as read here (texts included), the controller and the safety table.
    pub fn recipe(&self, time_scale: f64) -> crate::node::recipe::RunRecipe {
        let m = &self.mission_section;
        crate::node::recipe::RunRecipe {
            scenario: self.scenario_source.clone(),
            seed: m.seed,
            period_ns: m.period_ms.map(|ms| ms.saturating_mul(1_000_000)),
            start: m.start,
            controller: self.controller.kind,
            correction: self.controller.correction,
            calibration: self.calibration_source.clone(),
            safety: self.safety.clone(),
            time_scale,
            qp_solver: None,
            command_auth: None,
            mission: None,
        }
    }

    /// The CAN codec: the configured DBC or the embedded one.
    pub fn codec(&self) -> Result<Codec, crate::wire::dbc::DbcError> {
        match &self.dbc {
            Some((path, text)) => Codec::from_dbc_str(text, &path.display().to_string()),
            None => Codec::embedded(),
        }
    }

    /// The `[can]` link settings.
    pub fn link(&self) -> crate::wire::bus::LinkConfig {
        crate::wire::bus::LinkConfig {
            tx_queue: self.can.tx_queue,
            backoff_min: Duration::from_millis(self.can.reopen_min_ms),
            backoff_max: Duration::from_millis(self.can.reopen_max_ms),
        }
    }
}

#[cfg(test)]
#[path = "tests.rs"]
mod tests;
