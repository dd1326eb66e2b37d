//! The nonlinear horizon problem of the NMPC (the Euler model of Eq. 2 rolled over Np steps,
//! the LTV-MPC's cost, bounds and corridor) and the Gauss–Newton SQP driver shared by the
//! full NMPC and its real-time-iteration variant.
//!
//! Variables are the input deviations ũ_i = u(t+i) − u_r(t+i), i < Nc (held after Nc, as
//! ΔŨ = 0 in the LTV-MPC), the slack M and, in multiple shooting, the error states x̃_j.
//! The heading error is wrapped once at t (as the LTV-MPC does) and continuous over the
//! horizon, which keeps the NLP smooth for |heading error| < π.
//!
//! Globalisation: ℓ1 merit φ = J + μ·(Σ corridor excess + Σ ‖defects‖₁) with μ ≥ 1.1·‖λ‖∞
//! of the nonlinear rows' QP multipliers, Armijo backtracking along the QP step. The linear
//! bounds (rates, ranges, 0 ≤ M ≤ M_max) hold at every iterate: the start is projected onto
//! them and every later iterate is a convex combination of two points that satisfy them.

use std::time::Duration;

use nalgebra::{Matrix3, Matrix3x2, Vector2, Vector3};

use super::nmpc_qp::ShootingQp;
use super::nmpc_support::QpSolver;
use super::qp::{Plan, QpParams, ws};
use super::{InputFault, MAX_TRACKING_ERROR_M, ReferenceWindow, SolveFailure};
use crate::model::{Pose, VehicleParams, WheelSpeeds, wrap_angle};

/// Per-cycle data of the horizon problem (preallocated, refilled every cycle).
#[derive(Debug, Clone)]
pub(crate) struct Problem {
    pub np: usize,
    pub nc: usize,
    pub dt_s: f64,
    /// x(t), heading unwrapped to within π of the reference heading.
    pub x0: Vector3<f64>,
    /// ũ(t−1) = u_prev − u_r(t−1).
    pub ut_prev: Vector2<f64>,
    /// x_r(t+j), j = 0..=Np.
    pub xr: Vec<Vector3<f64>>,
    /// u_r(t+i), i = 0..Np−1.
    pub ur: Vec<Vector2<f64>>,
    /// u_r(t−1).
    pub ur_prev: Vector2<f64>,
    /// Corridor steps (1-based) and the reference's lateral unit normals there.
    pub steps: Vec<usize>,
    pub normals: Vec<Vector2<f64>>,
}

pub(crate) fn vec3(p: Pose) -> Vector3<f64> {
    Vector3::new(p.x_m, p.y_m, p.heading_rad)
}

fn pose(v: Vector3<f64>) -> Pose {
    Pose::new(v[0], v[1], v[2])
}

impl Problem {
    pub fn new(np: usize, nc: usize, dt_s: f64, steps: &[usize]) -> Self {
        Self {
            np,
            nc,
            dt_s,
            x0: Vector3::zeros(),
            ut_prev: Vector2::zeros(),
            xr: vec![Vector3::zeros(); np + 1],
            ur: vec![Vector2::zeros(); np],
            ur_prev: Vector2::zeros(),
            steps: steps.to_vec(),
            normals: vec![Vector2::zeros(); steps.len()],
        }
    }

    /// Validates the inputs (as the LTV-MPC does) and loads them.
    pub fn load(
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
        w.check(self.np)?;
        let r0 = w.poses[0];
        if (state.x_m - r0.x_m).hypot(state.y_m - r0.y_m) > MAX_TRACKING_ERROR_M {
            return Err(InputFault::StateFarFromReference);
        }
        self.x0 = Vector3::new(
            state.x_m,
            state.y_m,
            r0.heading_rad + wrap_angle(state.heading_rad - r0.heading_rad),
        );
        for j in 0..=self.np {
            self.xr[j] = vec3(w.poses[j]);
        }
        for i in 0..self.np {
            self.ur[i] = ws(w.inputs[i + 1]);
        }
        self.ur_prev = ws(w.inputs[0]);
        self.ut_prev = ws(u_prev) - self.ur_prev;
        for (p, &j) in self.steps.iter().enumerate() {
            let (s, c) = self.xr[j][2].sin_cos();
            self.normals[p] = Vector2::new(-s, c);
        }
        Ok(())
    }

    /// Δu_r(t+i) = u_r(t+i) − u_r(t+i−1).
    #[inline]
    pub fn du_ref(&self, i: usize) -> Vector2<f64> {
        self.ur[i] - if i == 0 { self.ur_prev } else { self.ur[i - 1] }
    }

    /// x(t+k) of an iterate (k = 0 is the measured state).
    #[inline]
    pub fn state(&self, it: &Iterate, k: usize) -> Vector3<f64> {
        if k == 0 {
            self.x0
        } else {
            self.xr[k] + it.xt[k - 1]
        }
    }

    /// u(t+k) of an iterate (deviation held after Nc).
    #[inline]
    pub fn input(&self, it: &Iterate, k: usize) -> Vector2<f64> {
        self.ur[k] + it.ut[k.min(self.nc - 1)]
    }
}

/// A primal point of the NLP.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Iterate {
    /// ũ_i, i < Nc.
    pub ut: Vec<Vector2<f64>>,
    pub m: f64,
    /// x̃(t+j) at index j−1 (a rollout in single shooting, free in multiple shooting).
    pub xt: Vec<Vector3<f64>>,
}

impl Iterate {
    pub fn new(np: usize, nc: usize) -> Self {
        Self {
            ut: vec![Vector2::zeros(); nc],
            m: 0.0,
            xt: vec![Vector3::zeros(); np],
        }
    }

    /// Δũ_i = ũ_i − ũ_{i−1}.
    #[inline]
    pub fn du(&self, prob: &Problem, i: usize) -> Vector2<f64> {
        self.ut[i] - if i == 0 { prob.ut_prev } else { self.ut[i - 1] }
    }

    /// self = a + α(b − a).
    fn lerp(&mut self, a: &Iterate, b: &Iterate, alpha: f64) {
        for ((s, x), y) in self.ut.iter_mut().zip(&a.ut).zip(&b.ut) {
            *s = x + alpha * (y - x);
        }
        self.m = a.m + alpha * (b.m - a.m);
        for ((s, x), y) in self.xt.iter_mut().zip(&a.xt).zip(&b.xt) {
            *s = x + alpha * (y - x);
        }
    }

    /// ‖b − a‖∞ over the decision variables (states only when they are variables).
    fn step_norm(a: &Iterate, b: &Iterate, states: bool) -> f64 {
        let mut n = (a.m - b.m).abs();
        for (x, y) in a.ut.iter().zip(&b.ut) {
            n = n.max((x - y).amax());
        }
        if states {
            for (x, y) in a.xt.iter().zip(&b.xt) {
                n = n.max((x - y).amax());
            }
        }
        n
    }
}

/// Jacobians of the Euler step along an iterate and its one-step predictions.
#[derive(Debug, Clone)]
pub(crate) struct Lin {
    pub a: Vec<Matrix3<f64>>,
    pub b: Vec<Matrix3x2<f64>>,
    /// f(x_k, u_k) − x_r(k+1): the error state one model step after x_k.
    pub next: Vec<Vector3<f64>>,
}

fn model_step(v: &VehicleParams, x: Vector3<f64>, u: Vector2<f64>, dt_s: f64) -> Vector3<f64> {
    vec3(v.euler_step(pose(x), WheelSpeeds::new(u[0], u[1]), dt_s))
}

impl Lin {
    pub fn new(np: usize) -> Self {
        Self {
            a: vec![Matrix3::identity(); np],
            b: vec![Matrix3x2::zeros(); np],
            next: vec![Vector3::zeros(); np],
        }
    }

    pub fn linearise(&mut self, v: &VehicleParams, prob: &Problem, it: &Iterate) {
        for k in 0..prob.np {
            let x = prob.state(it, k);
            let u = prob.input(it, k);
            let j = v.jacobians(pose(x), WheelSpeeds::new(u[0], u[1]), prob.dt_s);
            self.a[k] = j.a;
            self.b[k] = j.b;
            self.next[k] = model_step(v, x, u, prob.dt_s) - prob.xr[k + 1];
        }
    }
}

/// Fills `it.xt` by simulating the Euler model from x(t) with the iterate's inputs.
pub(crate) fn rollout(v: &VehicleParams, prob: &Problem, it: &mut Iterate) {
    let mut x = prob.x0;
    for k in 0..prob.np {
        x = model_step(v, x, prob.input(it, k), prob.dt_s);
        it.xt[k] = x - prob.xr[k + 1];
    }
}

/// J = Σ ‖x̃_j‖²_Q + r Σ ‖Δũ_i‖² + ρ M² + w M (w: the LTV-MPC's linear slack weight).
pub(crate) fn cost(prm: &QpParams, prob: &Problem, it: &Iterate) -> f64 {
    let track: f64 = it.xt.iter().map(|e| e.component_mul(&prm.q).dot(e)).sum();
    let moves: f64 = (0..prob.nc).map(|i| it.du(prob, i).norm_squared()).sum();
    track + prm.r * moves + prm.rho * it.m * it.m + prm.slack_linear * it.m
}

/// Σ over corridor steps of the excess of |e_lat| over e_max + M.
pub(crate) fn corridor_excess(prm: &QpParams, prob: &Problem, it: &Iterate) -> f64 {
    prob.steps
        .iter()
        .zip(&prob.normals)
        .map(|(&j, n)| {
            let e = it.xt[j - 1];
            let lat = n[0] * e[0] + n[1] * e[1];
            (lat.abs() - prm.corridor_m - it.m).max(0.0)
        })
        .sum()
}

/// Σ ‖f(x_k, u_k) − x_{k+1}‖₁ (zero on a rollout).
pub(crate) fn defects(v: &VehicleParams, prob: &Problem, it: &Iterate) -> f64 {
    let mut x = prob.x0;
    let mut sum = 0.0;
    for k in 0..prob.np {
        let next = model_step(v, x, prob.input(it, k), prob.dt_s) - prob.xr[k + 1];
        sum += (next - it.xt[k]).abs().sum();
        x = prob.state(it, k + 1);
    }
    sum
}

/// ∇J(it)ᵀ(to − it); the state change is the linearised response in single shooting.
fn cost_slope(
    prm: &QpParams,
    prob: &Problem,
    lin: &Lin,
    it: &Iterate,
    to: &Iterate,
    states: bool,
) -> f64 {
    let mut s = (2.0 * prm.rho * it.m + prm.slack_linear) * (to.m - it.m);
    for i in 0..prob.nc {
        let dd = to.du(prob, i) - it.du(prob, i);
        s += 2.0 * prm.r * it.du(prob, i).dot(&dd);
    }
    let mut dx = Vector3::zeros();
    for k in 0..prob.np {
        dx = if states {
            to.xt[k] - it.xt[k]
        } else {
            let i = k.min(prob.nc - 1);
            lin.a[k] * dx + lin.b[k] * (to.ut[i] - it.ut[i])
        };
        s += 2.0 * it.xt[k].component_mul(&prm.q).dot(&dx);
    }
    s
}

/// SQP settings (validated by `NmpcConfig`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SqpSettings {
    pub max_iterations: u32,
    pub step_tol: f64,
    pub armijo: f64,
    pub backtrack: f64,
    pub max_backtracks: u32,
    pub line_search: bool,
}

/// Why the SQP of a cycle stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SqpStop {
    /// ‖step‖∞ ≤ `step_tol`, or after two full steps contracting at a rate ρ ≤ 1/2 the
    /// estimated remaining distance ‖step‖∞·ρ/(1−ρ) is ≤ `step_tol`.
    Converged,
    /// The real-time iteration's single full step was taken.
    SingleStep,
    MaxIterations,
    /// No step length passed the Armijo test; the last accepted iterate is used.
    LineSearchStalled,
    /// A QP after the first failed; the last accepted iterate is used.
    LaterQpFailed(SolveFailure),
}

/// Statistics of one cycle's SQP.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SqpReport {
    pub stop: SqpStop,
    /// QP subproblems solved.
    pub sqp_iterations: u32,
    /// Clarabel interior-point iterations over all subproblems.
    pub qp_iterations: u32,
    pub solver_time: Duration,
    /// ‖step‖∞ of the last QP step (rad/s, m).
    pub step_norm: f64,
    /// Corridor excess + ℓ1 defects at the returned point (m, rad).
    pub violation: f64,
    /// Cost J at the returned point.
    pub cost: f64,
    /// Step-length reductions over the cycle.
    pub backtracks: u32,
    /// Subproblems that ended `AlmostSolved`.
    pub reduced_qps: u32,
    /// Contraction ρ = ‖d_k‖/‖d_{k−1}‖ of the last two full steps, when there were two.
    pub contraction: Option<f64>,
}

/// A failed first subproblem (no usable iterate).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SqpFailure {
    pub failure: SolveFailure,
    pub qp_iterations: u32,
    pub solver_time: Duration,
}

fn secs(s: f64) -> Duration {
    Duration::try_from_secs_f64(s).unwrap_or(Duration::ZERO)
}

/// The SQP solver with its buffers, persistent QP solver and warm start.
pub(crate) struct SqpCore {
    pub vehicle: VehicleParams,
    pub prm: QpParams,
    pub settings: SqpSettings,
    pub prob: Problem,
    pub it: Iterate,
    cand: Iterate,
    trial: Iterate,
    pub lin: Lin,
    pub qp: ShootingQp,
    pub solver: QpSolver,
    /// ũ of the last solution and cycles since it was computed.
    warm: Vec<Vector2<f64>>,
    warm_valid: bool,
    warm_age: usize,
}

impl SqpCore {
    pub fn new(
        vehicle: VehicleParams,
        prm: QpParams,
        settings: SqpSettings,
        prob: Problem,
        qp: ShootingQp,
        solver: QpSolver,
    ) -> Self {
        let (np, nc) = (prm.np, prm.nc);
        Self {
            vehicle,
            prm,
            settings,
            prob,
            it: Iterate::new(np, nc),
            cand: Iterate::new(np, nc),
            trial: Iterate::new(np, nc),
            lin: Lin::new(np),
            qp,
            solver,
            warm: vec![Vector2::zeros(); nc],
            warm_valid: false,
            warm_age: 0,
        }
    }

    pub fn forget_warm_start(&mut self) {
        self.warm_valid = false;
    }

    /// The start point: the previous solution shifted by the cycles since it was computed
    /// (last deviation held), or ũ held at ũ(t−1); projected onto the rate and range
    /// bounds; states by rollout; M just large enough for the corridor.
    pub fn initial_guess(&mut self) {
        let (prob, it) = (&self.prob, &mut self.it);
        let lim = self.prm.limits;
        let mut prev = prob.ur_prev + prob.ut_prev;
        for i in 0..prob.nc {
            let guess = if self.warm_valid {
                self.warm[(i + self.warm_age).min(prob.nc - 1)]
            } else {
                prob.ut_prev
            };
            let u = prob.ur[i] + guess;
            let clamped = Vector2::new(lim.clamp(u[0], prev[0]), lim.clamp(u[1], prev[1]));
            it.ut[i] = clamped - prob.ur[i];
            prev = clamped;
        }
        rollout(&self.vehicle, prob, it);
        let mut need = 0.0f64;
        for (&j, n) in prob.steps.iter().zip(&prob.normals) {
            let e = it.xt[j - 1];
            need = need.max((n[0] * e[0] + n[1] * e[1]).abs() - self.prm.corridor_m);
        }
        it.m = need.clamp(0.0, self.prm.slack_max_m);
    }

    fn violation(&self, it: &Iterate) -> f64 {
        corridor_excess(&self.prm, &self.prob, it) + defects(&self.vehicle, &self.prob, it)
    }

    fn merit(&self, it: &Iterate, mu: f64) -> f64 {
        cost(&self.prm, &self.prob, it) + mu * self.violation(it)
    }

    /// Runs the SQP of one cycle from `initial_guess` (call `prob.load` first).
    pub fn run(&mut self) -> Result<SqpReport, SqpFailure> {
        let states = self.qp.states_are_variables();
        let s = self.settings;
        let mut rep = SqpReport {
            stop: SqpStop::MaxIterations,
            sqp_iterations: 0,
            qp_iterations: 0,
            solver_time: Duration::ZERO,
            step_norm: f64::INFINITY,
            violation: 0.0,
            cost: 0.0,
            backtracks: 0,
            reduced_qps: 0,
            contraction: None,
        };
        let mut prev_full_step: Option<f64> = None;
        let mut time_s = 0.0;
        let mut mu = 0.0f64;
        for iter in 0..s.max_iterations {
            self.lin.linearise(&self.vehicle, &self.prob, &self.it);
            self.qp.assemble(&self.prob, &self.lin, &self.it);
            let solved = if self.qp.data().all_finite() {
                self.solver.solve(self.qp.data(), self.qp.p_changes())
            } else {
                Err(SolveFailure::InvalidInput(InputFault::NonFiniteProblemData))
            };
            let qp = match solved {
                Ok(qp) => qp,
                Err(failure) => {
                    rep.qp_iterations += self.solver.last_iterations();
                    if iter == 0 {
                        return Err(SqpFailure {
                            failure,
                            qp_iterations: rep.qp_iterations,
                            solver_time: secs(time_s),
                        });
                    }
                    rep.stop = SqpStop::LaterQpFailed(failure);
                    break;
                }
            };
            rep.sqp_iterations += 1;
            rep.qp_iterations += qp.iterations;
            time_s += qp.time_s;
            if qp.status != clarabel::solver::SolverStatus::Solved {
                rep.reduced_qps += 1;
            }
            let Some((x, z)) = self.solver.solution() else {
                return Err(SqpFailure {
                    failure: SolveFailure::SetupFailed,
                    qp_iterations: rep.qp_iterations,
                    solver_time: secs(time_s),
                });
            };
            self.qp.decode(x, &self.prob, &mut self.cand);
            mu = mu.max(1.1 * self.qp.nonlinear_dual_max(z) + 1e-9);
            if !states {
                rollout(&self.vehicle, &self.prob, &mut self.cand);
            }
            rep.step_norm = Iterate::step_norm(&self.it, &self.cand, states);
            if rep.step_norm <= s.step_tol {
                std::mem::swap(&mut self.it, &mut self.cand);
                rep.stop = SqpStop::Converged;
                break;
            }
            if !s.line_search {
                std::mem::swap(&mut self.it, &mut self.cand);
                rep.stop = SqpStop::SingleStep;
            } else {
                let phi0 = self.merit(&self.it, mu);
                let slope = cost_slope(
                    &self.prm, &self.prob, &self.lin, &self.it, &self.cand, states,
                ) - mu * self.violation(&self.it);
                // merit changes below roundoff are not evidence of ascent
                let roundoff = 1e-12 * (1.0 + phi0.abs());
                let mut alpha = 1.0;
                let mut accepted = false;
                for _ in 0..=s.max_backtracks {
                    self.trial.lerp(&self.it, &self.cand, alpha);
                    if !states {
                        rollout(&self.vehicle, &self.prob, &mut self.trial);
                    }
                    if self.merit(&self.trial, mu)
                        <= phi0 + s.armijo * alpha * slope.min(0.0) + roundoff
                    {
                        accepted = true;
                        break;
                    }
                    alpha *= s.backtrack;
                    rep.backtracks += 1;
                }
                if !accepted {
                    rep.stop = SqpStop::LineSearchStalled;
                    break;
                }
                std::mem::swap(&mut self.it, &mut self.trial);
                rep.stop = SqpStop::MaxIterations;
                // a posteriori estimate of a contraction: ‖z* − z_{k+1}‖ ≤ ρ/(1−ρ)·‖d_k‖
                let full = alpha == 1.0;
                if let (true, Some(prev)) = (full, prev_full_step) {
                    let rho = rep.step_norm / prev;
                    rep.contraction = Some(rho);
                    if rho <= 0.5 && rep.step_norm * rho / (1.0 - rho) <= s.step_tol {
                        rep.stop = SqpStop::Converged;
                        break;
                    }
                }
                prev_full_step = full.then_some(rep.step_norm);
            }
        }
        rep.solver_time = secs(time_s);
        rep.violation = self.violation(&self.it);
        rep.cost = cost(&self.prm, &self.prob, &self.it);
        Ok(rep)
    }

    /// Remembers the returned iterate as the next warm start.
    pub fn keep_warm_start(&mut self) {
        self.warm.copy_from_slice(&self.it.ut);
        self.warm_valid = true;
        self.warm_age = 0;
    }

    /// Counts a cycle for the warm-start shift.
    pub fn age_warm_start(&mut self) {
        self.warm_age = self.warm_age.saturating_add(1);
    }

    /// Writes the returned iterate as a plan: absolute inputs, the nonlinear rollout of
    /// them (the true model prediction, also in multiple shooting) and the slack.
    pub fn write_plan(&mut self, plan: &mut Plan) {
        self.trial.clone_from(&self.it);
        rollout(&self.vehicle, &self.prob, &mut self.trial);
        for i in 0..self.prob.nc {
            let u = self.prob.ur[i] + self.it.ut[i];
            plan.inputs[i] = WheelSpeeds::new(u[0], u[1]);
        }
        for j in 1..=self.prob.np {
            plan.predicted[j - 1] = pose(self.prob.xr[j] + self.trial.xt[j - 1]);
        }
        plan.slack_m = self.it.m;
    }
}
