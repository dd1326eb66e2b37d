//! Scenario files (TOML): route, speed, period, disturbances, sensor profile, seed, controller tuning;
//! parsed with `deny_unknown_fields`, then validated into a typed [`Scenario`].

use crate::control::{InputLimits, MpcConfig, NmpcConfig};
use crate::estimate::EstimatorConfig;
use crate::model::{Pose, VehicleParams};
use crate::route::join::JoinConfig;
use crate::route::obstacle::Obstacle;
use crate::route::path::{Path, Reference, RouteError, Segment};
use crate::route::replan::ReplanConfig;
use crate::route::terrain::TerrainConfig;
use crate::sim::{SensorConfig, SensorProfileKind, TruthConfig};
use serde::Deserialize;
use std::time::Duration;
use thiserror::Error;

/// Built-in scenarios, embedded so `benthic sim` runs with no files at all.
pub const BUILTIN: &[(&str, &str)] = &[
    ("case1", include_str!("../scenarios/case1.toml")),
    ("two-turn", include_str!("../scenarios/two-turn.toml")),
    ("case2", include_str!("../scenarios/case2.toml")),
    ("dead-zone", include_str!("../scenarios/dead-zone.toml")),
];

/// Terrain files the built-in scenarios refer to, embedded by file name.
pub const BUILTIN_TERRAIN: &[(&str, &str)] = &[
    (
        "case2-terrain.asc",
        include_str!("../tests/data/case2-terrain.asc"),
    ),
    (
        "dead-zone-terrain.asc",
        include_str!("../tests/data/dead-zone-terrain.asc"),
    ),
];

/// Looks a terrain file up among the embedded ones by its file name.
pub fn embedded_terrain(name: &str) -> Option<&'static str> {
    let file = std::path::Path::new(name).file_name()?.to_str()?;
    BUILTIN_TERRAIN
        .iter()
        .find(|(n, _)| *n == file)
        .map(|(_, t)| *t)
}

/// Most control cycles a mission may have: the reference is sampled once per cycle (40 bytes
/// each, 160 MB at the cap; 4.6 days at 0.1 s).
pub const MAX_CYCLES: usize = 4_000_000;

/// Errors from reading or validating a scenario. `origin` is the file path (or `builtin:NAME`).
#[derive(Debug, Error)]
pub enum ScenarioError {
    #[error("{origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("{origin}: {field} = {value} is out of range; allowed {allowed}")]
    OutOfRange {
        origin: String,
        field: &'static str,
        value: String,
        allowed: &'static str,
    },
    #[error("{origin}: [{section}] {message}")]
    Section {
        origin: String,
        section: &'static str,
        message: String,
    },
    #[error("{origin}: terrain {file:?}: {message}")]
    Terrain {
        origin: String,
        file: String,
        message: String,
    },
    #[error("unknown built-in scenario {name:?}; available: {available}")]
    UnknownBuiltin { name: String, available: String },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStart {
    #[serde(default)]
    x_m: f64,
    #[serde(default)]
    y_m: f64,
    #[serde(default)]
    heading_deg: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScenario {
    name: String,
    #[serde(default)]
    description: String,
    #[serde(default)]
    seed: u64,
    period_s: f64,
    cycles: usize,
    speed_mps: f64,
    sensor_profile: SensorProfileKind,
    #[serde(default)]
    max_wheel_accel_rad_s2: Option<f64>,
    #[serde(default)]
    start: Option<RawStart>,
    /// True start pose minus the route start (x, y in m, heading in degrees).
    #[serde(default)]
    initial_offset: Option<RawStart>,
    route: Vec<Segment>,
    #[serde(default)]
    vehicle: Option<toml::Table>,
    #[serde(default)]
    truth: Option<toml::Table>,
    #[serde(default)]
    sensors: Option<toml::Table>,
    #[serde(default)]
    mpc: Option<toml::Table>,
    #[serde(default)]
    estimator: Option<toml::Table>,
    #[serde(default)]
    nmpc: Option<toml::Table>,
    /// Bathymetry grid (.asc or .csv), relative to the scenario file; impassable slopes in it
    /// become obstacles the supervisor re-plans around.
    #[serde(default)]
    terrain: Option<String>,
    /// Calibration the controller believes (TOML), relative to the scenario file; a
    /// `--calibration` flag or a config's `calibration` wins over it.
    #[serde(default)]
    calibration: Option<String>,
    #[serde(default)]
    max_slope_deg: Option<f64>,
    #[serde(default)]
    replan: Option<toml::Table>,
    /// Joining the route from a start beside it (`route::join::JoinConfig`).
    #[serde(default)]
    join: Option<toml::Table>,
}

/// A validated scenario.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub origin: String,
    pub name: String,
    pub description: String,
    pub seed: u64,
    pub period: Duration,
    pub cycles: usize,
    pub speed_mps: f64,
    pub vehicle: VehicleParams,
    pub path: Path,
    pub initial_offset: Pose,
    pub truth: TruthConfig,
    pub sensor_profile: SensorProfileKind,
    pub sensors: SensorConfig,
    pub mpc: MpcConfig,
    pub nmpc: NmpcConfig,
    pub estimator: EstimatorConfig,
    /// Wheel acceleration limit the MPC must respect (rate bound = this × period).
    pub max_wheel_accel_rad_s2: f64,
    /// Impassable slopes found in the scenario's terrain (empty without terrain).
    pub obstacles: Vec<Obstacle>,
    pub terrain_file: Option<String>,
    /// The scenario's own `calibration = "…"` (resolved by `node::spec`).
    pub calibration_file: Option<String>,
    pub replan: ReplanConfig,
    pub join: JoinConfig,
}

impl Scenario {
    /// Parses and validates scenario TOML; `origin` names the file in every error. A terrain
    /// file can only be one of the embedded ones here: files beside the scenario are read by
    /// `node::spec`, the one resolver of scenario files (see [`Self::from_toml_str_with`]).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ScenarioError> {
        Self::from_toml_str_with(text, origin, &|name| {
            embedded_terrain(name)
                .map(str::to_string)
                .ok_or_else(|| "not an embedded terrain file".to_string())
        })
    }

    /// As [`Self::from_toml_str`], reading the terrain file through `read_terrain` (the caller
    /// resolves it relative to the scenario file).
    pub fn from_toml_str_with(
        text: &str,
        origin: &str,
        read_terrain: &dyn Fn(&str) -> Result<String, String>,
    ) -> Result<Self, ScenarioError> {
        let raw: RawScenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        let o = || origin.to_string();
        let range =
            |field: &'static str, value: String, allowed: &'static str| ScenarioError::OutOfRange {
                origin: o(),
                field,
                value,
                allowed,
            };
        if !(raw.period_s.is_finite() && (0.01..=10.0).contains(&raw.period_s)) {
            return Err(range("period_s", raw.period_s.to_string(), "0.01..=10.0 s"));
        }
        if !(1..=MAX_CYCLES).contains(&raw.cycles) {
            return Err(range("cycles", raw.cycles.to_string(), "1..=4000000"));
        }
        let vehicle: VehicleParams = section(origin, "vehicle", raw.vehicle)?;
        vehicle
            .validate()
            .map_err(|e| section_err(origin, "vehicle", e))?;
        if !(raw.speed_mps.is_finite()
            && raw.speed_mps > 0.0
            && raw.speed_mps <= vehicle.max_speed_mps)
        {
            return Err(range(
                "speed_mps",
                raw.speed_mps.to_string(),
                "0 < speed_mps <= vehicle.max_speed_mps (1.5 m/s by default)",
            ));
        }
        let accel = raw.max_wheel_accel_rad_s2.unwrap_or(0.5);
        if !(accel.is_finite() && (0.01..=50.0).contains(&accel)) {
            return Err(range(
                "max_wheel_accel_rad_s2",
                accel.to_string(),
                "0.01..=50.0 rad/s²",
            ));
        }
        let start = raw.start.map_or(Pose::default(), |s| {
            Pose::new(s.x_m, s.y_m, s.heading_deg.to_radians())
        });
        let initial_offset = raw.initial_offset.map_or(Pose::default(), |s| {
            Pose::new(s.x_m, s.y_m, s.heading_deg.to_radians())
        });
        if !start.is_finite() || !initial_offset.is_finite() {
            return Err(range("start", "non-finite".into(), "finite numbers"));
        }
        let path = Path::new(start, raw.route).map_err(|e| route_err(origin, e))?;
        let truth: TruthConfig = section(origin, "truth", raw.truth)?;
        truth
            .validate()
            .map_err(|e| section_err(origin, "truth", e))?;
        let sensors = sensors_for(origin, raw.sensor_profile, raw.sensors)?;
        let mpc: MpcConfig = section(origin, "mpc", raw.mpc)?;
        mpc.validate().map_err(|e| section_err(origin, "mpc", e))?;
        let nmpc: NmpcConfig = section(origin, "nmpc", raw.nmpc)?;
        nmpc.validate()
            .map_err(|e| section_err(origin, "nmpc", e))?;
        let estimator: EstimatorConfig = section(origin, "estimator", raw.estimator)?;
        estimator
            .validate()
            .map_err(|e| section_err(origin, "estimator", e))?;
        let replan: ReplanConfig = section(origin, "replan", raw.replan)?;
        replan
            .validate()
            .map_err(|e| section_err(origin, "replan", e))?;
        let join: JoinConfig = section(origin, "join", raw.join)?;
        join.validate()
            .map_err(|e| section_err(origin, "join", e))?;
        let slope = TerrainConfig {
            max_slope_deg: raw.max_slope_deg.unwrap_or(10.0),
        };
        slope
            .validate()
            .map_err(|e| range("max_slope_deg", e.to_string(), "see message"))?;
        let mut replan = replan;
        let obstacles = match &raw.terrain {
            None => Vec::new(),
            Some(file) => {
                let terr = |message: String| ScenarioError::Terrain {
                    origin: o(),
                    file: file.clone(),
                    message,
                };
                let text = read_terrain(file).map_err(terr)?;
                let grid =
                    crate::plan::terrain_from_str(&text, file).map_err(|e| terr(e.to_string()))?;
                // Detours stay on the mapped ground.
                replan.bounds = Some(grid.extent());
                grid.obstacles(&slope).map_err(|e| terr(e.to_string()))?
            }
        };
        Ok(Self {
            origin: origin.to_string(),
            obstacles,
            terrain_file: raw.terrain,
            calibration_file: raw.calibration,
            replan,
            join,
            name: raw.name,
            description: raw.description,
            seed: raw.seed,
            period: Duration::from_secs_f64(raw.period_s),
            cycles: raw.cycles,
            speed_mps: raw.speed_mps,
            vehicle,
            path,
            initial_offset,
            truth,
            sensor_profile: raw.sensor_profile,
            sensors,
            mpc,
            nmpc,
            estimator,
            max_wheel_accel_rad_s2: accel,
        })
    }

    /// One of the embedded scenarios by name.
    pub fn builtin(name: &str) -> Result<Self, ScenarioError> {
        let text = BUILTIN
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, t)| *t)
            .ok_or_else(|| ScenarioError::UnknownBuiltin {
                name: name.to_string(),
                available: BUILTIN
                    .iter()
                    .map(|(n, _)| *n)
                    .collect::<Vec<_>>()
                    .join(", "),
            })?;
        Self::from_toml_str(text, &format!("builtin:{name}"))
    }

    pub fn period_s(&self) -> f64 {
        self.period.as_secs_f64()
    }

    /// The sampled reference with padding for the prediction horizon.
    pub fn reference(&self) -> Result<Reference, ScenarioError> {
        Reference::sample(
            &self.path,
            &self.vehicle,
            self.speed_mps,
            self.period_s(),
            self.cycles,
            self.mpc.np + 2,
        )
        .map_err(|e| route_err(&self.origin, e))
    }

    /// Hard input limits for the MPC (nominal wheel speeds).
    pub fn input_limits(&self) -> InputLimits {
        let u_max = self.vehicle.max_wheel_speed_rad_s();
        InputLimits {
            u_min_rad_s: -u_max,
            u_max_rad_s: u_max,
            du_max_rad_s: self.max_wheel_accel_rad_s2 * self.period_s(),
        }
    }
}

fn route_err(origin: &str, e: RouteError) -> ScenarioError {
    section_err(origin, "route", e)
}

fn section_err(origin: &str, section: &'static str, e: impl std::fmt::Display) -> ScenarioError {
    ScenarioError::Section {
        origin: origin.to_string(),
        section,
        message: e.to_string(),
    }
}

/// Deserialises an optional sub-table into a config type whose missing fields take defaults.
fn section<T: serde::de::DeserializeOwned + Default>(
    origin: &str,
    name: &'static str,
    table: Option<toml::Table>,
) -> Result<T, ScenarioError> {
    match table {
        None => Ok(T::default()),
        Some(t) => T::deserialize(toml::Value::Table(t)).map_err(|e| section_err(origin, name, e)),
    }
}

/// The sensor profile's configuration with the file's `[sensors]` fields laid over it.
fn sensors_for(
    origin: &str,
    kind: SensorProfileKind,
    overrides: Option<toml::Table>,
) -> Result<SensorConfig, ScenarioError> {
    let cfg = match overrides {
        None => SensorConfig::profile(kind),
        Some(mut table) => {
            if !table.contains_key("profile") {
                let name =
                    toml::Value::try_from(kind).map_err(|e| section_err(origin, "sensors", e))?;
                table.insert("profile".into(), name);
            }
            SensorConfig::deserialize(toml::Value::Table(table))
                .map_err(|e| section_err(origin, "sensors", e))?
        }
    };
    cfg.validate()
        .map_err(|e| section_err(origin, "sensors", e))?;
    Ok(cfg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_parse() {
        for (name, _) in BUILTIN {
            let s = Scenario::builtin(name).unwrap();
            assert_eq!(&s.name, name);
            let r = s.reference().unwrap();
            assert!(r.len() > s.cycles + s.mpc.np);
        }
        let c1 = Scenario::builtin("case1").unwrap();
        assert_eq!(c1.cycles, 100);
        assert_eq!(c1.period, Duration::from_secs(1));
        assert!((c1.path.length_m() - (68.0 + 10.0 * std::f64::consts::PI)).abs() < 1e-9);
    }

    #[test]
    fn bad_value_names_file_field_and_range() {
        let text =
            include_str!("../scenarios/case1.toml").replace("period_s = 1.0", "period_s = 0.0");
        let e = Scenario::from_toml_str(&text, "my/case.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("my/case.toml") && e.contains("period_s") && e.contains("0.01..=10.0"),
            "{e}"
        );
        let text =
            include_str!("../scenarios/case1.toml").replace("speed_mps = 1.0", "speed_mps = 3.0");
        let e = Scenario::from_toml_str(&text, "x.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("speed_mps") && e.contains("max_speed_mps"),
            "{e}"
        );
    }

    #[test]
    fn unknown_field_is_rejected() {
        let text = format!("{}\nbogus = 1\n", include_str!("../scenarios/case1.toml"));
        let e = Scenario::from_toml_str(&text, "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.toml") && e.contains("bogus"), "{e}");
    }

    #[test]
    fn nested_section_errors_name_the_section() {
        let text = format!(
            "{}\n[mpc]\nnp = 0\n",
            include_str!("../scenarios/case1.toml")
        );
        let e = Scenario::from_toml_str(&text, "x.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("x.toml") && e.contains("[mpc]") && e.contains("np"),
            "{e}"
        );
    }
}
