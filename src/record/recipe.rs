//! The run's recipe: everything needed to rebuild the same supervisor core (scenario text or
//! built-in name, seed and period overrides, start mode, controller, correction, calibration,
//! safety table, time scale). Stored in every recording, so `benthic replay` rebuilds the core
//! the log was made with; the CLI builds its missions through it too, so both paths agree.

use crate::correction::Calibration;
use crate::io::dbc::Codec;
use crate::runtime::core::RuntimeCore;
use crate::runtime::mission::{Mission, StartMode};
use crate::safety::SafetyConfig;
use crate::scenario::Scenario;
use crate::supervisor::ControllerChoice;
use serde::{Deserialize, Serialize};
use std::time::Duration;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum RecipeError {
    #[error("recipe: {0}")]
    Scenario(#[from] crate::scenario::ScenarioError),
    #[error("recipe: {0}")]
    Calibration(#[from] crate::correction::CorrectionError),
    #[error("recipe: {0}")]
    Mission(#[from] crate::runtime::mission::MissionError),
    #[error("recipe: {0}")]
    Dbc(#[from] crate::io::dbc::DbcError),
    #[error("recipe.{field} = {value:?} is not valid; allowed {allowed}")]
    Field {
        field: &'static str,
        value: String,
        allowed: &'static str,
    },
    #[error("recipe is not valid JSON: {0}")]
    Json(String),
}

/// Where a scenario or calibration came from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum Source {
    /// An embedded one, by name.
    Builtin(String),
    /// A file's full text, and the name it was read under (for error messages).
    Text { origin: String, text: String },
}

/// See the module doc.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunRecipe {
    pub scenario: Source,
    pub seed: Option<u64>,
    /// `--period-ms` override, in ns.
    pub period_ns: Option<u64>,
    /// "flying" or "rest".
    pub start: String,
    pub controller: ControllerChoice,
    pub correction: bool,
    /// `Builtin("paper-2024")` is the embedded default.
    pub calibration: Source,
    pub safety: SafetyConfig,
    pub time_scale: f64,
}

pub const DEFAULT_CALIBRATION: &str = "paper-2024";

impl RunRecipe {
    /// Defaults of `benthic run` for a built-in scenario.
    pub fn builtin(scenario: &str, controller: ControllerChoice) -> Self {
        Self {
            scenario: Source::Builtin(scenario.to_string()),
            seed: None,
            period_ns: None,
            start: "flying".to_string(),
            controller,
            correction: true,
            calibration: Source::Builtin(DEFAULT_CALIBRATION.to_string()),
            safety: SafetyConfig::default(),
            time_scale: 1.0,
        }
    }

    pub fn scenario(&self) -> Result<Scenario, RecipeError> {
        let mut s = match &self.scenario {
            Source::Builtin(name) => Scenario::builtin(name)?,
            Source::Text { origin, text } => Scenario::from_toml_str(text, origin)?,
        };
        if let Some(seed) = self.seed {
            s.seed = seed;
        }
        Ok(s)
    }

    pub fn calibration(&self) -> Result<Calibration, RecipeError> {
        match &self.calibration {
            Source::Builtin(name) if name == DEFAULT_CALIBRATION => Ok(Calibration::paper_2024()),
            Source::Builtin(name) => Err(RecipeError::Field {
                field: "calibration",
                value: name.clone(),
                allowed: "\"paper-2024\" or a file's text",
            }),
            Source::Text { origin, text } => Ok(Calibration::from_toml_str(text, origin)?),
        }
    }

    pub fn start_mode(&self) -> Result<StartMode, RecipeError> {
        StartMode::parse(&self.start).ok_or_else(|| RecipeError::Field {
            field: "start",
            value: self.start.clone(),
            allowed: "flying, rest",
        })
    }

    pub fn mission(&self) -> Result<Mission, RecipeError> {
        let period = self.period_ns.map(Duration::from_nanos);
        Ok(Mission::new(self.scenario()?, period, self.start_mode()?)?)
    }

    /// A fresh core, exactly as `benthic run` builds it.
    pub fn core(&self) -> Result<RuntimeCore, RecipeError> {
        let m = self.mission()?;
        let sup = m.supervisor(
            self.controller,
            self.correction,
            &self.calibration()?,
            &self.safety,
            self.time_scale,
        )?;
        Ok(RuntimeCore::new(Codec::embedded()?, sup))
    }

    pub fn to_json(&self) -> String {
        // A struct of strings, numbers and maps: serialisation cannot fail.
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Parses a recipe and checks its time scale (the one field every reader uses directly,
    /// `replay --onto` included, before any core is built).
    pub fn from_json(text: &str) -> Result<Self, RecipeError> {
        let r: Self = serde_json::from_str(text).map_err(|e| RecipeError::Json(e.to_string()))?;
        crate::runtime::mission::check_time_scale(r.time_scale)?;
        Ok(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_recipe_round_trips_and_rebuilds_the_mission() {
        let mut r = RunRecipe::builtin("case1", ControllerChoice::MpcAkf);
        r.seed = Some(7);
        r.period_ns = Some(100_000_000);
        let back = RunRecipe::from_json(&r.to_json()).expect("parses");
        assert_eq!(back, r);
        let m = back.mission().expect("mission");
        assert_eq!(m.scenario.seed, 7);
        assert_eq!(m.scenario.cycles, 1000);
        assert!(back.core().is_ok());
    }

    #[test]
    fn bad_fields_are_named() {
        let mut r = RunRecipe::builtin("case1", ControllerChoice::Mpc);
        r.start = "sideways".into();
        let e = r.mission().expect_err("bad start");
        assert!(e.to_string().contains("recipe.start"), "{e}");
        r.start = "rest".into();
        r.calibration = Source::Builtin("nope".into());
        assert!(r.calibration().is_err());
        assert!(RunRecipe::from_json("{\"x\":1}").is_err());
    }
}
