//! Sparse form of the same MPC QP: predicted error states x̃(1..Np), input deviations
//! Ũ(0..Nc−1) and the slack M are variables; the linearised dynamics are equality rows.
//!
//! It has the same optimum as the condensed form (ΔŨ(i) = Ũ(i) − Ũ(i−1), Ũ held after Nc)
//! but a banded KKT system whose factorisation grows linearly with Np instead of with
//! Nc²·Np, and a constant Hessian (only q, A and b change per cycle).

use clarabel::algebra::CscMatrix;
use clarabel::solver::SupportedConeT;
use nalgebra::{Vector2, Vector3};

use super::predict::Prediction;
use super::qp::{IneqRows, Pattern, Plan, QpParams, StepData, absolute};
use crate::model::WheelSpeeds;

#[derive(Debug, Clone, Copy)]
pub(crate) enum SparseSrc {
    Const(f64),
    /// −A_k(c, 2) (heading column of the error dynamics).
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
    /// sign · normal_p[comp] of corridor point p.
    Normal {
        p: usize,
        comp: usize,
        sign: f64,
    },
}

#[derive(Debug, Clone)]
pub(crate) struct SparseQp {
    prm: QpParams,
    steps: Vec<usize>,
    rows: IneqRows,
    p_pat: Pattern<()>,
    pub p_nz: Vec<f64>,
    pub q: Vec<f64>,
    a_pat: Pattern<SparseSrc>,
    pub a_nz: Vec<f64>,
    pub b: Vec<f64>,
    normals: Vec<Vector2<f64>>,
    n_eq: usize,
}

impl SparseQp {
    #[inline]
    fn xcol(j: usize, c: usize) -> usize {
        3 * (j - 1) + c
    }

    #[inline]
    fn ucol(&self, i: usize, w: usize) -> usize {
        3 * self.prm.np + 2 * i + w
    }

    #[inline]
    fn mcol(&self) -> usize {
        3 * self.prm.np + 2 * self.prm.nc
    }

    pub fn new(prm: QpParams, steps: &[usize]) -> Self {
        let (np, nc) = (prm.np, prm.nc);
        let n = 3 * np + 2 * nc + 1;
        let n_eq = 3 * np;
        let rows = IneqRows::new(nc, steps.len(), n_eq);
        let mut s = Self {
            prm,
            steps: steps.to_vec(),
            rows,
            p_pat: Pattern::from_triplets(0, 0, Vec::new()),
            p_nz: Vec::new(),
            q: vec![0.0; n],
            a_pat: Pattern::from_triplets(0, 0, Vec::new()),
            a_nz: Vec::new(),
            b: vec![0.0; n_eq + rows.count],
            normals: vec![Vector2::zeros(); steps.len()],
            n_eq,
        };
        let ucol = |i: usize, w: usize| 3 * np + 2 * i + w;
        let mcol = 3 * np + 2 * nc;
        // P (upper triangle, constant): 2Q on every x̃(j), the tridiagonal 2R·DᵀD on each
        // wheel's Ũ sequence, 2ρ on M.
        let mut pt = Vec::new();
        let mut pv = Vec::new();
        for j in 1..=np {
            for c in 0..3 {
                pt.push((Self::xcol(j, c), Self::xcol(j, c), pv.len()));
                pv.push(2.0 * prm.q[c]);
            }
        }
        for i in 0..nc {
            for w in 0..2 {
                let d = if i + 1 < nc { 4.0 } else { 2.0 };
                pt.push((ucol(i, w), ucol(i, w), pv.len()));
                pv.push(d * prm.r);
                if i + 1 < nc {
                    pt.push((ucol(i, w), ucol(i + 1, w), pv.len()));
                    pv.push(-2.0 * prm.r);
                }
            }
        }
        pt.push((mcol, mcol, pv.len()));
        pv.push(2.0 * prm.rho);
        let p_pat = Pattern::from_triplets(n, n, pt);
        s.p_nz = p_pat.src.iter().map(|&k| pv[k]).collect();
        s.p_pat = Pattern {
            m: n,
            n,
            colptr: p_pat.colptr,
            rowval: p_pat.rowval,
            src: vec![(); p_pat.src.len()],
        };

        let mut at = Vec::new();
        for k in 0..np {
            let ui = k.min(nc - 1);
            for c in 0..3 {
                let row = 3 * k + c;
                at.push((row, Self::xcol(k + 1, c), SparseSrc::Const(1.0)));
                if k >= 1 {
                    at.push((row, Self::xcol(k, c), SparseSrc::Const(-1.0)));
                    if c < 2 {
                        at.push((row, Self::xcol(k, 2), SparseSrc::NegA { k, c }));
                    }
                }
                for w in 0..2 {
                    at.push((row, ucol(ui, w), SparseSrc::NegB { k, c, w }));
                }
            }
        }
        for i in 0..nc {
            for w in 0..2 {
                let r = 2 * i + w;
                at.push((rows.rate_hi + r, ucol(i, w), SparseSrc::Const(1.0)));
                at.push((rows.rate_lo + r, ucol(i, w), SparseSrc::Const(-1.0)));
                if i >= 1 {
                    at.push((rows.rate_hi + r, ucol(i - 1, w), SparseSrc::Const(-1.0)));
                    at.push((rows.rate_lo + r, ucol(i - 1, w), SparseSrc::Const(1.0)));
                }
                at.push((rows.abs_hi + r, ucol(i, w), SparseSrc::Const(1.0)));
                at.push((rows.abs_lo + r, ucol(i, w), SparseSrc::Const(-1.0)));
            }
        }
        at.push((rows.m_hi, mcol, SparseSrc::Const(1.0)));
        at.push((rows.m_lo, mcol, SparseSrc::Const(-1.0)));
        for (p, &j) in steps.iter().enumerate() {
            for (sign, row) in [(1.0, rows.corr_hi + p), (-1.0, rows.corr_lo + p)] {
                for comp in 0..2 {
                    at.push((
                        row,
                        Self::xcol(j, comp),
                        SparseSrc::Normal { p, comp, sign },
                    ));
                }
                at.push((row, mcol, SparseSrc::Const(-1.0)));
            }
        }
        s.a_pat = Pattern::from_triplets(n_eq + rows.count, n, at);
        s.a_nz = vec![0.0; s.a_pat.nnz()];
        s
    }

    pub fn cones(&self) -> Vec<SupportedConeT<f64>> {
        vec![
            SupportedConeT::ZeroConeT(self.n_eq),
            SupportedConeT::NonnegativeConeT(self.rows.count),
        ]
    }

    pub fn p_csc(&self) -> CscMatrix<f64> {
        self.p_pat.to_csc(&self.p_nz)
    }

    pub fn a_csc(&self) -> CscMatrix<f64> {
        self.a_pat.to_csc(&self.a_nz)
    }

    /// Builds q, A, b for this cycle (P is constant). `pred` must hold A_k, B_k, c_k.
    pub fn assemble(&mut self, pred: &Prediction, d: &StepData) {
        let QpParams { np, nc, r, .. } = self.prm;
        for (p, &j) in self.steps.iter().enumerate() {
            self.normals[p] = d.normal(j);
        }
        for (v, s) in self.a_nz.iter_mut().zip(&self.a_pat.src) {
            *v = match *s {
                SparseSrc::Const(c) => c,
                SparseSrc::NegA { k, c } => -pred.a(k)[(c, 2)],
                SparseSrc::NegB { k, c, w } => -pred.b(k)[(c, w)],
                SparseSrc::Normal { p, comp, sign } => sign * self.normals[p][comp],
            };
        }
        self.q.iter_mut().for_each(|v| *v = 0.0);
        for w in 0..2 {
            let c = self.ucol(0, w);
            self.q[c] = -2.0 * r * d.u_err_prev[w];
        }
        let mc = self.mcol();
        self.q[mc] = self.prm.slack_linear;
        let b0: Vector3<f64> = pred.a(0) * d.x_err + pred.residual(0);
        for c in 0..3 {
            self.b[c] = b0[c];
        }
        for k in 1..np {
            let rk = pred.residual(k);
            for c in 0..3 {
                self.b[3 * k + c] = rk[c];
            }
        }
        let lim = self.prm.limits;
        let rows = self.rows;
        for i in 0..nc {
            let dur = d.du_ref(i);
            let ur = d.u_ref(i);
            for w in 0..2 {
                let c = 2 * i + w;
                let first = if i == 0 { d.u_err_prev[w] } else { 0.0 };
                self.b[rows.rate_hi + c] = lim.du_max_rad_s - dur[w] + first;
                self.b[rows.rate_lo + c] = lim.du_max_rad_s + dur[w] - first;
                self.b[rows.abs_hi + c] = lim.u_max_rad_s - ur[w];
                self.b[rows.abs_lo + c] = -lim.u_min_rad_s + ur[w];
            }
        }
        self.b[rows.m_hi] = self.prm.slack_max_m;
        self.b[rows.m_lo] = 0.0;
        for p in 0..self.steps.len() {
            self.b[rows.corr_hi + p] = self.prm.corridor_m;
            self.b[rows.corr_lo + p] = self.prm.corridor_m;
        }
    }

    pub fn decode(&self, d: &StepData, x: &[f64], plan: &mut Plan) {
        let QpParams { np, nc, .. } = self.prm;
        for i in 0..nc {
            let u = d.u_ref(i) + Vector2::new(x[self.ucol(i, 0)], x[self.ucol(i, 1)]);
            plan.inputs[i] = WheelSpeeds::new(u[0], u[1]);
        }
        for j in 1..=np {
            let c = Self::xcol(j, 0);
            let e = Vector3::new(x[c], x[c + 1], x[c + 2]);
            plan.predicted[j - 1] = absolute(d.window.poses[j], e);
        }
        plan.slack_m = x[self.mcol()];
    }

    #[cfg(test)]
    pub fn dense(
        &self,
    ) -> (
        nalgebra::DMatrix<f64>,
        Vec<f64>,
        nalgebra::DMatrix<f64>,
        Vec<f64>,
        usize,
    ) {
        let pu = self.p_pat.to_dense(&self.p_nz);
        let p = &pu + pu.transpose() - nalgebra::DMatrix::from_diagonal(&pu.diagonal());
        (
            p,
            self.q.clone(),
            self.a_pat.to_dense(&self.a_nz),
            self.b.clone(),
            self.n_eq,
        )
    }
}
