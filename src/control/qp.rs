//! Condensed QP of the Δu-MPC (Eq. 6–9) in z = [ΔŨ; M] with a fixed sparsity pattern, plus
//! the shared pieces both QP forms use (fixed CSC patterns, step data, decoded plan).
//!
//! ½zᵀHz + fᵀz, H = 2·blockdiag(ΘᵀQΘ + R, ρ), f = [2ΘᵀQE; 0]. Rows (all `Az ≤ b`, one
//! nonnegative cone): rate ±(ΔU) ≤ du_max, absolute u_min ≤ U ≤ u_max over the Nc moves,
//! 0 ≤ M ≤ M_max, and the corridor ±e_lat(t+j) − M ≤ e_max at the corridor steps.
//! Every entry that can be non-zero is stored (even when it happens to be 0.0) so the
//! pattern never changes and Clarabel accepts in-place updates.

use clarabel::algebra::CscMatrix;
use clarabel::solver::SupportedConeT;
use nalgebra::{DMatrix, Matrix2, Vector2, Vector3};

use super::predict::Prediction;
use super::{InputLimits, ReferenceWindow};
use crate::model::{Pose, WheelSpeeds};

/// A CSC sparsity pattern whose entries are described by a value source `S`.
#[derive(Debug, Clone)]
pub(crate) struct Pattern<S> {
    pub m: usize,
    pub n: usize,
    pub colptr: Vec<usize>,
    pub rowval: Vec<usize>,
    pub src: Vec<S>,
}

impl<S: Copy> Pattern<S> {
    /// Sorts (row, col, source) triplets into CSC order. Triplets must be distinct.
    pub fn from_triplets(m: usize, n: usize, mut t: Vec<(usize, usize, S)>) -> Self {
        t.sort_by_key(|&(r, c, _)| (c, r));
        let mut colptr = vec![0usize; n + 1];
        for &(_, c, _) in &t {
            colptr[c + 1] += 1;
        }
        for c in 0..n {
            colptr[c + 1] += colptr[c];
        }
        Self {
            m,
            n,
            colptr,
            rowval: t.iter().map(|e| e.0).collect(),
            src: t.iter().map(|e| e.2).collect(),
        }
    }

    pub fn nnz(&self) -> usize {
        self.rowval.len()
    }

    pub fn to_csc(&self, nz: &[f64]) -> CscMatrix<f64> {
        CscMatrix::new(
            self.m,
            self.n,
            self.colptr.clone(),
            self.rowval.clone(),
            nz.to_vec(),
        )
    }

    /// Dense copy (tests and reference solves).
    #[cfg(test)]
    pub fn to_dense(&self, nz: &[f64]) -> DMatrix<f64> {
        let mut d = DMatrix::zeros(self.m, self.n);
        for c in 0..self.n {
            for k in self.colptr[c]..self.colptr[c + 1] {
                d[(self.rowval[k], c)] = nz[k];
            }
        }
        d
    }
}

/// Weights and limits shared by both QP forms, fixed at construction.
#[derive(Debug, Clone, Copy)]
pub(crate) struct QpParams {
    pub np: usize,
    pub nc: usize,
    pub q: Vector3<f64>,
    pub r: f64,
    pub rho: f64,
    pub slack_linear: f64,
    pub corridor_m: f64,
    pub slack_max_m: f64,
    pub limits: InputLimits,
}

/// What every controller built on an MPC tuning checks and shares: the period in seconds,
/// the QP parameters and the corridor steps.
pub(crate) struct Setup {
    pub dt_s: f64,
    pub prm: QpParams,
    pub steps: Vec<usize>,
}

impl Setup {
    /// Validates the vehicle, the tuning, the limits and the period (the checks the LTV-MPC
    /// and the NMPC constructors share) and derives the QP parameters.
    pub fn new(
        vehicle: &crate::model::VehicleParams,
        mpc: &super::MpcConfig,
        limits: InputLimits,
        period: std::time::Duration,
    ) -> Result<Self, super::ControlError> {
        vehicle.validate()?;
        mpc.validate()?;
        limits.validate()?;
        let dt_s = period.as_secs_f64();
        if !(0.001..=60.0).contains(&dt_s) {
            return Err(super::ControlError::Period { value_s: dt_s });
        }
        Ok(Self {
            dt_s,
            prm: QpParams {
                np: mpc.np,
                nc: mpc.nc,
                q: Vector3::from(mpc.q),
                r: mpc.r,
                rho: mpc.rho,
                slack_linear: mpc.slack_linear_weight,
                corridor_m: mpc.corridor_m,
                slack_max_m: mpc.slack_max_m,
                limits,
            },
            steps: super::corridor_steps(mpc.np, mpc.corridor_points),
        })
    }
}

/// Per-cycle inputs of the assembly.
pub(crate) struct StepData<'a> {
    pub window: &'a ReferenceWindow<'a>,
    /// x̃(t) with the heading error wrapped.
    pub x_err: Vector3<f64>,
    /// Ũ(t−1) = u_prev − u_r(t−1).
    pub u_err_prev: Vector2<f64>,
}

impl StepData<'_> {
    /// u_r(t+i) as a vector, i = 0..Np−1.
    #[inline]
    pub fn u_ref(&self, i: usize) -> Vector2<f64> {
        ws(self.window.inputs[i + 1])
    }

    /// U_r(t+i) − U_r(t+i−1).
    #[inline]
    pub fn du_ref(&self, i: usize) -> Vector2<f64> {
        ws(self.window.inputs[i + 1]) - ws(self.window.inputs[i])
    }

    /// Lateral unit normal (−sin φ_r, cos φ_r) of the reference at step j.
    #[inline]
    pub fn normal(&self, j: usize) -> Vector2<f64> {
        let (s, c) = self.window.poses[j].heading_rad.sin_cos();
        Vector2::new(-s, c)
    }
}

#[inline]
pub(crate) fn ws(u: WheelSpeeds) -> Vector2<f64> {
    Vector2::new(u.left_rad_s, u.right_rad_s)
}

/// Row offsets of the inequality block shared by both forms (relative to its start).
#[derive(Debug, Clone, Copy)]
pub(crate) struct IneqRows {
    pub rate_hi: usize,
    pub rate_lo: usize,
    pub abs_hi: usize,
    pub abs_lo: usize,
    pub m_hi: usize,
    pub m_lo: usize,
    pub corr_hi: usize,
    pub corr_lo: usize,
    pub count: usize,
}

impl IneqRows {
    pub fn new(nc: usize, n_corr: usize, offset: usize) -> Self {
        let k = 2 * nc;
        Self {
            rate_hi: offset,
            rate_lo: offset + k,
            abs_hi: offset + 2 * k,
            abs_lo: offset + 3 * k,
            m_hi: offset + 4 * k,
            m_lo: offset + 4 * k + 1,
            corr_hi: offset + 4 * k + 2,
            corr_lo: offset + 4 * k + 2 + n_corr,
            count: 4 * k + 2 + 2 * n_corr,
        }
    }
}

/// The decoded solution: absolute planned inputs U(t+i) (i < Nc), predicted absolute poses
/// x(t+j) (j = 1..Np) and the slack.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    pub inputs: Vec<WheelSpeeds>,
    pub predicted: Vec<Pose>,
    pub slack_m: f64,
}

impl Plan {
    pub fn new(np: usize, nc: usize) -> Self {
        Self {
            inputs: vec![WheelSpeeds::ZERO; nc],
            predicted: vec![Pose::default(); np],
            slack_m: 0.0,
        }
    }
}

/// Source of a condensed constraint-matrix entry.
#[derive(Debug, Clone, Copy)]
pub(crate) enum CondSrc {
    Const(f64),
    /// sign · (corridor coefficient of point p on decision column col).
    Corr {
        p: usize,
        col: usize,
        sign: f64,
    },
}

/// Condensed QP buffers (all preallocated).
#[derive(Debug, Clone)]
pub(crate) struct CondensedQp {
    prm: QpParams,
    steps: Vec<usize>,
    rows: IneqRows,
    p_pat: Pattern<()>,
    pub p_nz: Vec<f64>,
    pub q: Vec<f64>,
    a_pat: Pattern<CondSrc>,
    pub a_nz: Vec<f64>,
    pub b: Vec<f64>,
    /// ΘᵀQΘ + R (2Nc × 2Nc), then scaled into p_nz.
    h: DMatrix<f64>,
    /// Corridor coefficients n_jᵀΘ_xy(j, i), row-major (point, column).
    corr: Vec<f64>,
    corr_off: Vec<f64>,
    du: Vec<Vector2<f64>>,
}

impl CondensedQp {
    pub fn new(prm: QpParams, steps: &[usize]) -> Self {
        let (nc, nu) = (prm.nc, 2 * prm.nc);
        let n = nu + 1;
        let nk = steps.len();
        let rows = IneqRows::new(nc, nk, 0);
        // P: dense upper triangle of the ΔŨ block, then the slack diagonal.
        let mut pt = Vec::new();
        for c in 0..nu {
            for r in 0..=c {
                pt.push((r, c, ()));
            }
        }
        pt.push((nu, nu, ()));
        let p_pat = Pattern::from_triplets(n, n, pt);
        let mut at = Vec::new();
        for i in 0..nc {
            for w in 0..2 {
                let col = 2 * i + w;
                at.push((rows.rate_hi + col, col, CondSrc::Const(1.0)));
                at.push((rows.rate_lo + col, col, CondSrc::Const(-1.0)));
                for i2 in i..nc {
                    at.push((rows.abs_hi + 2 * i2 + w, col, CondSrc::Const(1.0)));
                    at.push((rows.abs_lo + 2 * i2 + w, col, CondSrc::Const(-1.0)));
                }
            }
        }
        at.push((rows.m_hi, nu, CondSrc::Const(1.0)));
        at.push((rows.m_lo, nu, CondSrc::Const(-1.0)));
        for (p, &j) in steps.iter().enumerate() {
            for col in 0..2 * j.min(nc) {
                at.push((rows.corr_hi + p, col, CondSrc::Corr { p, col, sign: 1.0 }));
                at.push((rows.corr_lo + p, col, CondSrc::Corr { p, col, sign: -1.0 }));
            }
            at.push((rows.corr_hi + p, nu, CondSrc::Const(-1.0)));
            at.push((rows.corr_lo + p, nu, CondSrc::Const(-1.0)));
        }
        let a_pat = Pattern::from_triplets(rows.count, n, at);
        let mut s = Self {
            prm,
            steps: steps.to_vec(),
            rows,
            p_nz: vec![0.0; p_pat.nnz()],
            p_pat,
            q: vec![0.0; n],
            a_nz: Vec::new(),
            a_pat,
            b: vec![0.0; rows.count],
            h: DMatrix::zeros(nu, nu),
            corr: vec![0.0; nk * nu],
            corr_off: vec![0.0; nk],
            du: vec![Vector2::zeros(); nc],
        };
        s.a_nz = vec![0.0; s.a_pat.nnz()];
        s.fill_a();
        s
    }

    /// Patterns of P (upper triangle) and A, the row layout and Nc (for the dense path).
    pub fn layout(&self) -> (&Pattern<()>, &Pattern<CondSrc>, IneqRows, usize) {
        (&self.p_pat, &self.a_pat, self.rows, self.prm.nc)
    }

    /// Corridor steps and coefficients n_jᵀΘ_xy(j, i), row-major (point, ΔŨ column).
    pub fn corridor(&self) -> (&[usize], &[f64]) {
        (&self.steps, &self.corr)
    }

    /// The assembled data (P upper-triangle and A nonzeros in CSC order, q, b).
    pub fn buffers(&self) -> (&[f64], &[f64], &[f64], &[f64]) {
        (&self.p_nz, &self.q, &self.a_nz, &self.b)
    }

    pub fn cones(&self) -> Vec<SupportedConeT<f64>> {
        vec![SupportedConeT::NonnegativeConeT(self.rows.count)]
    }

    pub fn p_csc(&self) -> CscMatrix<f64> {
        self.p_pat.to_csc(&self.p_nz)
    }

    pub fn a_csc(&self) -> CscMatrix<f64> {
        self.a_pat.to_csc(&self.a_nz)
    }

    fn fill_a(&mut self) {
        let nu = 2 * self.prm.nc;
        for (v, s) in self.a_nz.iter_mut().zip(&self.a_pat.src) {
            *v = match *s {
                CondSrc::Const(c) => c,
                CondSrc::Corr { p, col, sign } => sign * self.corr[p * nu + col],
            };
        }
    }

    /// Builds P, q, A, b for this cycle. `pred` must hold Θ and the free response.
    pub fn assemble(&mut self, pred: &Prediction, d: &StepData) {
        let QpParams {
            np, nc, q: qw, r, ..
        } = self.prm;
        let nu = 2 * nc;
        // H = ΘᵀQΘ + R and f = ΘᵀQE, by 2×2 / 2×1 blocks
        self.q.iter_mut().for_each(|v| *v = 0.0);
        for l in 0..nc {
            for j in (l + 1)..=np {
                let qt = pred.theta(j, l);
                let qtl = nalgebra::Matrix3x2::from_fn(|rr, cc| qw[rr] * qt[(rr, cc)]);
                let fl = qtl.transpose() * pred.free(j);
                self.q[2 * l] += 2.0 * fl[0];
                self.q[2 * l + 1] += 2.0 * fl[1];
                for i in 0..=l {
                    let blk: Matrix2<f64> = pred.theta(j, i).transpose() * qtl;
                    for a in 0..2 {
                        for b in 0..2 {
                            let v = blk[(a, b)];
                            // j = l+1 is the first non-zero term of block (i, l): overwrite
                            if j == l + 1 {
                                self.h[(2 * i + a, 2 * l + b)] = v;
                            } else {
                                self.h[(2 * i + a, 2 * l + b)] += v;
                            }
                        }
                    }
                }
            }
        }
        let mut k = 0;
        for c in 0..nu {
            for rr in 0..=c {
                let mut v = self.h[(rr, c)];
                if rr == c {
                    v += r;
                }
                self.p_nz[k] = 2.0 * v;
                k += 1;
            }
        }
        self.p_nz[k] = 2.0 * self.prm.rho;
        self.q[nu] = self.prm.slack_linear;

        // corridor coefficients and offsets
        for (p, &j) in self.steps.iter().enumerate() {
            let nrm = d.normal(j);
            for i in 0..j.min(nc) {
                let t = pred.theta(j, i);
                for w in 0..2 {
                    self.corr[p * nu + 2 * i + w] = nrm[0] * t[(0, w)] + nrm[1] * t[(1, w)];
                }
            }
            let e = pred.free(j);
            self.corr_off[p] = nrm[0] * e[0] + nrm[1] * e[1];
        }
        self.fill_a();

        // b
        let lim = self.prm.limits;
        let rows = self.rows;
        for i in 0..nc {
            let dur = d.du_ref(i);
            let ur = d.u_ref(i);
            for w in 0..2 {
                let c = 2 * i + w;
                self.b[rows.rate_hi + c] = lim.du_max_rad_s - dur[w];
                self.b[rows.rate_lo + c] = lim.du_max_rad_s + dur[w];
                self.b[rows.abs_hi + c] = lim.u_max_rad_s - ur[w] - d.u_err_prev[w];
                self.b[rows.abs_lo + c] = -lim.u_min_rad_s + ur[w] + d.u_err_prev[w];
            }
        }
        self.b[rows.m_hi] = self.prm.slack_max_m;
        self.b[rows.m_lo] = 0.0;
        for p in 0..self.steps.len() {
            self.b[rows.corr_hi + p] = self.prm.corridor_m - self.corr_off[p];
            self.b[rows.corr_lo + p] = self.prm.corridor_m + self.corr_off[p];
        }
    }

    /// Decodes Clarabel's x into absolute planned inputs and predicted poses.
    pub fn decode(&mut self, pred: &Prediction, d: &StepData, x: &[f64], plan: &mut Plan) {
        let QpParams { np, nc, .. } = self.prm;
        let mut u = d.u_err_prev;
        for i in 0..nc {
            self.du[i] = Vector2::new(x[2 * i], x[2 * i + 1]);
            u += self.du[i];
            let ua = d.u_ref(i) + u;
            plan.inputs[i] = WheelSpeeds::new(ua[0], ua[1]);
        }
        for j in 1..=np {
            let e = pred.predict_error(j, &self.du);
            plan.predicted[j - 1] = absolute(d.window.poses[j], e);
        }
        plan.slack_m = x[2 * nc];
    }

    #[cfg(test)]
    pub fn dense(&self) -> (DMatrix<f64>, Vec<f64>, DMatrix<f64>, Vec<f64>, usize) {
        let pu = self.p_pat.to_dense(&self.p_nz);
        let p = &pu + pu.transpose() - DMatrix::from_diagonal(&pu.diagonal());
        (
            p,
            self.q.clone(),
            self.a_pat.to_dense(&self.a_nz),
            self.b.clone(),
            0,
        )
    }
}

/// Reference pose plus predicted error.
#[inline]
pub(crate) fn absolute(r: Pose, e: Vector3<f64>) -> Pose {
    Pose::new(r.x_m + e[0], r.y_m + e[1], r.heading_rad + e[2])
}
