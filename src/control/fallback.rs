//! The failure contract of `control/mod.rs`, implemented once for every controller: the last
//! successful plan, the consecutive-failure count, the shifted previous plan while K failures
//! are not exceeded and the plan has moves left, then a rate-limited deceleration toward 0; and
//! the mapping of Clarabel's status onto [`SolveFailure`].

use std::time::Duration;

use clarabel::solver::SolverStatus;
use tracing::warn;

use super::qp::Plan;
use super::{ControlOutput, InputLimits, SolveFailure, SolveOutcome};
use crate::model::WheelSpeeds;

pub(crate) fn failure_of(status: SolverStatus) -> Option<SolveFailure> {
    Some(match status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => return None,
        SolverStatus::Unsolved => SolveFailure::Unsolved,
        SolverStatus::PrimalInfeasible => SolveFailure::PrimalInfeasible,
        SolverStatus::DualInfeasible => SolveFailure::DualInfeasible,
        SolverStatus::AlmostPrimalInfeasible => SolveFailure::AlmostPrimalInfeasible,
        SolverStatus::AlmostDualInfeasible => SolveFailure::AlmostDualInfeasible,
        SolverStatus::MaxIterations => SolveFailure::MaxIterations,
        SolverStatus::MaxTime => SolveFailure::MaxTime,
        SolverStatus::NumericalError => SolveFailure::NumericalError,
        SolverStatus::InsufficientProgress => SolveFailure::InsufficientProgress,
        SolverStatus::CallbackTerminated => SolveFailure::CallbackTerminated,
    })
}

/// The last successful plan and the failure counter.
#[derive(Debug, Clone)]
pub(crate) struct PlanKeeper {
    pub plan: Plan,
    pub valid: bool,
    /// Cycles since `plan` was computed.
    pub age: usize,
    pub consecutive_failures: u32,
    last_command: Option<WheelSpeeds>,
    max_failures: u32,
    nc: usize,
    limits: InputLimits,
    /// For the log.
    controller: &'static str,
}

/// Counters of the failure path.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct FailureCounts {
    pub fallbacks: u64,
    pub exhausted: u64,
}

impl PlanKeeper {
    pub fn new(
        np: usize,
        nc: usize,
        max_failures: u32,
        limits: InputLimits,
        controller: &'static str,
    ) -> Self {
        Self {
            plan: Plan::new(np, nc),
            valid: false,
            age: 0,
            consecutive_failures: 0,
            last_command: None,
            max_failures,
            nc,
            limits,
            controller,
        }
    }

    /// Records a solved cycle; returns the command, clamped exactly into the limits (the
    /// solver meets them to ~1e-9).
    pub fn accept(&mut self, u_prev: WheelSpeeds) -> WheelSpeeds {
        self.valid = true;
        self.age = 0;
        self.consecutive_failures = 0;
        let u0 = self.plan.inputs[0];
        let command = WheelSpeeds::new(
            self.limits.clamp(u0.left_rad_s, u_prev.left_rad_s),
            self.limits.clamp(u0.right_rad_s, u_prev.right_rad_s),
        );
        self.last_command = Some(command);
        command
    }

    pub fn reset(&mut self) {
        self.valid = false;
        self.age = 0;
        self.consecutive_failures = 0;
        self.last_command = None;
    }

    /// The failure path: the shifted previous plan while K failures are not exceeded and
    /// the plan has moves left, else a deceleration toward 0 by at most `du_max` a step.
    pub fn failure_output(
        &mut self,
        failure: SolveFailure,
        u_prev: WheelSpeeds,
        iterations: u32,
        solver_time: Duration,
        counts: &mut FailureCounts,
    ) -> ControlOutput {
        self.consecutive_failures = self.consecutive_failures.saturating_add(1);
        let base = if u_prev.is_finite() {
            u_prev
        } else {
            self.last_command.unwrap_or(WheelSpeeds::ZERO)
        };
        let next = self.age + 1;
        let out = if self.valid && self.consecutive_failures <= self.max_failures && next < self.nc
        {
            self.age = next;
            counts.fallbacks += 1;
            let planned = self.plan.inputs[next];
            ControlOutput {
                command: WheelSpeeds::new(
                    self.limits.clamp(planned.left_rad_s, base.left_rad_s),
                    self.limits.clamp(planned.right_rad_s, base.right_rad_s),
                ),
                outcome: SolveOutcome::Fallback(failure),
                iterations,
                solver_time,
                slack: self.plan.slack_m,
                consecutive_failures: self.consecutive_failures,
                predicted: self.plan.predicted[next..].to_vec(),
            }
        } else {
            self.valid = false;
            counts.exhausted += 1;
            ControlOutput {
                command: self.limits.decelerate(base),
                outcome: SolveOutcome::Exhausted(failure),
                iterations,
                solver_time,
                slack: 0.0,
                consecutive_failures: self.consecutive_failures,
                predicted: Vec::new(),
            }
        };
        warn!(
            controller = self.controller,
            ?failure,
            consecutive = self.consecutive_failures,
            outcome = ?out.outcome,
            "controller cycle without a solution"
        );
        self.last_command = Some(out.command);
        out
    }
}
