//! NMPC baselines on the nonlinear Euler model (Eq. 2) with the LTV-MPC's cost, horizons,
//! bounds and corridor, behind the same `Controller` interface and failure path:
//! [`Nmpc`] (Gauss–Newton SQP run to a stated tolerance, the paper's "NMPC") and
//! [`NmpcRti`] (real-time iteration: one full SQP step per cycle from the shifted previous
//! solution).
//!
//! Outcomes: `Solved` when the SQP converged (NMPC) or the single step was taken (RTI) and
//! every QP ended `Solved`; `ReducedAccuracy` when it stopped early with a usable iterate
//! (iteration or time budget, line-search stall, a later QP failing, an `AlmostSolved` QP);
//! `Fallback`/`Exhausted` exactly as `LtvMpc` when the first QP fails or the input is bad.
//! Of `MpcConfig`, `linearisation`, `feedforward_residual` and `qp_form` do not apply (the
//! model is used exactly; the layout is [`NmpcConfig::shooting`]).

use std::time::Duration;

use serde::{Deserialize, Serialize};
use tracing::warn;

use super::mpc::solver_settings;
use super::nmpc_qp::{MultipleShootingQp, ShootingQp, SingleShootingQp};
use super::nmpc_support::{FailureCounts, PlanKeeper, QpSolver};
use super::qp::{Plan, Setup};
use super::sqp::{Problem, SqpCore, SqpSettings};
use super::{
    ControlError, ControlOutput, Controller, InputLimits, MpcConfig, ReferenceWindow, SolveFailure,
    SolveOutcome,
};
use crate::model::{Pose, VehicleParams, WheelSpeeds};

pub use super::sqp::{SqpReport, SqpStop};

/// Layout of the QP subproblems.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Shooting {
    /// Decision ΔŨ and M; states by forward simulation (condensed, dense Hessian).
    Single,
    /// States, Ũ and M are variables; dynamics as equality rows (sparse, banded KKT).
    Multiple,
    /// Single while `np <= AUTO_SINGLE_SHOOTING_MAX_NP`, multiple above (measured in
    /// `benches/nmpc.rs`).
    Auto,
}

/// Largest prediction horizon for which [`Shooting::Auto`] picks single shooting. Measured
/// (`benches/nmpc.rs`, closed loop, medians, loaded 2-core machine): single is 1.5–1.7×
/// faster at (10,5), ~10 % faster at (20,10), multiple 1.3× faster at (40,20) and 2–3×
/// at (80,40), where the dense 2Nc Hessian and the cumulative-sum range rows dominate.
pub const AUTO_SINGLE_SHOOTING_MAX_NP: usize = 20;

impl Shooting {
    pub fn resolve(self, np: usize) -> Shooting {
        match self {
            Shooting::Auto if np <= AUTO_SINGLE_SHOOTING_MAX_NP => Shooting::Single,
            Shooting::Auto => Shooting::Multiple,
            other => other,
        }
    }
}

/// SQP settings of the NMPC controllers (the cost, horizons, bounds and corridor are the
/// LTV-MPC's `MpcConfig`, shared).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NmpcConfig {
    pub shooting: Shooting,
    /// SQP iterations per cycle of [`Nmpc`] (the RTI always takes one). Gauss–Newton
    /// needs 2–6 here; 20 bounds the worst case.
    pub max_sqp_iterations: u32,
    /// Converged when the QP step's ∞-norm (rad/s for inputs, m/rad for states and M)
    /// is at most this, or when two full steps contract at ρ ≤ 1/2 and the a-posteriori
    /// bound ρ/(1−ρ)·‖step‖∞ on the remaining distance is (saves the verifying QP; Gauss–
    /// Newton contracts at ρ ≈ 0.01 here). 1e-6 sits above Clarabel's ~1e-8 noise.
    pub step_tol: f64,
    /// Armijo sufficient-decrease constant of the ℓ1 merit line search.
    pub armijo: f64,
    /// Step-length reduction factor per backtrack.
    pub backtrack: f64,
    /// Backtracks before the line search gives up (the cycle then ends ReducedAccuracy).
    pub max_backtracks: u32,
}

impl Default for NmpcConfig {
    fn default() -> Self {
        Self {
            shooting: Shooting::Auto,
            max_sqp_iterations: 20,
            step_tol: 1e-6,
            armijo: 1e-4,
            backtrack: 0.5,
            max_backtracks: 12,
        }
    }
}

impl NmpcConfig {
    /// Checks every field; the error names the field, the value and the allowed range.
    pub fn validate(&self) -> Result<(), ControlError> {
        let check = |field, value: f64, lo: f64, hi: f64, allowed| {
            if value.is_finite() && value >= lo && value <= hi {
                Ok(())
            } else {
                Err(ControlError::OutOfRange {
                    field,
                    value,
                    allowed,
                })
            }
        };
        check(
            "nmpc.max_sqp_iterations",
            self.max_sqp_iterations as f64,
            1.0,
            1000.0,
            "1..=1000",
        )?;
        check("nmpc.step_tol", self.step_tol, 1e-12, 1e-1, "1e-12..=0.1")?;
        check("nmpc.armijo", self.armijo, 1e-8, 0.49, "1e-8..=0.49")?;
        check("nmpc.backtrack", self.backtrack, 0.1, 0.9, "0.1..=0.9")?;
        check(
            "nmpc.max_backtracks",
            self.max_backtracks as f64,
            0.0,
            60.0,
            "0..=60",
        )?;
        Ok(())
    }
}

/// Counters since construction (never reset by [`Controller::reset`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NmpcStats {
    pub cycles: u64,
    pub solved: u64,
    pub reduced_accuracy: u64,
    pub failures: u64,
    pub invalid_inputs: u64,
    pub fallbacks: u64,
    pub exhausted: u64,
    pub rebuilds: u64,
    /// QP subproblems over all cycles.
    pub sqp_iterations: u64,
}

/// The controller both public types wrap.
struct SqpController {
    name: &'static str,
    mpc: MpcConfig,
    cfg: NmpcConfig,
    shooting: Shooting,
    core: SqpCore,
    keeper: PlanKeeper,
    counts: FailureCounts,
    stats: NmpcStats,
    last: Option<SqpReport>,
}

impl SqpController {
    fn new(
        vehicle: VehicleParams,
        mpc: &MpcConfig,
        cfg: &NmpcConfig,
        limits: InputLimits,
        period: Duration,
        rti: bool,
    ) -> Result<Self, ControlError> {
        cfg.validate()?;
        let Setup { dt_s, prm, steps } = Setup::new(&vehicle, mpc, limits, period)?;
        let (np, nc) = (mpc.np, mpc.nc);
        let shooting = cfg.shooting.resolve(np);
        let qp = match shooting {
            Shooting::Multiple => ShootingQp::Multiple(MultipleShootingQp::new(prm, &steps)),
            _ => ShootingQp::Single(SingleShootingQp::new(prm, &steps)),
        };
        let settings = SqpSettings {
            max_iterations: if rti { 1 } else { cfg.max_sqp_iterations },
            step_tol: cfg.step_tol,
            armijo: cfg.armijo,
            backtrack: cfg.backtrack,
            max_backtracks: cfg.max_backtracks,
            line_search: !rti,
        };
        let solver = QpSolver::new(solver_settings(mpc.max_iter));
        let prob = Problem::new(np, nc, dt_s, &steps);
        let mut core = SqpCore::new(vehicle, prm, settings, prob, qp, solver);
        // Set the solver up on a synthetic problem (standing, heading 0.3 rad) so that the
        // first real cycle is already an in-place update.
        let poses = vec![Pose::new(0.0, 0.0, 0.3); np + 1];
        let inputs = vec![WheelSpeeds::ZERO; np + 1];
        let w = ReferenceWindow {
            poses: &poses,
            inputs: &inputs,
        };
        core.prob
            .load(&Pose::new(0.0, 0.0, 0.3), WheelSpeeds::ZERO, &w)
            .map_err(|f| ControlError::Setup {
                reason: format!("synthetic problem rejected: {f:?}"),
            })?;
        core.initial_guess();
        core.lin.linearise(&core.vehicle, &core.prob, &core.it);
        core.qp.assemble(&core.prob, &core.lin, &core.it);
        core.solver
            .setup(core.qp.data())
            .map_err(|reason| ControlError::Setup { reason })?;
        Ok(Self {
            name: if rti { "nmpc-rti" } else { "nmpc" },
            mpc: mpc.clone(),
            cfg: cfg.clone(),
            shooting,
            core,
            keeper: PlanKeeper::new(
                np,
                nc,
                mpc.max_consecutive_failures,
                limits,
                if rti { "nmpc-rti" } else { "nmpc" },
            ),
            counts: FailureCounts::default(),
            stats: NmpcStats::default(),
            last: None,
        })
    }

    fn failure(
        &mut self,
        failure: SolveFailure,
        u_prev: WheelSpeeds,
        iterations: u32,
        solver_time: Duration,
    ) -> ControlOutput {
        self.stats.failures += 1;
        self.last = None;
        let out =
            self.keeper
                .failure_output(failure, u_prev, iterations, solver_time, &mut self.counts);
        self.stats.fallbacks = self.counts.fallbacks;
        self.stats.exhausted = self.counts.exhausted;
        self.stats.rebuilds = self.core.solver.rebuilds;
        out
    }

    fn step(&mut self, state: &Pose, u_prev: WheelSpeeds, w: &ReferenceWindow) -> ControlOutput {
        self.stats.cycles += 1;
        self.core.age_warm_start();
        if let Err(fault) = self.core.prob.load(state, u_prev, w) {
            self.stats.invalid_inputs += 1;
            warn!(?fault, controller = self.name, "NMPC input rejected");
            return self.failure(SolveFailure::InvalidInput(fault), u_prev, 0, Duration::ZERO);
        }
        self.core.initial_guess();
        let rep = match self.core.run() {
            Ok(rep) => rep,
            Err(f) => {
                self.stats.sqp_iterations += 1;
                return self.failure(f.failure, u_prev, f.qp_iterations, f.solver_time);
            }
        };
        self.stats.sqp_iterations += u64::from(rep.sqp_iterations);
        self.stats.rebuilds = self.core.solver.rebuilds;
        self.core.write_plan(&mut self.keeper.plan);
        self.core.keep_warm_start();
        let command = self.keeper.accept(u_prev);
        let clean = matches!(rep.stop, SqpStop::Converged | SqpStop::SingleStep);
        let outcome = if clean && rep.reduced_qps == 0 {
            self.stats.solved += 1;
            SolveOutcome::Solved
        } else {
            self.stats.reduced_accuracy += 1;
            warn!(stop = ?rep.stop, step = rep.step_norm, controller = self.name, "NMPC stopped early");
            SolveOutcome::ReducedAccuracy
        };
        self.last = Some(rep);
        ControlOutput {
            command,
            outcome,
            iterations: rep.qp_iterations,
            solver_time: rep.solver_time,
            slack: self.keeper.plan.slack_m,
            consecutive_failures: 0,
            predicted: self.keeper.plan.predicted.clone(),
        }
    }

    fn reset(&mut self) {
        self.keeper.reset();
        self.core.forget_warm_start();
    }
}

macro_rules! sqp_controller {
    ($(#[$doc:meta])* $name:ident, $rti:expr) => {
        $(#[$doc])*
        pub struct $name(SqpController);

        impl $name {
            pub fn new(
                vehicle: VehicleParams,
                mpc: &MpcConfig,
                nmpc: &NmpcConfig,
                limits: InputLimits,
                period: Duration,
            ) -> Result<Self, ControlError> {
                SqpController::new(vehicle, mpc, nmpc, limits, period, $rti).map(Self)
            }

            pub fn stats(&self) -> NmpcStats {
                self.0.stats
            }

            /// SQP statistics of the last cycle that produced a solution.
            pub fn last_report(&self) -> Option<SqpReport> {
                self.0.last
            }

            /// The QP layout in use (`Auto` resolved).
            pub fn shooting(&self) -> Shooting {
                self.0.shooting
            }

            pub fn mpc_config(&self) -> &MpcConfig {
                &self.0.mpc
            }

            pub fn nmpc_config(&self) -> &NmpcConfig {
                &self.0.cfg
            }

            /// The last successful plan, while it may still be used for a fallback.
            pub fn plan(&self) -> Option<&Plan> {
                self.0.keeper.valid.then_some(&self.0.keeper.plan)
            }
        }

        impl std::fmt::Debug for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.debug_struct(stringify!($name))
                    .field("mpc", &self.0.mpc)
                    .field("nmpc", &self.0.cfg)
                    .field("shooting", &self.0.shooting)
                    .field("stats", &self.0.stats)
                    .finish_non_exhaustive()
            }
        }

        impl Controller for $name {
            fn name(&self) -> &'static str {
                self.0.name
            }

            fn step(
                &mut self,
                state: &Pose,
                u_prev: WheelSpeeds,
                reference: &ReferenceWindow,
            ) -> ControlOutput {
                self.0.step(state, u_prev, reference)
            }

            fn reset(&mut self) {
                self.0.reset()
            }
        }
    };
}

sqp_controller!(
    /// NMPC: Gauss–Newton SQP with an ℓ1-merit Armijo line search, iterated until the
    /// step's ∞-norm is below `step_tol` (or `max_sqp_iterations` / the time budget).
    Nmpc,
    false
);

sqp_controller!(
    /// Real-time-iteration NMPC: one Gauss–Newton QP per cycle, linearised at the previous
    /// solution shifted by one step, full step (no line search).
    NmpcRti,
    true
);

#[cfg(test)]
#[path = "nmpc_tests.rs"]
mod tests;

#[cfg(test)]
#[path = "nmpc_loop_tests.rs"]
mod loop_tests;
