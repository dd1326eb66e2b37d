//! Dense primal–dual interior-point method (Mehrotra predictor–corrector) for
//! min ½zᵀPz + qᵀz s.t. Az ≤ b with P ≻ 0, on storage allocated once for the shape.
//!
//! Newton system of the perturbed KKT conditions (s = b − Az > 0, λ > 0, W = Λ S⁻¹):
//! (P + AᵀWA) dz = −r_d − AᵀW(r_p − Λ⁻¹r_c), dλ = W(A dz + r_p − Λ⁻¹r_c),
//! ds = −Λ⁻¹r_c − Λ⁻¹S dλ, with r_d = Pz + q + Aᵀλ, r_p = Az + s − b and r_c = s∘λ (affine
//! predictor) or s∘λ + ds_a∘dλ_a − σμ (corrector, σ = (μ_a/μ)³). The reduced matrix is
//! n × n (n = 2Nc + 1 ≤ 81 here) and factored by an in-place Cholesky: one factorisation
//! and two triangular solve pairs an iteration, no allocation after construction.

use nalgebra::{DMatrix, DVector};

use super::rows::{Constraints, RowMatrix, cholesky_in_place, cholesky_solve};

/// The problem data, in the solver's layout.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseQp<C = RowMatrix> {
    /// Symmetric positive definite Hessian, both triangles stored.
    pub p: DMatrix<f64>,
    pub q: DVector<f64>,
    pub a: C,
    pub b: DVector<f64>,
}

impl<C: Constraints> DenseQp<C> {
    /// Zero data of the given pattern.
    pub fn new(a: C) -> Self {
        let (m, n) = (a.nrows(), a.ncols());
        Self {
            p: DMatrix::zeros(n, n),
            q: DVector::zeros(n),
            a,
            b: DVector::zeros(m),
        }
    }

    pub fn n(&self) -> usize {
        self.q.len()
    }

    pub fn m(&self) -> usize {
        self.b.len()
    }

    fn is_finite(&self) -> bool {
        self.p.iter().all(|v| v.is_finite())
            && self.q.iter().all(|v| v.is_finite())
            && self.a.is_finite()
            && self.b.iter().all(|v| v.is_finite())
    }
}

/// Stopping rules and step control.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IpmSettings {
    pub max_iter: u32,
    /// ‖Az + s − b‖∞ ≤ tol_feas·(1 + max(‖Az‖∞, ‖s‖∞, ‖b‖∞)) and
    /// ‖Pz + q + Aᵀλ‖∞ ≤ tol_feas·(1 + max(‖Pz‖∞, ‖Aᵀλ‖∞, ‖q‖∞)). Clarabel's default is 1e-8.
    pub tol_feas: f64,
    /// sᵀλ ≤ tol_gap_abs, or sᵀλ ≤ tol_gap_rel·|½zᵀPz + qᵀz|. Clarabel's defaults are
    /// 1e-8 / 1e-8; benthic runs Clarabel at 1e-10 absolute.
    pub tol_gap_abs: f64,
    pub tol_gap_rel: f64,
    /// Farkas test on the scaled duals y = λ/‖λ‖∞ once ‖λ‖∞ > 1/tol_infeas:
    /// ‖Aᵀy‖∞ ≤ tol_infeas·(1 + ‖A‖max) and bᵀy < −tol_infeas·(1 + ‖b‖∞) reports infeasible.
    pub tol_infeas: f64,
    /// Fraction of the step to the boundary taken (keeps s, λ strictly interior).
    pub step_fraction: f64,
    /// Floor applied to the warm-start slacks and duals (see [`Start::Warm`]). Closed loop on
    /// Case 1 (`warm_start_modes_agree`), dense iterations per step with primal–dual warm
    /// start at floors 1e-1 / 1e-2 / 1e-3: 6.4 / 6.5 / 5.7 at (10,5), 6.1 / 6.1 / 5.2 at
    /// (20,10) (cold: 10.1 and 14.2); at 1e-6 solves start failing. 1e-2 keeps a margin.
    pub warm_floor: f64,
    /// Most iterative-refinement passes on each Newton direction (each stops early once
    /// the unreduced residual is at rounding level). 3 keeps degenerate random QPs from
    /// stalling at a dual residual of ~1e-9 (1 pass still fails 1 in ~1500).
    pub refine_steps: u32,
    /// Refinement runs only once max W / min W exceeds this (the reduced solve is exact to
    /// rounding before; skipping it there halves the cost of an iteration).
    pub refine_w_ratio: f64,
    /// Polishing: an iterate that meets the tolerances is returned at once only when every
    /// pair is decided, min(s_i, λ_i) ≤ tol_sharp; otherwise up to `max_polish` further
    /// iterations run, each accepted only while the tolerances still hold (else the last
    /// accepted point is returned). The gap test alone lets a pair like s = 1e-6,
    /// λ = 1e-4 through, which leaves z ~1e-6 off the optimum.
    pub tol_sharp: f64,
    pub max_polish: u32,
}

impl Default for IpmSettings {
    fn default() -> Self {
        Self {
            max_iter: 50,
            tol_feas: 1e-10,
            tol_gap_abs: 1e-10,
            tol_gap_rel: 1e-12,
            tol_infeas: 1e-9,
            step_fraction: 0.99,
            warm_floor: 1e-2,
            refine_steps: 3,
            refine_w_ratio: 1e8,
            tol_sharp: 1e-9,
            max_polish: 3,
        }
    }
}

/// How a solve finished. Only `Optimal` carries a usable solution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IpmStatus {
    Optimal,
    MaxIterations,
    /// Cholesky pivot not positive, a non-finite iterate, or the step collapsed.
    NumericalError,
    /// Farkas certificate found: no z satisfies Az ≤ b.
    PrimalInfeasible,
    /// P, q, A or b contained NaN/inf; nothing was iterated.
    NonFiniteData,
}

/// Outcome of one solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IpmInfo {
    pub status: IpmStatus,
    pub iterations: u32,
    pub primal_residual: f64,
    pub dual_residual: f64,
    pub gap: f64,
    pub objective: f64,
}

/// Starting point of a solve.
#[derive(Debug, Clone, Copy)]
pub enum Start<'a> {
    /// Mehrotra-style heuristic (Nocedal & Wright §16.6): one affine step from z = 0,
    /// s = λ = 1, then s, λ lifted to ≥ 1 in magnitude.
    Cold,
    /// Primal (and optionally dual) guess, e.g. the previous solution shifted by one move:
    /// s = max(b − Az, floor), λ = max(λ_guess, floor) or floor when no dual guess.
    /// The floor keeps the point interior and away from the boundary (a warm point on the
    /// boundary stalls an interior-point method).
    Warm {
        z: &'a DVector<f64>,
        lambda: Option<&'a DVector<f64>>,
    },
}

/// The solver with its work storage for one (n, m) shape.
#[derive(Debug, Clone)]
pub struct DenseIpm {
    n: usize,
    m: usize,
    settings: IpmSettings,
    z: DVector<f64>,
    s: DVector<f64>,
    lam: DVector<f64>,
    rd: DVector<f64>,
    rp: DVector<f64>,
    k: DMatrix<f64>,
    w: DVector<f64>,
    rhs: DVector<f64>,
    dz: DVector<f64>,
    ds: DVector<f64>,
    dl: DVector<f64>,
    dz_a: DVector<f64>,
    ds_a: DVector<f64>,
    dl_a: DVector<f64>,
    rc: DVector<f64>,
    tm: DVector<f64>,
    tn: DVector<f64>,
    e1: DVector<f64>,
    e2: DVector<f64>,
    e3: DVector<f64>,
    cz: DVector<f64>,
    cs: DVector<f64>,
    cl: DVector<f64>,
    bz: DVector<f64>,
    bs: DVector<f64>,
    bl: DVector<f64>,
    /// max W / min W of the current factor.
    w_ratio: f64,
}

impl DenseIpm {
    pub fn new(n: usize, m: usize, settings: IpmSettings) -> Self {
        let vn = || DVector::zeros(n);
        let vm = || DVector::zeros(m);
        Self {
            n,
            m,
            settings,
            z: vn(),
            s: vm(),
            lam: vm(),
            rd: vn(),
            rp: vm(),
            k: DMatrix::zeros(n, n),
            w: vm(),
            rhs: vn(),
            dz: vn(),
            ds: vm(),
            dl: vm(),
            dz_a: vn(),
            ds_a: vm(),
            dl_a: vm(),
            rc: vm(),
            tm: vm(),
            tn: vn(),
            e1: vn(),
            e2: vm(),
            e3: vm(),
            cz: vn(),
            cs: vm(),
            cl: vm(),
            bz: vn(),
            bs: vm(),
            bl: vm(),
            w_ratio: f64::INFINITY,
        }
    }

    pub fn settings(&self) -> &IpmSettings {
        &self.settings
    }

    pub fn set_settings(&mut self, s: IpmSettings) {
        self.settings = s;
    }

    /// The last iterate (the solution after `Optimal`).
    pub fn z(&self) -> &DVector<f64> {
        &self.z
    }

    pub fn lambda(&self) -> &DVector<f64> {
        &self.lam
    }

    /// s = b − Az of the last iterate (up to the primal residual).
    pub fn slack(&self) -> &DVector<f64> {
        &self.s
    }

    /// Solves `qp`; the shapes must be those given at construction.
    pub fn solve<C: Constraints>(&mut self, qp: &DenseQp<C>, start: Start) -> IpmInfo {
        let mut info = IpmInfo {
            status: IpmStatus::NumericalError,
            iterations: 0,
            primal_residual: f64::INFINITY,
            dual_residual: f64::INFINITY,
            gap: f64::INFINITY,
            objective: f64::NAN,
        };
        if qp.n() != self.n || qp.m() != self.m || qp.a.nrows() != self.m {
            return info;
        }
        if !qp.is_finite() {
            info.status = IpmStatus::NonFiniteData;
            return info;
        }
        let st = self.settings;
        let b_scale = 1.0 + qp.b.amax();
        let a_scale = 1.0 + qp.a.max_abs();
        if self.initialise(qp, start).is_err() {
            return info;
        }
        let mut small_steps = 0u32;
        // Best accepted iterate while polishing (see `IpmSettings::tol_sharp`).
        let mut accepted: Option<IpmInfo> = None;
        let mut polish_steps = 0u32;
        loop {
            let (p_scale, d_scale) = self.residuals(qp);
            let gap = self.s.dot(&self.lam);
            let obj = 0.5 * self.z.dot(&self.tn) + qp.q.dot(&self.z);
            info.primal_residual = self.rp.amax();
            info.dual_residual = self.rd.amax();
            info.gap = gap;
            info.objective = obj;
            if !(gap.is_finite() && info.primal_residual.is_finite() && obj.is_finite()) {
                return self.finish(accepted, info, IpmStatus::NumericalError);
            }
            let converged = info.primal_residual <= st.tol_feas * p_scale
                && info.dual_residual <= st.tol_feas * d_scale
                && (gap <= st.tol_gap_abs || gap <= st.tol_gap_rel * obj.abs());
            if converged {
                info.status = IpmStatus::Optimal;
                let sharp = self
                    .s
                    .iter()
                    .zip(self.lam.iter())
                    .all(|(s, l)| s.min(*l) <= st.tol_sharp);
                if sharp || polish_steps >= st.max_polish || info.iterations >= st.max_iter {
                    return info;
                }
                self.backup();
                accepted = Some(info);
                polish_steps += 1;
            } else if accepted.is_some() {
                // a polishing step lost the accepted accuracy: return the accepted point
                return self.finish(accepted, info, IpmStatus::NumericalError);
            }
            if self.certifies_infeasible(qp, a_scale, b_scale) {
                info.status = IpmStatus::PrimalInfeasible;
                return info;
            }
            if info.iterations >= st.max_iter {
                info.status = IpmStatus::MaxIterations;
                return info;
            }
            info.iterations += 1;
            if let Err(status) = self.step(qp, gap, &mut small_steps) {
                return self.finish(accepted, info, status);
            }
        }
    }

    /// One predictor–corrector iteration from the current point (residuals current).
    fn step<C: Constraints>(
        &mut self,
        qp: &DenseQp<C>,
        gap: f64,
        small_steps: &mut u32,
    ) -> Result<(), IpmStatus> {
        let st = self.settings;
        let m = self.m as f64;
        let mu = gap / m;
        if self.factor(qp).is_err() {
            return Err(IpmStatus::NumericalError);
        }
        // predictor: r_c = s∘λ, so Λ⁻¹r_c = s
        self.rc.copy_from(&self.s);
        self.direction(qp, false);
        let alpha_a = self.max_step();
        let mut mu_a = 0.0;
        for i in 0..self.m {
            mu_a += (self.s[i] + alpha_a * self.ds[i]) * (self.lam[i] + alpha_a * self.dl[i]);
        }
        mu_a /= m;
        let sigma = (mu_a / mu).clamp(0.0, 1.0).powi(3);
        std::mem::swap(&mut self.dz, &mut self.dz_a);
        std::mem::swap(&mut self.ds, &mut self.ds_a);
        std::mem::swap(&mut self.dl, &mut self.dl_a);
        // corrector: Λ⁻¹r_c = s + (ds_a∘dλ_a − σμ)/λ
        for i in 0..self.m {
            self.rc[i] = self.s[i] + (self.ds_a[i] * self.dl_a[i] - sigma * mu) / self.lam[i];
        }
        self.direction(qp, true);
        let alpha = (st.step_fraction * self.max_step()).min(1.0);
        if !alpha.is_finite() {
            return Err(IpmStatus::NumericalError);
        }
        *small_steps = if alpha < 1e-8 { *small_steps + 1 } else { 0 };
        if *small_steps >= 3 {
            return Err(IpmStatus::NumericalError);
        }
        self.z.axpy(alpha, &self.dz, 1.0);
        self.s.axpy(alpha, &self.ds, 1.0);
        self.lam.axpy(alpha, &self.dl, 1.0);
        if self
            .s
            .iter()
            .chain(self.lam.iter())
            .any(|v| v.is_nan() || *v <= 0.0)
        {
            return Err(IpmStatus::NumericalError);
        }
        Ok(())
    }

    /// Saves the current iterate.
    fn backup(&mut self) {
        self.bz.copy_from(&self.z);
        self.bs.copy_from(&self.s);
        self.bl.copy_from(&self.lam);
    }

    /// Ends a solve that failed with `status`: back to the accepted point if there is one.
    fn finish(
        &mut self,
        accepted: Option<IpmInfo>,
        mut info: IpmInfo,
        status: IpmStatus,
    ) -> IpmInfo {
        match accepted {
            Some(acc) => {
                self.z.copy_from(&self.bz);
                self.s.copy_from(&self.bs);
                self.lam.copy_from(&self.bl);
                IpmInfo {
                    iterations: info.iterations,
                    ..acc
                }
            }
            None => {
                info.status = status;
                info
            }
        }
    }

    fn initialise<C: Constraints>(&mut self, qp: &DenseQp<C>, start: Start) -> Result<(), ()> {
        let floor = self.settings.warm_floor;
        match start {
            Start::Warm { z, lambda } if z.len() == self.n && z.iter().all(|v| v.is_finite()) => {
                self.z.copy_from(z);
                qp.a.mul(&self.z, &mut self.s);
                for i in 0..self.m {
                    self.s[i] = (qp.b[i] - self.s[i]).max(floor);
                }
                match lambda {
                    Some(l) if l.len() == self.m => {
                        for i in 0..self.m {
                            let v = l[i];
                            self.lam[i] = if v.is_finite() { v.max(floor) } else { floor };
                        }
                    }
                    _ => self.lam.fill(floor),
                }
                Ok(())
            }
            _ => {
                self.z.fill(0.0);
                self.s.fill(1.0);
                self.lam.fill(1.0);
                let _ = self.residuals(qp);
                self.factor(qp)?;
                self.rc.copy_from(&self.s);
                self.direction(qp, false);
                self.z += &self.dz;
                for i in 0..self.m {
                    self.s[i] = (self.s[i] + self.ds[i]).abs().max(1.0);
                    self.lam[i] = (self.lam[i] + self.dl[i]).abs().max(1.0);
                }
                Ok(())
            }
        }
    }

    /// r_d = Pz + q + Aᵀλ, r_p = Az + s − b; leaves Pz in `tn`. Returns the scales of the
    /// feasibility tests, 1 + max(‖Az‖∞, ‖s‖∞, ‖b‖∞) and 1 + max(‖Pz‖∞, ‖Aᵀλ‖∞, ‖q‖∞)
    /// (as Clarabel's), so cancellation in large terms does not block convergence.
    fn residuals<C: Constraints>(&mut self, qp: &DenseQp<C>) -> (f64, f64) {
        self.tn.gemv(1.0, &qp.p, &self.z, 0.0);
        qp.a.tr_mul(&self.lam, &mut self.rd);
        let dual = 1.0 + self.tn.amax().max(self.rd.amax()).max(qp.q.amax());
        self.rd += &self.tn;
        self.rd += &qp.q;
        qp.a.mul(&self.z, &mut self.rp);
        let primal = 1.0 + self.rp.amax().max(self.s.amax()).max(qp.b.amax());
        self.rp += &self.s;
        self.rp -= &qp.b;
        (primal, dual)
    }

    /// K = P + AᵀWA, factored in place.
    fn factor<C: Constraints>(&mut self, qp: &DenseQp<C>) -> Result<(), ()> {
        let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
        for i in 0..self.m {
            let w = self.lam[i] / self.s[i];
            self.w[i] = w;
            lo = lo.min(w);
            hi = hi.max(w);
        }
        self.w_ratio = hi / lo;
        self.k.copy_from(&qp.p);
        qp.a.add_gram_lower(&self.w, &mut self.k);
        cholesky_in_place(&mut self.k).map_err(|_| ())
    }

    /// Newton direction for the current factor and `rc` = Λ⁻¹r_c, with `refine_steps` of
    /// iterative refinement against the unreduced system. Near the end W spans ~1e±15 and
    /// dλ = W(·) loses digits, which without refinement stalls the dual residual at ~1e-9.
    /// Only the corrector is refined: the predictor merely sets σ and the second-order
    /// term, and an error there is corrected by the refined corrector.
    fn direction<C: Constraints>(&mut self, qp: &DenseQp<C>, refine: bool) {
        newton(
            &self.k,
            &qp.a,
            &self.w,
            &self.rd,
            &self.rp,
            &self.rc,
            &mut self.tm,
            &mut self.rhs,
            &mut self.dz,
            &mut self.ds,
            &mut self.dl,
        );
        // the plain solve is accurate while W is benign (most iterations)
        if !refine || self.w_ratio.is_nan() || self.w_ratio <= self.settings.refine_w_ratio {
            return;
        }
        for _ in 0..self.settings.refine_steps {
            // residuals of P dz + Aᵀdλ = −r_d, A dz + ds = −r_p, ds + Λ⁻¹S dλ = −Λ⁻¹r_c,
            // negated into "r" form for the same solve
            self.e1.gemv(1.0, &qp.p, &self.dz, 0.0);
            qp.a.tr_mul(&self.dl, &mut self.rhs);
            self.e1 += &self.rhs;
            self.e1 += &self.rd;
            qp.a.mul(&self.dz, &mut self.e2);
            for i in 0..self.m {
                self.e2[i] += self.ds[i] + self.rp[i];
                self.e3[i] = self.ds[i] + self.dl[i] / self.w[i] + self.rc[i];
            }
            // already exact to rounding: stop refining
            let scale = 1.0 + self.rd.amax().max(self.rp.amax()).max(self.rc.amax());
            if self.e1.amax().max(self.e2.amax()).max(self.e3.amax()) <= 1e-15 * scale {
                break;
            }
            newton(
                &self.k,
                &qp.a,
                &self.w,
                &self.e1,
                &self.e2,
                &self.e3,
                &mut self.tm,
                &mut self.rhs,
                &mut self.cz,
                &mut self.cs,
                &mut self.cl,
            );
            self.dz += &self.cz;
            self.ds += &self.cs;
            self.dl += &self.cl;
        }
    }

    /// Largest α ≤ 1 keeping s + α ds ≥ 0 and λ + α dλ ≥ 0.
    fn max_step(&self) -> f64 {
        let mut a = 1.0f64;
        for i in 0..self.m {
            if self.ds[i] < 0.0 {
                a = a.min(-self.s[i] / self.ds[i]);
            }
            if self.dl[i] < 0.0 {
                a = a.min(-self.lam[i] / self.dl[i]);
            }
        }
        a
    }

    /// Farkas test on y = λ/‖λ‖∞ (residuals must be current: Aᵀλ = r_d − Pz − q).
    fn certifies_infeasible<C: Constraints>(
        &mut self,
        qp: &DenseQp<C>,
        a_scale: f64,
        b_scale: f64,
    ) -> bool {
        let tol = self.settings.tol_infeas;
        let lmax = self.lam.amax();
        if lmax.is_nan() || lmax <= 1.0 / tol {
            return false;
        }
        let mut aty = 0.0f64;
        for j in 0..self.n {
            aty = aty.max(((self.rd[j] - self.tn[j] - qp.q[j]) / lmax).abs());
        }
        let bty = qp.b.dot(&self.lam) / lmax;
        aty <= tol * a_scale && bty < -tol * b_scale
    }
}

/// One solve of the reduced Newton system: dz = K⁻¹(−r_d − AᵀW(r_p − rc)),
/// dλ = W(A dz + r_p − rc), ds = −rc − W⁻¹dλ (rc = Λ⁻¹r_c).
#[allow(clippy::too_many_arguments)]
fn newton<C: Constraints>(
    k: &DMatrix<f64>,
    a: &C,
    w: &DVector<f64>,
    rd: &DVector<f64>,
    rp: &DVector<f64>,
    rc: &DVector<f64>,
    tm: &mut DVector<f64>,
    rhs: &mut DVector<f64>,
    dz: &mut DVector<f64>,
    ds: &mut DVector<f64>,
    dl: &mut DVector<f64>,
) {
    let m = w.len();
    for i in 0..m {
        tm[i] = w[i] * (rp[i] - rc[i]);
    }
    a.tr_mul(tm, rhs);
    for j in 0..dz.len() {
        dz[j] = -rd[j] - rhs[j];
    }
    cholesky_solve(k, dz);
    a.mul(dz, tm);
    for i in 0..m {
        dl[i] = w[i] * (tm[i] + rp[i] - rc[i]);
        ds[i] = -rc[i] - dl[i] / w[i];
    }
}
