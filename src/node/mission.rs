//! A scenario prepared for the CAN runtime, identically in both processes (`benthic run` and
//! `benthic vehicle-sim`): the control period, the sampled reference, the route's segment ends
//! (for "finish the segment, then hold" on a surface-link loss) and the start convention.
//!
//! Control period: the scenario's `period_s` (Case 1: the paper's 1 s) unless overridden; an
//! override resamples the reference and scales the cycle count so the route keeps its duration.
//! The MPC tuning stays the scenario's (`[mpc]` in the file): a 10 Hz scenario should carry its
//! own horizon (see `tests/data/case1-10hz.toml`).

use crate::correction::Calibration;
use crate::inputs::Track;
use crate::model::{Pose, WheelSpeeds};
use crate::route::path::Reference;
use crate::route::replan::Replanner;
use crate::safety::SafetyConfig;
use crate::scenario::{MAX_CYCLES, Scenario, ScenarioError};
use crate::supervisor::{ControllerChoice, Supervisor, SupervisorConfig, SupervisorError};
use serde::{Deserialize, Serialize};
use std::time::Duration;
use thiserror::Error;

/// How the run begins (`--start`, `[mission] start`, a recipe's `start`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum StartMode {
    /// As `benthic sim` and the paper's set-up: the vehicle is already driving at the
    /// reference's initial wheel speeds when the route clock starts. The vehicle-sim holds its
    /// truth model at rest until the first enabled setpoint, then launches it at that speed.
    #[default]
    Flying,
    /// From rest: the supervisor's first move starts from zero wheel speeds.
    Rest,
}

impl StartMode {
    /// Its name in configs, recipes and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Flying => "flying",
            Self::Rest => "rest",
        }
    }
}

#[derive(Debug, Error)]
pub enum MissionError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Supervisor(#[from] SupervisorError),
    #[error("period = {value_s} s is out of range; allowed 0.01..=10 s")]
    Period { value_s: f64 },
    #[error("time_scale = {value:?} is out of range; allowed 0.01..=1000")]
    TimeScale { value: f64 },
    #[error(
        "the scenario's {duration_s} s at a period of {period_s} s is {cycles} cycles; allowed 1..={max} (a longer period or a shorter scenario)",
        max = MAX_CYCLES
    )]
    Cycles {
        cycles: f64,
        period_s: f64,
        duration_s: f64,
    },
    #[error("re-planning: {0}")]
    Replan(String),
}

/// A scenario ready to drive over CAN.
#[derive(Debug, Clone)]
pub struct Mission {
    pub scenario: Scenario,
    pub reference: Reference,
    /// Cycles at which each route segment ends (ascending; the last is the route's end).
    pub segment_ends: Vec<usize>,
    pub start: StartMode,
}

/// Checks a `--time-scale` value.
pub fn check_time_scale(k: f64) -> Result<f64, MissionError> {
    if k.is_finite() && (0.01..=1000.0).contains(&k) {
        Ok(k)
    } else {
        Err(MissionError::TimeScale { value: k })
    }
}

impl Mission {
    pub fn new(
        mut scenario: Scenario,
        period: Option<Duration>,
        start: StartMode,
    ) -> Result<Self, MissionError> {
        if let Some(p) = period {
            let value_s = p.as_secs_f64();
            if !(0.01..=10.0).contains(&value_s) {
                return Err(MissionError::Period { value_s });
            }
            let duration_s = scenario.period_s() * scenario.cycles as f64;
            let cycles = (duration_s / value_s).round().max(1.0);
            if cycles.is_nan() || cycles > MAX_CYCLES as f64 {
                return Err(MissionError::Cycles {
                    cycles,
                    period_s: value_s,
                    duration_s,
                });
            }
            scenario.cycles = cycles as usize;
            scenario.period = p;
        }
        let reference = scenario.reference()?;
        let step_m = scenario.speed_mps * scenario.period_s();
        let segment_ends = scenario.path.segment_end_cycles(step_m, scenario.cycles);
        Ok(Self {
            scenario,
            reference,
            segment_ends,
            start,
        })
    }

    pub fn period(&self) -> Duration {
        self.scenario.period
    }

    /// The true start pose (route start plus the scenario's initial offset).
    pub fn start_pose(&self) -> Pose {
        let r = self.scenario.path.start();
        let o = self.scenario.initial_offset;
        Pose::new(r.x_m + o.x_m, r.y_m + o.y_m, r.heading_rad + o.heading_rad)
    }

    /// Nominal wheel speeds at the start (zero from rest).
    pub fn initial_wheels(&self) -> WheelSpeeds {
        match self.start {
            StartMode::Flying => self.reference.input(0),
            StartMode::Rest => WheelSpeeds::ZERO,
        }
    }

    /// The supervisor for this mission. The solver budget is in iterations, so the time scale
    /// (checked here: both processes of a scaled run must agree on it) does not change it.
    pub fn supervisor(
        &self,
        controller: ControllerChoice,
        correction: bool,
        calibration: &Calibration,
        safety: &SafetyConfig,
        time_scale: f64,
    ) -> Result<Supervisor, MissionError> {
        check_time_scale(time_scale)?;
        let s = &self.scenario;
        let cfg = SupervisorConfig {
            vehicle: s.vehicle,
            period: s.period,
            controller,
            correction,
            mpc: s.mpc.clone(),
            nmpc: s.nmpc.clone(),
            limits: s.input_limits(),
            estimator: s.estimator,
        };
        let mut sup = Supervisor::new(
            cfg,
            self.reference.clone(),
            calibration.clone(),
            self.initial_wheels(),
            safety,
        )?
        .with_segment_ends(self.segment_ends.clone())
        .with_join(s.join, s.path.clone(), s.speed_mps);
        if !s.obstacles.is_empty() {
            // As `benthic sim`: obstacles are re-planned around online.
            let replanner = Replanner::new(s.path.clone(), s.obstacles.clone(), s.replan)
                .map_err(|e| MissionError::Replan(e.to_string()))?;
            sup = sup.with_replanner(replanner, s.speed_mps);
        }
        Ok(sup)
    }

    /// The mission's identity for its saved progress (`supervisor::resume::route_id`): route,
    /// speed, period, the terrain's obstacles and the correction.
    pub fn route_id(&self, calibration: &Calibration) -> String {
        let s = &self.scenario;
        crate::supervisor::resume::route_id(
            &s.path,
            s.speed_mps,
            s.period,
            &s.obstacles,
            calibration,
        )
    }

    /// Motor setpoints (after correction) the vehicle is launched with in a flying start.
    pub fn launch_setpoints(&self, calibration: &Calibration, correction: bool) -> WheelSpeeds {
        let u = self.initial_wheels();
        if !correction {
            return u;
        }
        let r = self.scenario.vehicle.wheel_radius_m;
        let side = |t: Track, w: f64| {
            let curve = match t {
                Track::Left => &calibration.left,
                Track::Right => &calibration.right,
            };
            curve.wheel_speed_for(r * w).wheel_speed_rad_s
        };
        WheelSpeeds::new(
            side(Track::Left, u.left_rad_s),
            side(Track::Right, u.right_rad_s),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn case1_keeps_its_period_and_segment_ends_fall_on_the_lanes() {
        let m = Mission::new(
            Scenario::builtin("case1").expect("builtin"),
            None,
            StartMode::Flying,
        )
        .expect("mission");
        assert_eq!(m.period(), Duration::from_secs(1));
        // 34 m lane, 31.4 m turn, 34 m lane at 1 m per cycle (the route's 100 cycles run
        // 0.6 m past its end).
        assert_eq!(m.segment_ends, vec![34, 66, 100]);
        assert!(m.initial_wheels().left_rad_s > 1.0);
    }

    #[test]
    fn a_period_override_resamples_and_keeps_the_duration() {
        let m = Mission::new(
            Scenario::builtin("case1").expect("builtin"),
            Some(Duration::from_millis(100)),
            StartMode::Rest,
        )
        .expect("mission");
        assert_eq!(m.scenario.cycles, 1000);
        assert_eq!(m.segment_ends, vec![340, 655, 995]);
        assert_eq!(m.initial_wheels(), WheelSpeeds::ZERO);
        let e = Mission::new(
            Scenario::builtin("case1").expect("builtin"),
            Some(Duration::from_millis(1)),
            StartMode::Rest,
        )
        .expect_err("too short");
        assert!(e.to_string().contains("0.01..=10"), "{e}");
    }

    #[test]
    fn the_solver_budget_does_not_depend_on_the_time_scale_and_the_scale_is_checked() {
        let m = Mission::new(
            Scenario::builtin("case1").expect("builtin"),
            None,
            StartMode::Flying,
        )
        .expect("mission");
        let cal = Calibration::paper_2024();
        let s = SafetyConfig::default();
        let sup = m
            .supervisor(ControllerChoice::MpcKf, true, &cal, &s, 20.0)
            .expect("builds");
        assert_eq!(
            sup.config().mpc,
            m.scenario.mpc,
            "iterations, not wall time"
        );
        assert!(
            m.supervisor(ControllerChoice::MpcKf, true, &cal, &s, 0.0)
                .is_err()
        );
        let launch = m.launch_setpoints(&cal, true);
        assert!(launch.left_rad_s > m.initial_wheels().left_rad_s * 0.8);
    }
}
