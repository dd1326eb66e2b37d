//! Plumbing shared by the NMPC controllers: a persistent Clarabel solver updated in place
//! (rebuilt when an update is refused or the solver panicked). Their failure path is the one
//! of every controller (`control/fallback.rs`).

use std::panic::{AssertUnwindSafe, catch_unwind};

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use tracing::warn;

use super::SolveFailure;
pub(crate) use super::fallback::{FailureCounts, PlanKeeper, failure_of};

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
