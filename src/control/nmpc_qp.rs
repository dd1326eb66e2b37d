//! The Gauss–Newton QP subproblems of the NMPC, linearised at the current SQP iterate, in
//! the two layouts: single shooting (condensed: z = [ΔŨ; M], states eliminated through the
//! rollout sensitivities, dense Hessian 2(GᵀQG + R)) and multiple shooting (sparse: x̃, Ũ
//! and M are variables, the linearised dynamics are equality rows, constant Hessian).
//!
//! Both are written in absolute variables (not steps), so the rate/range/slack rows are the
//! LTV-MPC's rows unchanged and the QP solution is the next candidate iterate. Every entry
//! that can be non-zero is stored, so the patterns never change and Clarabel accepts
//! in-place updates (docs/performance.md).

use clarabel::algebra::CscMatrix;
use clarabel::solver::SupportedConeT;
use nalgebra::{DMatrix, Matrix2, Matrix3x2, Vector2, Vector3};

use super::nmpc_support::QpData;
use super::qp::{CondSrc, IneqRows, Pattern, QpParams};
use super::sqp::{Iterate, Lin, Problem};

/// Rate, range and slack bounds of both layouts (the LTV-MPC's `b` for those rows).
/// `abs_offset` is what the range rows' variable omits: ũ(t−1) in single shooting (whose
/// variables are increments), zero in multiple shooting.
fn fill_linear_bounds(
    prm: &QpParams,
    prob: &Problem,
    rows: &IneqRows,
    b: &mut [f64],
    abs_offset: Vector2<f64>,
    rate_offset: Vector2<f64>,
) {
    let lim = prm.limits;
    for i in 0..prm.nc {
        let dur = prob.du_ref(i)
            - if i == 0 {
                rate_offset
            } else {
                Vector2::zeros()
            };
        let ur = prob.ur[i];
        for w in 0..2 {
            let c = 2 * i + w;
            b[rows.rate_hi + c] = lim.du_max_rad_s - dur[w];
            b[rows.rate_lo + c] = lim.du_max_rad_s + dur[w];
            b[rows.abs_hi + c] = lim.u_max_rad_s - ur[w] - abs_offset[w];
            b[rows.abs_lo + c] = -lim.u_min_rad_s + ur[w] + abs_offset[w];
        }
    }
    b[rows.m_hi] = prm.slack_max_m;
    b[rows.m_lo] = 0.0;
}

/// Single shooting, condensed.
#[derive(Debug, Clone)]
pub(crate) struct SingleShootingQp {
    prm: QpParams,
    steps: Vec<usize>,
    rows: IneqRows,
    p_pat: Pattern<()>,
    p_nz: Vec<f64>,
    q: Vec<f64>,
    a_pat: Pattern<CondSrc>,
    a_nz: Vec<f64>,
    b: Vec<f64>,
    /// Rollout sensitivities G(j, l) = ∂x(t+j)/∂Δũ_l at index (j−1)·Nc + l.
    g: Vec<Matrix3x2<f64>>,
    /// E'_j = x̃_j − Σ_l G(j,l) Δũ_l: the linearised response at ΔŨ = 0.
    e: Vec<Vector3<f64>>,
    du: Vec<Vector2<f64>>,
    h: DMatrix<f64>,
    corr: Vec<f64>,
}

impl SingleShootingQp {
    pub fn new(prm: QpParams, steps: &[usize]) -> Self {
        let (np, nc, nu) = (prm.np, prm.nc, 2 * prm.nc);
        let n = nu + 1;
        let nk = steps.len();
        let rows = IneqRows::new(nc, nk, 0);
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
            a_nz: vec![0.0; a_pat.nnz()],
            a_pat,
            b: vec![0.0; rows.count],
            g: vec![Matrix3x2::zeros(); np * nc],
            e: vec![Vector3::zeros(); np],
            du: vec![Vector2::zeros(); nc],
            h: DMatrix::zeros(nu, nu),
            corr: vec![0.0; nk * nu],
        };
        s.fill_a();
        s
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

    #[inline]
    fn g(&self, j: usize, l: usize) -> &Matrix3x2<f64> {
        &self.g[(j - 1) * self.prm.nc + l]
    }

    /// `it.xt` must be the rollout of `it` (as in every single-shooting iterate).
    pub fn assemble(&mut self, prob: &Problem, lin: &Lin, it: &Iterate) {
        let QpParams {
            np, nc, q: qw, r, ..
        } = self.prm;
        let nu = 2 * nc;
        for l in 0..nc {
            let mut s = lin.b[l];
            self.g[l * nc + l] = s;
            for k in (l + 1)..np {
                s = lin.a[k] * s + lin.b[k];
                self.g[k * nc + l] = s;
            }
            self.du[l] = it.du(prob, l);
        }
        for j in 1..=np {
            let mut e = it.xt[j - 1];
            for l in 0..j.min(nc) {
                e -= self.g(j, l) * self.du[l];
            }
            self.e[j - 1] = e;
        }
        // H = GᵀQG + R (upper blocks), f = 2GᵀQE'
        self.q.iter_mut().for_each(|v| *v = 0.0);
        self.h.fill(0.0);
        for l in 0..nc {
            for j in (l + 1)..=np {
                let gl = *self.g(j, l);
                let qg = Matrix3x2::from_fn(|rr, cc| qw[rr] * gl[(rr, cc)]);
                let fl = qg.transpose() * self.e[j - 1];
                self.q[2 * l] += 2.0 * fl[0];
                self.q[2 * l + 1] += 2.0 * fl[1];
                for i in 0..=l {
                    let blk: Matrix2<f64> = self.g(j, i).transpose() * qg;
                    for a in 0..2 {
                        for b in 0..2 {
                            self.h[(2 * i + a, 2 * l + b)] += blk[(a, b)];
                        }
                    }
                }
            }
        }
        let mut k = 0;
        for c in 0..nu {
            for rr in 0..=c {
                let v = self.h[(rr, c)] + if rr == c { r } else { 0.0 };
                self.p_nz[k] = 2.0 * v;
                k += 1;
            }
        }
        self.p_nz[k] = 2.0 * self.prm.rho;
        // The LTV-MPC's linear slack weight, so both controllers solve the same problem.
        self.q[nu] = self.prm.slack_linear;
        fill_linear_bounds(
            &self.prm,
            prob,
            &self.rows,
            &mut self.b,
            prob.ut_prev,
            Vector2::zeros(),
        );
        for (p, &j) in self.steps.iter().enumerate() {
            let n = prob.normals[p];
            for i in 0..j.min(nc) {
                let t = *self.g(j, i);
                for w in 0..2 {
                    self.corr[p * nu + 2 * i + w] = n[0] * t[(0, w)] + n[1] * t[(1, w)];
                }
            }
            let e = self.e[j - 1];
            let off = n[0] * e[0] + n[1] * e[1];
            self.b[self.rows.corr_hi + p] = self.prm.corridor_m - off;
            self.b[self.rows.corr_lo + p] = self.prm.corridor_m + off;
        }
        self.fill_a();
    }

    /// ũ and M of the QP solution (states are left to the caller's rollout).
    pub fn decode(&self, x: &[f64], prob: &Problem, out: &mut Iterate) {
        let mut u = prob.ut_prev;
        for i in 0..self.prm.nc {
            u += Vector2::new(x[2 * i], x[2 * i + 1]);
            out.ut[i] = u;
        }
        out.m = x[2 * self.prm.nc];
    }

    fn corridor_dual_max(&self, z: &[f64]) -> f64 {
        let n = self.steps.len();
        z[self.rows.corr_hi..self.rows.corr_hi + 2 * n]
            .iter()
            .fold(0.0, |a, v| a.max(v.abs()))
    }
}

/// Source of a multiple-shooting constraint entry.
#[derive(Debug, Clone, Copy)]
enum MsSrc {
    Const(f64),
    /// −A_k(c, 2), the heading column of the error dynamics.
    NegA {
        k: usize,
        c: usize,
    },
    /// −B_k(c, w).
    NegB {
        k: usize,
        c: usize,
        w: usize,
    },
    /// sign · normal_p[comp].
    Normal {
        p: usize,
        comp: usize,
        sign: f64,
    },
}

/// Multiple shooting, sparse.
#[derive(Debug, Clone)]
pub(crate) struct MultipleShootingQp {
    prm: QpParams,
    rows: IneqRows,
    n_eq: usize,
    p_pat: Pattern<()>,
    p_nz: Vec<f64>,
    q: Vec<f64>,
    a_pat: Pattern<MsSrc>,
    a_nz: Vec<f64>,
    b: Vec<f64>,
}

impl MultipleShootingQp {
    #[inline]
    fn xcol(j: usize, c: usize) -> usize {
        3 * (j - 1) + c
    }

    pub fn new(prm: QpParams, steps: &[usize]) -> Self {
        let (np, nc) = (prm.np, prm.nc);
        let n = 3 * np + 2 * nc + 1;
        let n_eq = 3 * np;
        let rows = IneqRows::new(nc, steps.len(), n_eq);
        let ucol = |i: usize, w: usize| 3 * np + 2 * i + w;
        let mcol = 3 * np + 2 * nc;
        // P (upper triangle): 2Q on every x̃_j, 2r·DᵀD on each wheel's ũ sequence, 2ρ on M
        let mut pt = Vec::new();
        for j in 1..=np {
            for c in 0..3 {
                pt.push((Self::xcol(j, c), Self::xcol(j, c), 2.0 * prm.q[c]));
            }
        }
        for i in 0..nc {
            for w in 0..2 {
                let d = if i + 1 < nc { 4.0 } else { 2.0 };
                pt.push((ucol(i, w), ucol(i, w), d * prm.r));
                if i + 1 < nc {
                    pt.push((ucol(i, w), ucol(i + 1, w), -2.0 * prm.r));
                }
            }
        }
        pt.push((mcol, mcol, 2.0 * prm.rho));
        let pv = Pattern::from_triplets(n, n, pt);
        let p_nz = pv.src.clone();
        let p_pat = Pattern {
            m: n,
            n,
            colptr: pv.colptr,
            rowval: pv.rowval,
            src: vec![(); p_nz.len()],
        };
        let mut at = Vec::new();
        for k in 0..np {
            let ui = k.min(nc - 1);
            for c in 0..3 {
                let row = 3 * k + c;
                at.push((row, Self::xcol(k + 1, c), MsSrc::Const(1.0)));
                if k >= 1 {
                    at.push((row, Self::xcol(k, c), MsSrc::Const(-1.0)));
                    if c < 2 {
                        at.push((row, Self::xcol(k, 2), MsSrc::NegA { k, c }));
                    }
                }
                for w in 0..2 {
                    at.push((row, ucol(ui, w), MsSrc::NegB { k, c, w }));
                }
            }
        }
        for i in 0..nc {
            for w in 0..2 {
                let c = 2 * i + w;
                at.push((rows.rate_hi + c, ucol(i, w), MsSrc::Const(1.0)));
                at.push((rows.rate_lo + c, ucol(i, w), MsSrc::Const(-1.0)));
                if i >= 1 {
                    at.push((rows.rate_hi + c, ucol(i - 1, w), MsSrc::Const(-1.0)));
                    at.push((rows.rate_lo + c, ucol(i - 1, w), MsSrc::Const(1.0)));
                }
                at.push((rows.abs_hi + c, ucol(i, w), MsSrc::Const(1.0)));
                at.push((rows.abs_lo + c, ucol(i, w), MsSrc::Const(-1.0)));
            }
        }
        at.push((rows.m_hi, mcol, MsSrc::Const(1.0)));
        at.push((rows.m_lo, mcol, MsSrc::Const(-1.0)));
        for (p, &j) in steps.iter().enumerate() {
            for comp in 0..2 {
                let col = Self::xcol(j, comp);
                at.push((rows.corr_hi + p, col, MsSrc::Normal { p, comp, sign: 1.0 }));
                at.push((
                    rows.corr_lo + p,
                    col,
                    MsSrc::Normal {
                        p,
                        comp,
                        sign: -1.0,
                    },
                ));
            }
            at.push((rows.corr_hi + p, mcol, MsSrc::Const(-1.0)));
            at.push((rows.corr_lo + p, mcol, MsSrc::Const(-1.0)));
        }
        let a_pat = Pattern::from_triplets(n_eq + rows.count, n, at);
        Self {
            prm,
            rows,
            n_eq,
            p_pat,
            p_nz,
            q: vec![0.0; n],
            a_nz: vec![0.0; a_pat.nnz()],
            a_pat,
            b: vec![0.0; n_eq + rows.count],
        }
    }

    /// Linearised dynamics x̃_{k+1} − A_k x̃_k − B_k ũ_k = β_k about the iterate, with
    /// β_k = f(x̄_k, ū_k) − x_r(k+1) − A_k x̃̄_k − B_k ũ̄_k (x̃_0 is data: its term cancels).
    pub fn assemble(&mut self, prob: &Problem, lin: &Lin, it: &Iterate) {
        let (np, nc) = (self.prm.np, self.prm.nc);
        for (v, s) in self.a_nz.iter_mut().zip(&self.a_pat.src) {
            *v = match *s {
                MsSrc::Const(c) => c,
                MsSrc::NegA { k, c } => -lin.a[k][(c, 2)],
                MsSrc::NegB { k, c, w } => -lin.b[k][(c, w)],
                MsSrc::Normal { p, comp, sign } => sign * prob.normals[p][comp],
            };
        }
        for k in 0..np {
            let mut beta = lin.next[k] - lin.b[k] * it.ut[k.min(nc - 1)];
            if k >= 1 {
                beta -= lin.a[k] * it.xt[k - 1];
            }
            for c in 0..3 {
                self.b[3 * k + c] = beta[c];
            }
        }
        self.q.iter_mut().for_each(|v| *v = 0.0);
        for w in 0..2 {
            self.q[3 * np + w] = -2.0 * self.prm.r * prob.ut_prev[w];
        }
        self.q[3 * np + 2 * prob.nc] = self.prm.slack_linear;
        fill_linear_bounds(
            &self.prm,
            prob,
            &self.rows,
            &mut self.b,
            Vector2::zeros(),
            prob.ut_prev,
        );
        for p in 0..prob.steps.len() {
            self.b[self.rows.corr_hi + p] = self.prm.corridor_m;
            self.b[self.rows.corr_lo + p] = self.prm.corridor_m;
        }
    }

    pub fn decode(&self, x: &[f64], out: &mut Iterate) {
        let np = self.prm.np;
        for (j, e) in out.xt.iter_mut().enumerate() {
            *e = Vector3::new(x[3 * j], x[3 * j + 1], x[3 * j + 2]);
        }
        for (i, u) in out.ut.iter_mut().enumerate() {
            *u = Vector2::new(x[3 * np + 2 * i], x[3 * np + 2 * i + 1]);
        }
        out.m = x[3 * np + 2 * self.prm.nc];
    }

    fn dynamics_dual_max(&self, z: &[f64]) -> f64 {
        z[..self.n_eq].iter().fold(0.0, |a, v| a.max(v.abs()))
    }
}

impl QpData for SingleShootingQp {
    fn p_nz(&self) -> &Vec<f64> {
        &self.p_nz
    }
    fn q(&self) -> &Vec<f64> {
        &self.q
    }
    fn a_nz(&self) -> &Vec<f64> {
        &self.a_nz
    }
    fn b(&self) -> &Vec<f64> {
        &self.b
    }
    fn p_csc(&self) -> CscMatrix<f64> {
        self.p_pat.to_csc(&self.p_nz)
    }
    fn a_csc(&self) -> CscMatrix<f64> {
        self.a_pat.to_csc(&self.a_nz)
    }
    fn cones(&self) -> Vec<SupportedConeT<f64>> {
        vec![SupportedConeT::NonnegativeConeT(self.rows.count)]
    }
}

impl QpData for MultipleShootingQp {
    fn p_nz(&self) -> &Vec<f64> {
        &self.p_nz
    }
    fn q(&self) -> &Vec<f64> {
        &self.q
    }
    fn a_nz(&self) -> &Vec<f64> {
        &self.a_nz
    }
    fn b(&self) -> &Vec<f64> {
        &self.b
    }
    fn p_csc(&self) -> CscMatrix<f64> {
        self.p_pat.to_csc(&self.p_nz)
    }
    fn a_csc(&self) -> CscMatrix<f64> {
        self.a_pat.to_csc(&self.a_nz)
    }
    fn cones(&self) -> Vec<SupportedConeT<f64>> {
        vec![
            SupportedConeT::ZeroConeT(self.n_eq),
            SupportedConeT::NonnegativeConeT(self.rows.count),
        ]
    }
}

/// The QP layout in use.
#[derive(Debug, Clone)]
pub(crate) enum ShootingQp {
    Single(SingleShootingQp),
    Multiple(MultipleShootingQp),
}

impl ShootingQp {
    pub fn assemble(&mut self, prob: &Problem, lin: &Lin, it: &Iterate) {
        match self {
            Self::Single(s) => s.assemble(prob, lin, it),
            Self::Multiple(m) => m.assemble(prob, lin, it),
        }
    }

    pub fn data(&self) -> &dyn QpData {
        match self {
            Self::Single(s) => s,
            Self::Multiple(m) => m,
        }
    }

    /// Only the condensed Hessian depends on the linearisation point.
    pub fn p_changes(&self) -> bool {
        matches!(self, Self::Single(_))
    }

    pub fn states_are_variables(&self) -> bool {
        matches!(self, Self::Multiple(_))
    }

    pub fn decode(&self, x: &[f64], prob: &Problem, out: &mut Iterate) {
        match self {
            Self::Single(s) => s.decode(x, prob, out),
            Self::Multiple(m) => m.decode(x, out),
        }
    }

    /// ‖λ‖∞ of the rows that are nonlinear in the true problem (the corridor in single
    /// shooting, the dynamics in multiple shooting): the ℓ1 merit's penalty must exceed it.
    pub fn nonlinear_dual_max(&self, z: &[f64]) -> f64 {
        match self {
            Self::Single(s) => s.corridor_dual_max(z),
            Self::Multiple(m) => m.dynamics_dual_max(z),
        }
    }

    /// Dense (P, q, A, b, n_eq) for tests.
    #[cfg(test)]
    pub fn dense(&self) -> (DMatrix<f64>, Vec<f64>, DMatrix<f64>, Vec<f64>, usize) {
        let (pu, q, a, b, n_eq) = match self {
            Self::Single(s) => (
                s.p_pat.to_dense(&s.p_nz),
                s.q.clone(),
                s.a_pat.to_dense(&s.a_nz),
                s.b.clone(),
                0,
            ),
            Self::Multiple(m) => (
                m.p_pat.to_dense(&m.p_nz),
                m.q.clone(),
                m.a_pat.to_dense(&m.a_nz),
                m.b.clone(),
                m.n_eq,
            ),
        };
        let p = &pu + pu.transpose() - DMatrix::from_diagonal(&pu.diagonal());
        (p, q, a, b, n_eq)
    }
}
