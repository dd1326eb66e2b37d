//! Plumbing shared by the NMPC controllers: a persistent Clarabel solver updated in place
//! (rebuilt when an update is refused or the solver panicked) and the failure path
//! (shifted previous plan, then rate-limited deceleration) with the same semantics as
//! `LtvMpc` (see the contract in `control/mod.rs`).

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::time::Duration;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use tracing::warn;

use super::qp::Plan;
use super::{ControlOutput, InputLimits, SolveFailure, SolveOutcome};
use crate::model::WheelSpeeds;

/// The data of one QP in Clarabel's form (P upper triangle, `Ax + s = b`, s in the cones).
pub(crate) trait QpData {
    fn p_nz(&self) -> &Vec<f64>;
    fn q(&self) -> &Vec<f64>;
    fn a_nz(&self) -> &Vec<f64>;
    fn b(&self) -> &Vec<f64>;
    fn p_csc(&self) -> CscMatrix<f64>;
    fn a_csc(&self) -> CscMatrix<f64>;
    fn cones(&self) -> Vec<SupportedConeT<f64>>;

    fn all_finite(&self) -> bool {
        [self.p_nz(), self.q(), self.a_nz(), self.b()]
            .iter()
            .all(|v| v.iter().all(|x| x.is_finite()))
    }
}

/// What one QP solve returned.
#[derive(Debug, Clone, Copy)]
pub(crate) struct QpSolve {
    pub status: SolverStatus,
    pub iterations: u32,
    pub time_s: f64,
}

/// A persistent Clarabel solver.
pub(crate) struct QpSolver {
    settings: DefaultSettings<f64>,
    solver: Option<DefaultSolver<f64>>,
    pub rebuilds: u64,
}

impl QpSolver {
    pub fn new(settings: DefaultSettings<f64>) -> Self {
        Self {
            settings,
            solver: None,
            rebuilds: 0,
        }
    }

    /// Builds the solver on `qp`; errors if Clarabel rejects it or would refuse updates.
    pub fn setup(&mut self, qp: &dyn QpData) -> Result<(), String> {
        let s = Self::build(qp, &self.settings)?;
        if !s.is_data_update_allowed() {
            return Err("Clarabel refuses in-place data updates with these settings".into());
        }
        self.solver = Some(s);
        Ok(())
    }

    fn build(
        qp: &dyn QpData,
        settings: &DefaultSettings<f64>,
    ) -> Result<DefaultSolver<f64>, String> {
        DefaultSolver::new(
            &qp.p_csc(),
            qp.q(),
            &qp.a_csc(),
            qp.b(),
            &qp.cones(),
            settings.clone(),
        )
        .map_err(|e| e.to_string())
    }

    /// Pushes `qp` into the solver (P only when `p_changes`) and solves it.
    pub fn solve(&mut self, qp: &dyn QpData, p_changes: bool) -> Result<QpSolve, SolveFailure> {
        if let Some(solver) = self.solver.as_mut() {
            let ok = solver.is_data_update_allowed()
                && (!p_changes || solver.update_P(qp.p_nz()).is_ok())
                && solver.update_q(qp.q()).is_ok()
                && solver.update_A(qp.a_nz()).is_ok()
                && solver.update_b(qp.b()).is_ok();
            if !ok {
                warn!("Clarabel refused an in-place data update; rebuilding the solver");
                self.solver = None;
                self.rebuilds += 1;
            }
        }
        if self.solver.is_none() {
            match Self::build(qp, &self.settings) {
                Ok(s) => self.solver = Some(s),
                Err(reason) => {
                    warn!(%reason, "Clarabel solver rebuild failed");
                    return Err(SolveFailure::SetupFailed);
                }
            }
        }
        let Some(solver) = self.solver.as_mut() else {
            return Err(SolveFailure::SetupFailed);
        };
        if catch_unwind(AssertUnwindSafe(|| solver.solve())).is_err() {
            warn!("Clarabel panicked; the solver will be rebuilt");
            self.solver = None;
            self.rebuilds += 1;
            return Err(SolveFailure::SolverPanicked);
        }
        let out = QpSolve {
            status: solver.info.status,
            iterations: solver.info.iterations,
            time_s: solver.info.solve_time,
        };
        if let Some(f) = failure_of(out.status) {
            return Err(f);
        }
        if !solver
            .solution
            .x
            .iter()
            .chain(&solver.solution.z)
            .all(|v| v.is_finite())
        {
            return Err(SolveFailure::NonFiniteSolution);
        }
        Ok(out)
    }

    /// Primal x and dual z of the last successful solve.
    pub fn solution(&self) -> Option<(&[f64], &[f64])> {
        self.solver
            .as_ref()
            .map(|s| (s.solution.x.as_slice(), s.solution.z.as_slice()))
    }

    /// Iterations of the last solve attempt (also when it failed).
    pub fn last_iterations(&self) -> u32 {
        self.solver.as_ref().map_or(0, |s| s.info.iterations)
    }

    #[cfg(test)]
    pub fn set_max_iter(&mut self, max_iter: u32) {
        self.settings.max_iter = max_iter;
        if let Some(s) = self.solver.as_mut() {
            let _ = s.update_settings(self.settings.clone());
        }
    }
}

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
}

/// Counters of the failure path.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct FailureCounts {
    pub fallbacks: u64,
    pub exhausted: u64,
}

impl PlanKeeper {
    pub fn new(np: usize, nc: usize, max_failures: u32, limits: InputLimits) -> Self {
        Self {
            plan: Plan::new(np, nc),
            valid: false,
            age: 0,
            consecutive_failures: 0,
            last_command: None,
            max_failures,
            nc,
            limits,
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
            ?failure,
            consecutive = self.consecutive_failures,
            outcome = ?out.outcome,
            "NMPC cycle without a solution"
        );
        self.last_command = Some(out.command);
        out
    }
}
