//! The effective configuration: what `benthic check-config` prints (TOML or JSON) and what a
//! reload compares, key by key, against the running one. Everything that decides behaviour is
//! in it, files by path and SHA-256.

use super::DeployConfig;
use super::sections::{CanSection, RecordingConfig, SecuritySection};
use crate::control::{MpcConfig, NmpcConfig};
use crate::estimate::EstimatorConfig;
use crate::model::VehicleParams;
use crate::safety::SafetyConfig;
use crate::supervisor::ControllerChoice;
use serde::Serialize;

#[derive(Debug, Clone, Serialize)]
pub struct Effective {
    pub config: String,
    pub calibration: CalibrationView,
    pub vehicle: VehicleView,
    pub mission: MissionView,
    pub controller: ControllerView,
    pub estimator: EstimatorConfig,
    pub safety: SafetyConfig,
    pub can: CanView,
    pub recording: RecordingConfig,
    pub security: SecuritySection,
}

#[derive(Debug, Clone, Serialize)]
pub struct CalibrationView {
    pub source: String,
    pub name: String,
    pub sha256: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct VehicleView {
    pub name: String,
    #[serde(flatten)]
    pub params: VehicleParams,
}

#[derive(Debug, Clone, Serialize)]
pub struct MissionView {
    pub scenario: String,
    pub scenario_name: String,
    pub scenario_sha256: String,
    pub period_s: f64,
    pub cycles: usize,
    pub speed_mps: f64,
    pub start: crate::node::mission::StartMode,
    pub seed: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct ControllerView {
    pub kind: ControllerChoice,
    pub correction: bool,
    pub deadline_fraction: f64,
    pub mpc: MpcConfig,
    pub nmpc: NmpcConfig,
}

#[derive(Debug, Clone, Serialize)]
pub struct CanView {
    #[serde(flatten)]
    pub section: CanSection,
    /// The DBC in use: a path or "embedded".
    pub contract: String,
}

impl Effective {
    pub fn of(c: &DeployConfig) -> Self {
        let s = &c.mission.scenario;
        Self {
            config: c.origin.clone(),
            calibration: CalibrationView {
                source: match &c.calibration_source {
                    crate::node::spec::Source::Builtin(_) => "embedded".into(),
                    crate::node::spec::Source::Text { origin, .. } => origin.clone(),
                },
                name: c.calibration.name.clone(),
                sha256: c.calibration_source.sha256(),
            },
            vehicle: VehicleView {
                name: c.vehicle.name.clone(),
                params: s.vehicle,
            },
            mission: MissionView {
                scenario: s.origin.clone(),
                scenario_name: s.name.clone(),
                scenario_sha256: c.scenario_source.sha256(),
                period_s: s.period_s(),
                cycles: s.cycles,
                speed_mps: s.speed_mps,
                start: c.mission_section.start,
                seed: s.seed,
            },
            controller: ControllerView {
                kind: c.controller.kind,
                correction: c.controller.correction,
                deadline_fraction: c.controller.deadline_fraction,
                mpc: s.mpc.clone(),
                nmpc: s.nmpc.clone(),
            },
            estimator: s.estimator,
            safety: c.safety.clone(),
            can: CanView {
                section: c.can.clone(),
                contract: c
                    .dbc
                    .as_ref()
                    .map_or_else(|| "embedded".into(), |(p, _)| p.display().to_string()),
            },
            recording: c.recording.clone(),
            security: c.security.clone(),
        }
    }

    pub fn to_toml(&self) -> Result<String, toml::ser::Error> {
        toml::to_string(self)
    }

    pub fn to_json(&self) -> Result<String, serde_json::Error> {
        serde_json::to_string_pretty(self)
    }

    /// Every leaf as (dotted path, value), arrays as one leaf.
    pub fn leaves(&self) -> Vec<(String, serde_json::Value)> {
        let mut out = Vec::new();
        if let Ok(v) = serde_json::to_value(self) {
            flatten("", &v, &mut out);
        }
        out
    }
}

fn flatten(prefix: &str, v: &serde_json::Value, out: &mut Vec<(String, serde_json::Value)>) {
    match v {
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&p, x, out);
            }
        }
        other => out.push((prefix.to_string(), other.clone())),
    }
}
