//! The run's recipe: everything needed to rebuild the same supervisor core (scenario text or
//! built-in name, seed and period overrides, start mode, controller, correction, calibration,
//! safety table, time scale). Stored in every recording, so `benthic replay` rebuilds the core
//! the log was made with; the CLI builds its missions through it too, so both paths agree.

use crate::auth::{KeyId, KeyRing, Verifier};
use crate::correction::Calibration;
use crate::node::core::RuntimeCore;
use crate::node::mission::{Mission, StartMode};
pub use crate::node::spec::{DEFAULT_CALIBRATION, Source};
use crate::safety::SafetyConfig;
use crate::scenario::Scenario;
use crate::supervisor::ControllerChoice;
use crate::supervisor::resume::{MissionSnapshot, SavedMission};
use crate::wire::dbc::Codec;
use serde::{Deserialize, Serialize};
use std::time::Duration;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum RecipeError {
    #[error(transparent)]
    Scenario(#[from] crate::scenario::ScenarioError),
    #[error(transparent)]
    Spec(#[from] crate::node::spec::SpecError),
    #[error("recipe: {0}")]
    Mission(#[from] crate::node::mission::MissionError),
    #[error("recipe: {0}")]
    Dbc(#[from] crate::wire::dbc::DbcError),
    #[error("recipe.{field} = {value:?} is not valid; allowed {allowed}")]
    Field {
        field: &'static str,
        value: String,
        allowed: &'static str,
    },
    #[error("{scenario}: qp_solver (--qp) {solver:?}: {message}")]
    QpSolver {
        scenario: String,
        solver: String,
        message: String,
    },
    #[error("recipe is not valid JSON: {0}")]
    Json(String),
    #[error(
        "the recorded run authenticated surface commands with key {key}: give its key file \
         (--command-key) to replay them"
    )]
    KeyNeeded { key: KeyId },
    #[error(
        "--command-key: the recorded run used key {recorded} (previous {recorded_previous:?}), this file holds {given} (previous {given_previous:?})"
    )]
    KeyMismatch {
        recorded: KeyId,
        recorded_previous: Option<KeyId>,
        given: KeyId,
        given_previous: Option<KeyId>,
    },
}

/// How the recorded run verified surface commands: its keys (by id, never the key) and the
/// freshness it started above, so that a replay with the same key file decides the same.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecipeAuth {
    pub key: KeyId,
    pub previous: Option<KeyId>,
    pub above: u64,
}

impl RecipeAuth {
    /// Of a verifier before its first command.
    pub fn of(v: &Verifier) -> Self {
        let (key, previous) = v.key_ids().unwrap_or((KeyId(0), None));
        Self {
            key,
            previous,
            above: v.last(),
        }
    }
}

/// See the module doc.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunRecipe {
    pub scenario: Source,
    pub seed: Option<u64>,
    /// `--period-ms` override, in ns.
    pub period_ns: Option<u64>,
    pub start: StartMode,
    pub controller: ControllerChoice,
    pub correction: bool,
    /// `Builtin("paper-2024")` is the embedded default.
    pub calibration: Source,
    pub safety: SafetyConfig,
    pub time_scale: f64,
    /// `sim --qp`: the LTV-MPC's QP solver, over the scenario's `[mpc] qp_solver`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub qp_solver: Option<crate::control::QpSolver>,
    /// `None`: no command key (only EStop was honoured), and recordings from before the
    /// command path was authenticated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub command_auth: Option<RecipeAuth>,
    /// The run kept its mission's progress, starting from what its state directory held
    /// (`None`: it kept none, as `sim` and recordings from before missions survived restarts).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mission: Option<RecipeMission>,
}

/// What the state directory held for the recorded run's mission at its start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecipeMission {
    /// The saved progress (none: a new mission).
    pub saved: Option<MissionSnapshot>,
    /// Why a state file for this mission could not be used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unusable: Option<String>,
}

impl RecipeMission {
    pub fn of(saved: Option<&SavedMission>) -> Self {
        match saved {
            Some(SavedMission::Snapshot(s)) => Self {
                saved: Some(s.clone()),
                unusable: None,
            },
            Some(SavedMission::Unusable(why)) => Self {
                saved: None,
                unusable: Some(why.clone()),
            },
            None => Self {
                saved: None,
                unusable: None,
            },
        }
    }

    pub fn saved(&self) -> Option<SavedMission> {
        match (&self.saved, &self.unusable) {
            (_, Some(why)) => Some(SavedMission::Unusable(why.clone())),
            (Some(s), None) => Some(SavedMission::Snapshot(s.clone())),
            (None, None) => None,
        }
    }
}

impl RunRecipe {
    /// Defaults of `benthic run` for a built-in scenario.
    pub fn builtin(scenario: &str, controller: ControllerChoice) -> Self {
        Self {
            scenario: Source::Builtin(scenario.to_string()),
            seed: None,
            period_ns: None,
            start: StartMode::Flying,
            controller,
            correction: true,
            calibration: Source::Builtin(DEFAULT_CALIBRATION.to_string()),
            safety: SafetyConfig::default(),
            time_scale: 1.0,
            qp_solver: None,
            command_auth: None,
            mission: None,
        }
    }

    /// Defaults of `benthic run` for the scenario `spec` names and an optional calibration
    /// file, both resolved against `base_dir` (the working directory for flags) by
    /// `node::spec`, the one resolver: a calibration the scenario names is used unless one is
    /// given.
    pub fn resolve(
        spec: &str,
        calibration: Option<&std::path::Path>,
        base_dir: &std::path::Path,
        files: &dyn crate::node::spec::FileSource,
        controller: ControllerChoice,
    ) -> Result<Self, RecipeError> {
        use crate::node::spec;
        let scenario = spec::scenario_source(spec, base_dir, files)?;
        let explicit = calibration
            .map(|p| spec::calibration_source(Some(p), base_dir, files))
            .transpose()?;
        Ok(Self {
            calibration: spec::effective_calibration(explicit, &scenario),
            scenario,
            ..Self::builtin("case1", controller)
        })
    }

    pub fn scenario(&self) -> Result<Scenario, RecipeError> {
        let mut s = self.scenario.scenario()?;
        if let Some(seed) = self.seed {
            s.seed = seed;
        }
        if let Some(q) = self.qp_solver {
            s.mpc.qp_solver = q;
            s.mpc.validate().map_err(|e| RecipeError::QpSolver {
                scenario: s.origin.clone(),
                solver: format!("{q:?}").to_lowercase(),
                message: e.to_string(),
            })?;
        }
        Ok(s)
    }

    pub fn calibration(&self) -> Result<Calibration, RecipeError> {
        Ok(self.calibration.calibration()?)
    }

    pub fn mission(&self) -> Result<Mission, RecipeError> {
        let period = self.period_ns.map(Duration::from_nanos);
        Ok(Mission::new(self.scenario()?, period, self.start)?)
    }

    /// A fresh core, exactly as `benthic run` builds it (without a command key).
    pub fn core(&self) -> Result<RuntimeCore, RecipeError> {
        self.core_with(None)
    }

    /// [`Self::core`] verifying commands with `keys` as the recorded run did: the same key
    /// ids, from the same freshness.
    pub fn core_with(&self, keys: Option<KeyRing>) -> Result<RuntimeCore, RecipeError> {
        let m = self.mission()?;
        let calibration = self.calibration()?;
        let mut sup = m.supervisor(
            self.controller,
            self.correction,
            &calibration,
            &self.safety,
            self.time_scale,
        )?;
        if let Some(rm) = &self.mission {
            let s = &m.scenario;
            sup = sup.with_mission(
                m.route_id(&calibration),
                s.path.clone(),
                s.speed_mps,
                rm.saved(),
            );
        }
        let codec = Codec::embedded()?;
        if let Some(a) = self.command_auth {
            let Some(mut ring) = keys else {
                return Err(RecipeError::KeyNeeded { key: a.key });
            };
            let given_previous = ring.previous.as_ref().map(|k| k.id());
            // A previous key the run had already retired is not in the recipe.
            if a.previous.is_none() {
                ring.previous = None;
            }
            if ring.current.id() != a.key || ring.previous.as_ref().map(|k| k.id()) != a.previous {
                return Err(RecipeError::KeyMismatch {
                    recorded: a.key,
                    recorded_previous: a.previous,
                    given: ring.current.id(),
                    given_previous,
                });
            }
            sup = sup.with_command_auth(Verifier::new(ring, a.above), codec.command_id());
        }
        Ok(RuntimeCore::new(codec, sup))
    }

    pub fn to_json(&self) -> String {
        // A struct of strings, numbers and maps: serialisation cannot fail.
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Parses a recipe and checks its time scale (the one field every reader uses directly,
    /// `replay --onto` included, before any core is built).
    pub fn from_json(text: &str) -> Result<Self, RecipeError> {
        let mut v: serde_json::Value =
            serde_json::from_str(text).map_err(|e| RecipeError::Json(e.to_string()))?;
        // Recordings from before the command path was authenticated carry the rolling-counter
        // setting, which no longer exists (the freshness value replaced it).
        if let Some(s) = v.get_mut("safety").and_then(|s| s.as_object_mut()) {
            s.remove("counter_max_delta");
        }
        let r: Self = serde_json::from_value(v).map_err(|e| RecipeError::Json(e.to_string()))?;
        crate::node::mission::check_time_scale(r.time_scale)?;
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
    fn an_authenticated_recipe_needs_the_same_key_and_starts_at_the_recorded_freshness() {
        use crate::auth::CommandKey;
        let key = |b| CommandKey::from_bytes([b; 16]);
        let ring = |c, p: Option<u8>| KeyRing {
            current: key(c),
            previous: p.map(key),
        };
        let mut r = RunRecipe::builtin("case1", ControllerChoice::Mpc);
        r.command_auth = Some(RecipeAuth {
            key: key(1).id(),
            previous: None,
            above: 500,
        });
        let back = RunRecipe::from_json(&r.to_json()).expect("parses");
        assert_eq!(back, r);
        let e = r.core().err().expect("no key");
        assert!(e.to_string().contains("give its key file"), "{e}");
        let e = r.core_with(Some(ring(2, None))).err().expect("another key");
        assert!(matches!(e, RecipeError::KeyMismatch { .. }), "{e}");
        // a previous key the run had retired is dropped, not a mismatch
        let core = r.core_with(Some(ring(1, Some(3)))).expect("same key");
        let v = core.supervisor().command_verifier();
        assert_eq!(v.last(), 500);
        assert_eq!(v.key_ids(), Some((key(1).id(), None)));
        // a recording from before authentication: its counter setting is ignored
        let mut old: serde_json::Value =
            serde_json::from_str(&RunRecipe::builtin("case1", ControllerChoice::Mpc).to_json())
                .expect("json");
        old["safety"]["counter_max_delta"] = serde_json::json!(2);
        let old = old.to_string();
        let old = RunRecipe::from_json(&old).expect("an old recipe still parses");
        assert_eq!(old.command_auth, None);
        assert!(old.core().is_ok());
    }

    #[test]
    fn bad_fields_are_named() {
        let r = RunRecipe::builtin("case1", ControllerChoice::Mpc);
        let json = r.to_json().replace("\"flying\"", "\"sideways\"");
        let e = RunRecipe::from_json(&json).expect_err("bad start");
        assert!(
            e.to_string().contains("sideways") && e.to_string().contains("rest"),
            "{e}"
        );
        let mut r = r;
        r.start = StartMode::Rest;
        r.calibration = Source::Builtin("nope".into());
        assert!(r.calibration().is_err());
        assert!(RunRecipe::from_json("{\"x\":1}").is_err());
    }
}
