//! The LTV-MPC controller: per-cycle linearisation, QP assembly, the persistent Clarabel
//! solver updated in place, receding-horizon application of Δu(t|t) and the failure path
//! (shifted previous plan, then rate-limited deceleration).

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::time::Duration;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use nalgebra::Vector3;
use tracing::warn;

use super::dense::{FastPath, IpmSettings, IpmStatus};
pub(crate) use super::fallback::failure_of;
use super::fallback::{FailureCounts, PlanKeeper};
use super::predict::Prediction;
use super::qp::{CondensedQp, Plan, Setup, StepData, ws};
use super::sparse::SparseQp;
use super::{
    ControlError, ControlOutput, Controller, Disturbance, InputFault, InputLimits, Linearisation,
    MAX_TRACKING_ERROR_M, MpcConfig, QpForm, QpSolver, ReferenceWindow, SolveFailure, SolveOutcome,
};
use crate::model::{Pose, VehicleParams, WheelSpeeds, wrap_angle};

/// Clarabel's absolute duality-gap tolerance. With equilibration off, 1e-10 keeps the first
/// move within ~2e-9 of the exact optimum here (`first_move_matches_exact_reference`);
/// 1e-9 saves one iteration but reaches 1.3e-7 at (20,10), 1e-8 fails (2.4e-6).
pub const TOL_GAP_ABS: f64 = 1e-10;
/// Relative gap tolerance: effectively off, so the absolute test decides (the relative
/// one is inflated by the dropped constant part of the cost).
pub const TOL_GAP_REL: f64 = 1e-15;

/// Counters since construction (never reset by [`Controller::reset`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MpcStats {
    pub cycles: u64,
    pub solved: u64,
    pub reduced_accuracy: u64,
    pub failures: u64,
    pub invalid_inputs: u64,
    pub fallbacks: u64,
    pub exhausted: u64,
    /// Solver rebuilds after a refused in-place update (or a caught panic).
    pub rebuilds: u64,
    /// Cycles the dense fast path solved (`qp_solver = dense`; also counted in `solved`).
    pub dense_solved: u64,
    /// Cycles the fast path did not report optimal and Clarabel re-solved.
    pub dense_fallbacks: u64,
    /// Dense interior-point iterations, all cycles.
    pub dense_iterations: u64,
}

#[derive(Debug, Clone)]
enum Qp {
    Condensed(CondensedQp),
    Sparse(SparseQp),
}

impl Qp {
    fn assemble(&mut self, pred: &mut Prediction, d: &StepData) {
        match self {
            Qp::Condensed(c) => {
                pred.compute_theta();
                pred.compute_free_response(d.x_err, d.u_err_prev);
                c.assemble(pred, d);
            }
            Qp::Sparse(s) => s.assemble(pred, d),
        }
    }

    fn data(&self) -> (&Vec<f64>, &Vec<f64>, &Vec<f64>, &Vec<f64>) {
        match self {
            Qp::Condensed(c) => (&c.p_nz, &c.q, &c.a_nz, &c.b),
            Qp::Sparse(s) => (&s.p_nz, &s.q, &s.a_nz, &s.b),
        }
    }

    /// The sparse form's Hessian is constant, so it is never re-sent.
    fn p_changes(&self) -> bool {
        matches!(self, Qp::Condensed(_))
    }

    fn matrices(&self) -> (CscMatrix<f64>, CscMatrix<f64>, Vec<SupportedConeT<f64>>) {
        match self {
            Qp::Condensed(c) => (c.p_csc(), c.a_csc(), c.cones()),
            Qp::Sparse(s) => (s.p_csc(), s.a_csc(), s.cones()),
        }
    }

    fn decode(&mut self, pred: &Prediction, d: &StepData, x: &[f64], plan: &mut Plan) {
        match self {
            Qp::Condensed(c) => c.decode(pred, d, x, plan),
            Qp::Sparse(s) => s.decode(d, x, plan),
        }
    }

    fn all_finite(&self) -> bool {
        let (p, q, a, b) = self.data();
        [p, q, a, b].iter().all(|v| v.iter().all(|x| x.is_finite()))
    }
}

/// LTV-MPC trajectory tracker (paper Eq. 4–10) on a persistent Clarabel solver.
pub struct LtvMpc {
    vehicle: VehicleParams,
    cfg: MpcConfig,
    dt_s: f64,
    form: QpForm,
    steps: Vec<usize>,
    pred: Prediction,
    qp: Qp,
    settings: DefaultSettings<f64>,
    solver: Option<DefaultSolver<f64>>,
    /// The dense fast path (condensed form, `qp_solver = dense`); Clarabel is the fallback.
    fast: Option<Box<FastPath>>,
    /// The last plan and the failure path (`control/fallback.rs`).
    keeper: PlanKeeper,
    work: Plan,
    stats: MpcStats,
    /// Predicted with from the next step on (zero unless an offset-free estimator sets it).
    disturbance: Disturbance,
}

impl std::fmt::Debug for LtvMpc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LtvMpc")
            .field("cfg", &self.cfg)
            .field("form", &self.form)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

/// Clarabel settings for a control loop: quiet, bounded in iterations only (no wall-clock
/// limit: the outcome of a solve is a function of its data), and the
/// "best exact" choices of docs/performance.md ("Exactness and robustness of the fast path") (no equilibration, no iterative refinement, tight
/// absolute gap). Presolve and zero dropping stay off so in-place updates are accepted.
pub fn solver_settings(max_iter: u32) -> DefaultSettings<f64> {
    DefaultSettings {
        verbose: false,
        max_iter,
        time_limit: f64::INFINITY,
        tol_gap_abs: TOL_GAP_ABS,
        tol_gap_rel: TOL_GAP_REL,
        equilibrate_enable: false,
        iterative_refinement_enable: false,
        presolve_enable: false,
        input_sparse_dropzeros: false,
        direct_solve_method: "qdldl".to_string(),
        ..DefaultSettings::default()
    }
}

impl LtvMpc {
    pub fn new(
        vehicle: VehicleParams,
        cfg: &MpcConfig,
        limits: InputLimits,
        period: Duration,
    ) -> Result<Self, ControlError> {
        let Setup { dt_s, prm, steps } = Setup::new(&vehicle, cfg, limits, period)?;
        let (np, nc) = (cfg.np, cfg.nc);
        let form = match cfg.qp_solver {
            QpSolver::Dense => QpForm::Condensed,
            QpSolver::Clarabel => cfg.qp_form.resolve(np),
        };
        let (qp, fast) = match form {
            QpForm::Sparse => (Qp::Sparse(SparseQp::new(prm, &steps)), None),
            _ => {
                let c = CondensedQp::new(prm, &steps);
                let fast = if cfg.qp_solver == QpSolver::Dense {
                    let st = IpmSettings {
                        max_iter: cfg.max_iter,
                        ..IpmSettings::default()
                    };
                    Some(Box::new(
                        FastPath::new(&c, st, cfg.dense_warm_start)
                            .map_err(|reason| ControlError::Setup { reason })?,
                    ))
                } else {
                    None
                };
                (Qp::Condensed(c), fast)
            }
        };
        let settings = solver_settings(cfg.max_iter);
        let mut s = Self {
            vehicle,
            cfg: cfg.clone(),
            dt_s,
            form,
            steps,
            pred: Prediction::new(np, nc),
            qp,
            settings,
            solver: None,
            fast,
            keeper: PlanKeeper::new(np, nc, cfg.max_consecutive_failures, limits, "ltv-mpc"),
            work: Plan::new(np, nc),
            stats: MpcStats::default(),
            disturbance: Disturbance::default(),
        };
        // Set the solver up on a synthetic (standing, heading 0.3 rad) problem so that the
        // first real cycle is already an in-place update.
        let poses = vec![Pose::new(0.0, 0.0, 0.3); np + 1];
        let inputs = vec![WheelSpeeds::ZERO; np + 1];
        let w = ReferenceWindow {
            poses: &poses,
            inputs: &inputs,
        };
        s.prepare(&Pose::new(0.0, 0.0, 0.3), WheelSpeeds::ZERO, &w)
            .map_err(|f| ControlError::Setup {
                reason: format!("synthetic problem rejected: {f:?}"),
            })?;
        let solver = s
            .build_solver()
            .map_err(|reason| ControlError::Setup { reason })?;
        if !solver.is_data_update_allowed() {
            return Err(ControlError::Setup {
                reason: "Clarabel refuses in-place data updates with these settings".into(),
            });
        }
        s.solver = Some(solver);
        Ok(s)
    }

    pub fn stats(&self) -> MpcStats {
        self.stats
    }

    /// The QP solver in use.
    pub fn qp_solver(&self) -> QpSolver {
        self.cfg.qp_solver
    }

    /// The QP form in use (`Auto` resolved).
    pub fn form(&self) -> QpForm {
        self.form
    }

    pub fn config(&self) -> &MpcConfig {
        &self.cfg
    }

    /// Horizon steps (1-based) carrying corridor rows.
    pub fn corridor_steps(&self) -> &[usize] {
        &self.steps
    }

    /// The last successful plan, while it may still be used for a fallback.
    pub fn plan(&self) -> Option<&Plan> {
        self.keeper.valid.then_some(&self.keeper.plan)
    }

    fn build_solver(&self) -> Result<DefaultSolver<f64>, String> {
        let (p, a, cones) = self.qp.matrices();
        let (_, q, _, b) = self.qp.data();
        DefaultSolver::new(&p, q, &a, b, &cones, self.settings.clone()).map_err(|e| e.to_string())
    }

    fn step_data<'a>(
        state: &Pose,
        u_prev: WheelSpeeds,
        w: &'a ReferenceWindow<'a>,
    ) -> StepData<'a> {
        let r0 = w.poses[0];
        StepData {
            window: w,
            x_err: Vector3::new(
                state.x_m - r0.x_m,
                state.y_m - r0.y_m,
                wrap_angle(state.heading_rad - r0.heading_rad),
            ),
            u_err_prev: ws(u_prev) - ws(w.inputs[0]),
        }
    }

    /// Validates the inputs and assembles this cycle's QP.
    fn prepare(
        &mut self,
        state: &Pose,
        u_prev: WheelSpeeds,
        w: &ReferenceWindow,
    ) -> Result<(), InputFault> {
        if !state.is_finite() {
            return Err(InputFault::NonFiniteState);
        }
        if !u_prev.is_finite() {
            return Err(InputFault::NonFinitePreviousInput);
        }
        w.check(self.cfg.np)?;
        let d = Self::step_data(state, u_prev, w);
        if d.x_err.fixed_rows::<2>(0).norm() > MAX_TRACKING_ERROR_M {
            return Err(InputFault::StateFarFromReference);
        }
        self.pred.linearise(
            &self.vehicle,
            self.dt_s,
            self.cfg.linearisation,
            self.cfg.feedforward_residual,
            w,
            &self.disturbance,
        );
        self.qp.assemble(&mut self.pred, &d);
        if !self.qp.all_finite() {
            return Err(InputFault::NonFiniteProblemData);
        }
        Ok(())
    }

    /// Pushes the assembled data into the solver (rebuilding if refused) and solves.
    fn solve(&mut self) -> Result<(SolverStatus, u32, Duration), SolveFailure> {
        if let Some(solver) = self.solver.as_mut() {
            let (p, q, a, b) = self.qp.data();
            let ok = solver.is_data_update_allowed()
                && (!self.qp.p_changes() || solver.update_P(p).is_ok())
                && solver.update_q(q).is_ok()
                && solver.update_A(a).is_ok()
                && solver.update_b(b).is_ok();
            if !ok {
                warn!("Clarabel refused an in-place data update; rebuilding the solver");
                self.solver = None;
                self.stats.rebuilds += 1;
            }
        }
        if self.solver.is_none() {
            match self.build_solver() {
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
        // Clarabel's solve_time sums all its root timers: the one-off "setup" and a
        // "post-process" timer that is never reset would otherwise be counted in every
        // cycle (setup alone is ~100 µs at (10,5)).
        if let Some(t) = solver.timers.as_mut() {
            t.reset_timer("setup");
            t.reset_timer("post-process");
        }
        if catch_unwind(AssertUnwindSafe(|| solver.solve())).is_err() {
            warn!("Clarabel panicked; the solver will be rebuilt");
            self.solver = None;
            self.stats.rebuilds += 1;
            return Err(SolveFailure::SolverPanicked);
        }
        let time = Duration::try_from_secs_f64(solver.info.solve_time).unwrap_or(Duration::ZERO);
        Ok((solver.info.status, solver.info.iterations, time))
    }

    fn failure_output(
        &mut self,
        failure: SolveFailure,
        u_prev: WheelSpeeds,
        iterations: u32,
        solver_time: Duration,
    ) -> ControlOutput {
        self.stats.failures += 1;
        if let Some(f) = self.fast.as_mut() {
            f.invalidate_warm();
        }
        let mut counts = FailureCounts::default();
        let out = self
            .keeper
            .failure_output(failure, u_prev, iterations, solver_time, &mut counts);
        self.stats.fallbacks += counts.fallbacks;
        self.stats.exhausted += counts.exhausted;
        out
    }
}

impl LtvMpc {
    /// Makes the freshly decoded `work` plan current and applies its first move.
    fn accept_plan(
        &mut self,
        outcome: SolveOutcome,
        u_prev: WheelSpeeds,
        iterations: u32,
        solver_time: Duration,
    ) -> ControlOutput {
        std::mem::swap(&mut self.keeper.plan, &mut self.work);
        let command = self.keeper.accept(u_prev);
        ControlOutput {
            command,
            outcome,
            iterations,
            solver_time,
            slack: self.keeper.plan.slack_m,
            consecutive_failures: 0,
            predicted: self.keeper.plan.predicted.clone(),
        }
    }
}

impl Controller for LtvMpc {
    fn name(&self) -> &'static str {
        match self.cfg.linearisation {
            Linearisation::Ltv => "ltv-mpc",
            Linearisation::Frozen => "mpc-frozen",
        }
    }

    fn step(
        &mut self,
        state: &Pose,
        u_prev: WheelSpeeds,
        reference: &ReferenceWindow,
    ) -> ControlOutput {
        self.stats.cycles += 1;
        if let Err(fault) = self.prepare(state, u_prev, reference) {
            self.stats.invalid_inputs += 1;
            warn!(?fault, "MPC input rejected");
            return self.failure_output(
                SolveFailure::InvalidInput(fault),
                u_prev,
                0,
                Duration::ZERO,
            );
        }
        let mut dense_iterations = 0;
        if let (Some(fast), Qp::Condensed(c)) = (self.fast.as_mut(), &mut self.qp) {
            let info = fast.solve(c);
            self.stats.dense_iterations += u64::from(info.iterations);
            dense_iterations = info.iterations;
            if info.status == IpmStatus::Optimal {
                self.stats.dense_solved += 1;
                self.stats.solved += 1;
                let d = Self::step_data(state, u_prev, reference);
                c.decode(&self.pred, &d, fast.z(), &mut self.work);
                #[cfg(test)]
                dense_tests::record(fast);
                // The dense path runs no clock (pure core): the driver times step().
                return self.accept_plan(
                    SolveOutcome::Solved,
                    u_prev,
                    info.iterations,
                    Duration::ZERO,
                );
            }
            self.stats.dense_fallbacks += 1;
            // counted always, logged at 1, 2, 4, 8, … so a persistent fault cannot flood
            if self.stats.dense_fallbacks.is_power_of_two() {
                warn!(
                    status = ?info.status,
                    iterations = info.iterations,
                    fallbacks = self.stats.dense_fallbacks,
                    "dense QP path not optimal; re-solving with Clarabel"
                );
            }
        }
        let (status, iterations, solver_time) = match self.solve() {
            Ok((st, it, t)) => (st, it + dense_iterations, t),
            Err(f) => return self.failure_output(f, u_prev, dense_iterations, Duration::ZERO),
        };
        if let Some(f) = failure_of(status) {
            return self.failure_output(f, u_prev, iterations, solver_time);
        }
        let Some(solver) = self.solver.as_ref() else {
            return self.failure_output(SolveFailure::SetupFailed, u_prev, iterations, solver_time);
        };
        if !solver.solution.x.iter().all(|v| v.is_finite()) {
            return self.failure_output(
                SolveFailure::NonFiniteSolution,
                u_prev,
                iterations,
                solver_time,
            );
        }
        let d = Self::step_data(state, u_prev, reference);
        self.qp
            .decode(&self.pred, &d, &solver.solution.x, &mut self.work);
        let outcome = if status == SolverStatus::Solved {
            self.stats.solved += 1;
            SolveOutcome::Solved
        } else {
            self.stats.reduced_accuracy += 1;
            SolveOutcome::ReducedAccuracy
        };
        self.accept_plan(outcome, u_prev, iterations, solver_time)
    }

    fn reset(&mut self) {
        if let Some(f) = self.fast.as_mut() {
            f.invalidate_warm();
        }
        self.keeper.reset();
    }

    fn set_disturbance(&mut self, disturbance: Disturbance) {
        self.disturbance = if disturbance.is_plausible() {
            disturbance
        } else {
            warn!(?disturbance, "implausible disturbance estimate ignored");
            Disturbance::default()
        };
    }
}

#[cfg(test)]
impl LtvMpc {
    /// Dense (P, q, A, b, n_eq) of the last assembled QP.
    pub(crate) fn dense_qp(
        &self,
    ) -> (
        nalgebra::DMatrix<f64>,
        Vec<f64>,
        nalgebra::DMatrix<f64>,
        Vec<f64>,
        usize,
    ) {
        match &self.qp {
            Qp::Condensed(c) => c.dense(),
            Qp::Sparse(s) => s.dense(),
        }
    }

    /// Clarabel's last primal/dual/slack vectors.
    pub(crate) fn last_solution(&self) -> Option<(Vec<f64>, Vec<f64>, Vec<f64>)> {
        self.solver.as_ref().map(|s| {
            (
                s.solution.x.clone(),
                s.solution.z.clone(),
                s.solution.s.clone(),
            )
        })
    }
}

#[cfg(test)]
#[path = "mpc_tests.rs"]
mod tests;

#[cfg(test)]
#[path = "mpc_dense_tests.rs"]
mod dense_tests;
