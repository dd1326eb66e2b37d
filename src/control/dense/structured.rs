//! The condensed MPC's constraint matrix applied by its structure instead of stored: rate
//! rows are ±I, absolute rows ±(per-wheel prefix sums), slack rows ±e_M, and only the
//! corridor rows carry data (±c_p on the ΔŨ columns, −1 on M). Products cost O(n + n_corr·n)
//! and the Gram matrix O(n² + n_corr·n²/2) with no index indirection; the hi/lo row pairs
//! collapse into one weight each (corridor pairs into one rank-1 update).

use nalgebra::{DMatrix, DVector};

use super::rows::Constraints;
use crate::control::qp::IneqRows;

/// Row layout of `IneqRows` (offset 0) for `nc` moves of two wheels and `n_corr` corridor
/// points; `corr` holds c_p row-major (point, ΔŨ column), `len[p]` its non-zero prefix.
#[derive(Debug, Clone)]
pub struct CondensedRows {
    nc: usize,
    rows: IneqRows,
    corr: Vec<f64>,
    len: Vec<usize>,
}

impl CondensedRows {
    /// `corr_len[p]`: number of leading ΔŨ columns corridor point p depends on.
    pub(crate) fn new(nc: usize, rows: IneqRows, corr_len: &[usize]) -> Self {
        let nu = 2 * nc;
        Self {
            nc,
            rows,
            corr: vec![0.0; corr_len.len() * nu],
            len: corr_len.iter().map(|&l| l.min(nu)).collect(),
        }
    }

    /// Corridor coefficients, row-major (point, ΔŨ column), as `CondensedQp` keeps them.
    pub fn set_corridor(&mut self, corr: &[f64]) {
        self.corr.copy_from_slice(corr);
    }

    fn nu(&self) -> usize {
        2 * self.nc
    }
}

impl Constraints for CondensedRows {
    fn nrows(&self) -> usize {
        self.rows.count
    }

    fn ncols(&self) -> usize {
        self.nu() + 1
    }

    fn mul(&self, x: &DVector<f64>, out: &mut DVector<f64>) {
        let (nu, r) = (self.nu(), self.rows);
        let (x, o) = (x.as_slice(), out.as_mut_slice());
        let mut acc = [0.0f64; 2];
        for c in 0..nu {
            o[r.rate_hi + c] = x[c];
            o[r.rate_lo + c] = -x[c];
            acc[c % 2] += x[c];
            o[r.abs_hi + c] = acc[c % 2];
            o[r.abs_lo + c] = -acc[c % 2];
        }
        let m = x[nu];
        o[r.m_hi] = m;
        o[r.m_lo] = -m;
        for (p, &l) in self.len.iter().enumerate() {
            let cp = &self.corr[p * nu..p * nu + l];
            let d: f64 = cp.iter().zip(&x[..l]).map(|(a, b)| a * b).sum();
            o[r.corr_hi + p] = d - m;
            o[r.corr_lo + p] = -d - m;
        }
    }

    fn tr_mul(&self, y: &DVector<f64>, out: &mut DVector<f64>) {
        let (nu, r) = (self.nu(), self.rows);
        let (y, o) = (y.as_slice(), out.as_mut_slice());
        let mut acc = [0.0f64; 2];
        for c in (0..nu).rev() {
            acc[c % 2] += y[r.abs_hi + c] - y[r.abs_lo + c];
            o[c] = y[r.rate_hi + c] - y[r.rate_lo + c] + acc[c % 2];
        }
        let mut m = y[r.m_hi] - y[r.m_lo];
        for (p, &l) in self.len.iter().enumerate() {
            let (hi, lo) = (y[r.corr_hi + p], y[r.corr_lo + p]);
            let t = hi - lo;
            for (oc, a) in o[..l].iter_mut().zip(&self.corr[p * nu..p * nu + l]) {
                *oc += a * t;
            }
            m -= hi + lo;
        }
        o[nu] = m;
    }

    fn add_gram_lower(&self, w: &DVector<f64>, k: &mut DMatrix<f64>) {
        let (nu, r) = (self.nu(), self.rows);
        let n = nu + 1;
        let w = w.as_slice();
        let ks = k.as_mut_slice();
        // absolute rows: (LᵀDL)[(i',w),(i,w)] = Σ_{k ≥ max(i,i')} d_k,w, same wheel only;
        // row rr of the lower triangle gets its suffix sum in every same-wheel column ≤ rr
        let mut suffix = [0.0f64; 2];
        for rr in (0..nu).rev() {
            suffix[rr % 2] += w[r.abs_hi + rr] + w[r.abs_lo + rr];
            let s = suffix[rr % 2];
            for c in (rr % 2..=rr).step_by(2) {
                ks[c * n + rr] += s;
            }
            ks[rr * n + rr] += w[r.rate_hi + rr] + w[r.rate_lo + rr];
        }
        ks[nu * n + nu] += w[r.m_hi] + w[r.m_lo];
        for (p, &l) in self.len.iter().enumerate() {
            let (hi, lo) = (w[r.corr_hi + p], w[r.corr_lo + p]);
            let (wp, cross) = (hi + lo, lo - hi);
            let cp = &self.corr[p * nu..p * nu + l];
            for c in 0..l {
                let col = &mut ks[c * n..(c + 1) * n];
                let f = wp * cp[c];
                for (kr, a) in col[c..l].iter_mut().zip(&cp[c..]) {
                    *kr += f * a;
                }
                col[nu] += cross * cp[c];
            }
            ks[nu * n + nu] += wp;
        }
    }

    fn max_abs(&self) -> f64 {
        self.corr.iter().fold(1.0, |m, v| m.max(v.abs()))
    }

    fn is_finite(&self) -> bool {
        self.corr.iter().all(|v| v.is_finite())
    }

    fn to_dense(&self) -> DMatrix<f64> {
        let (m, n) = (self.nrows(), self.ncols());
        let mut d = DMatrix::zeros(m, n);
        let mut e = DVector::zeros(n);
        let mut col = DVector::zeros(m);
        for c in 0..n {
            e.fill(0.0);
            e[c] = 1.0;
            self.mul(&e, &mut col);
            d.set_column(c, &col);
        }
        d
    }
}
