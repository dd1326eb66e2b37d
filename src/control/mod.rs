//! Trajectory-tracking controllers: the common `Controller` interface, its inputs/outputs and
//! typed solve outcomes, and the LTV-MPC of the paper (Eq. 4–10) solved with Clarabel.
//!
//! Failure handling contract (what the supervisor sees in [`ControlOutput::outcome`]):
//! - `Solved` / `ReducedAccuracy`: the QP was solved; the command is u(t−1) + Δu(t|t).
//! - `Fallback(f)`: the solve failed with `f`; the previous plan shifted by one more step was
//!   applied (clamped to the limits relative to the real `u_prev`).
//! - `Exhausted(f)`: the solve failed and no plan is left (more than K consecutive failures,
//!   the plan has no further move, or there never was one). The command is a controlled
//!   deceleration: each wheel steps toward 0 by at most `du_max` from `u_prev`. The
//!   supervisor must enter its Stopping mode on `Exhausted`.

pub mod config;
pub mod dense;
mod fallback;
pub mod mpc;
pub mod nmpc;
mod nmpc_qp;
mod nmpc_support;
pub mod predict;
pub mod qp;
pub mod refgen;
pub mod sparse;
mod sqp;
#[cfg(test)]
mod testref;

use std::time::Duration;

use thiserror::Error;

use crate::model::{ModelError, Pose, WheelSpeeds};

pub use config::{InputLimits, Linearisation, MpcConfig, QpForm, QpSolver, corridor_steps};
pub use mpc::LtvMpc;
pub use nmpc::{Nmpc, NmpcConfig, NmpcRti, Shooting};

/// A trajectory-tracking controller run once per control period.
pub trait Controller {
    fn name(&self) -> &'static str;
    /// state: current pose estimate; u_prev: wheel speeds (nominal, rad/s) applied in the
    /// previous cycle; reference: the window starting at the current time.
    fn step(
        &mut self,
        state: &Pose,
        u_prev: WheelSpeeds,
        reference: &ReferenceWindow,
    ) -> ControlOutput;
    /// Forgets the plan and the failure count (e.g. after a mode change).
    fn reset(&mut self);
    /// The disturbance estimate the next steps' predictions should include. Controllers whose
    /// model has no disturbance input ignore it (the default).
    fn set_disturbance(&mut self, _disturbance: Disturbance) {}
}

/// Disturbances an offset-free controller predicts with (from the estimator's disturbance
/// states): the current's velocity over ground and each track's slip fraction, so that the
/// true track speed is (1 + slip) times the nominal one.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Disturbance {
    pub current_east_mps: f64,
    pub current_north_mps: f64,
    pub slip_left: f64,
    pub slip_right: f64,
    /// Skid-steering efficiency e: yaw rate = (1 + e)·(v_r − v_l)/B, i.e. an effective gauge
    /// B/(1 + e).
    pub yaw_efficiency: f64,
}

impl Disturbance {
    pub fn is_zero(&self) -> bool {
        self.current_east_mps == 0.0
            && self.current_north_mps == 0.0
            && self.slip_left == 0.0
            && self.slip_right == 0.0
            && self.yaw_efficiency == 0.0
    }

    /// Finite and within physical bounds (|current| ≤ 2 m/s, |slip| ≤ 0.5, |e| ≤ 0.6); otherwise the
    /// caller should predict without it.
    pub fn is_plausible(&self) -> bool {
        let ok = |v: f64, lim: f64| v.is_finite() && v.abs() <= lim;
        ok(self.current_east_mps, 2.0)
            && ok(self.current_north_mps, 2.0)
            && ok(self.slip_left, 0.5)
            && ok(self.slip_right, 0.5)
            && ok(self.yaw_efficiency, 0.6)
    }
}

/// The reference seen by the controller at time t.
#[derive(Debug, Clone, Copy)]
pub struct ReferenceWindow<'a> {
    /// x_r(t+j), j = 0..=Np (len >= Np+1); heading unwrapped (continuous).
    pub poses: &'a [Pose],
    /// inputs[0] = u_r(t-1), inputs[j] = u_r(t+j-1) for j = 1..=Np (len >= Np+1).
    pub inputs: &'a [WheelSpeeds],
}

impl ReferenceWindow<'_> {
    /// Checks the first `np + 1` entries exist and are finite.
    pub fn check(&self, np: usize) -> Result<(), InputFault> {
        let required = np + 1;
        if self.poses.len() < required || self.inputs.len() < required {
            return Err(InputFault::WindowTooShort {
                poses: self.poses.len(),
                inputs: self.inputs.len(),
                required,
            });
        }
        for index in 0..required {
            if !self.poses[index].is_finite() || !self.inputs[index].is_finite() {
                return Err(InputFault::NonFiniteReference { index });
            }
        }
        Ok(())
    }
}

/// Result of one control cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlOutput {
    /// Nominal wheel speeds to apply now, u(t) = u(t−1) + Δu(t|t).
    pub command: WheelSpeeds,
    pub outcome: SolveOutcome,
    /// Clarabel interior-point iterations of this cycle's solve (0 if none ran).
    pub iterations: u32,
    /// Solve time as reported by Clarabel (zero if no solve ran).
    pub solver_time: Duration,
    /// Corridor slack M of the applied solution (m); for a fallback, that of the plan used.
    pub slack: f64,
    pub consecutive_failures: u32,
    /// Predicted absolute poses x(t+1..t+Np) of the solution; for a fallback the remaining
    /// part of the shifted plan; empty when exhausted.
    pub predicted: Vec<Pose>,
}

/// What happened in a control cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SolveOutcome {
    Solved,
    /// Clarabel stopped at its reduced tolerances (`AlmostSolved`); the solution is applied.
    ReducedAccuracy,
    /// The solve failed; the previous plan shifted by one step was applied.
    Fallback(SolveFailure),
    /// The solve failed and no plan is left: decelerating, the supervisor must stop.
    Exhausted(SolveFailure),
}

impl SolveOutcome {
    /// True when this cycle's QP solution was applied.
    pub fn is_solution(&self) -> bool {
        matches!(self, SolveOutcome::Solved | SolveOutcome::ReducedAccuracy)
    }

    pub fn failure(&self) -> Option<SolveFailure> {
        match self {
            SolveOutcome::Fallback(f) | SolveOutcome::Exhausted(f) => Some(*f),
            _ => None,
        }
    }
}

/// Why a cycle produced no usable QP solution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SolveFailure {
    /// Clarabel returned without running (`Unsolved`).
    Unsolved,
    PrimalInfeasible,
    DualInfeasible,
    AlmostPrimalInfeasible,
    AlmostDualInfeasible,
    MaxIterations,
    MaxTime,
    NumericalError,
    InsufficientProgress,
    CallbackTerminated,
    /// Clarabel reported a solution containing NaN/inf.
    NonFiniteSolution,
    /// Clarabel panicked; the solver is rebuilt on the next cycle.
    SolverPanicked,
    /// Bad state, previous input or reference; nothing was solved.
    InvalidInput(InputFault),
    /// The solver could not be (re)built after a refused data update.
    SetupFailed,
}

/// What was wrong with the inputs of a cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputFault {
    NonFiniteState,
    NonFinitePreviousInput,
    NonFiniteReference {
        index: usize,
    },
    WindowTooShort {
        poses: usize,
        inputs: usize,
        required: usize,
    },
    /// The state is so far from the reference (> `MAX_TRACKING_ERROR_M`) that the
    /// linearisation is meaningless; treated as bad input rather than fed to the solver.
    StateFarFromReference,
    /// The assembled QP contained NaN/inf (overflow from extreme but finite inputs).
    NonFiniteProblemData,
}

/// Position errors beyond this are rejected as [`InputFault::StateFarFromReference`].
pub const MAX_TRACKING_ERROR_M: f64 = 1.0e4;

/// Errors from building a controller.
#[derive(Debug, Error)]
pub enum ControlError {
    #[error("{field} = {value} is out of range; allowed {allowed}")]
    OutOfRange {
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
    #[error(transparent)]
    Vehicle(#[from] ModelError),
    #[error("control period = {value_s} s is out of range; allowed 0.001..=60 s")]
    Period { value_s: f64 },
    #[error(
        "mpc.qp_solver = {solver} cannot solve mpc.qp_form = {form}; allowed: condensed or auto"
    )]
    SolverForm {
        solver: &'static str,
        form: &'static str,
    },
    #[error("Clarabel setup failed: {reason}")]
    Setup { reason: String },
}
