//! The condensed QP on the dense interior-point solver: copies the CSC buffers of
//! [`CondensedQp`] into the solver's layout (fixed maps built once) and keeps the shifted
//! previous solution for the warm start.

use nalgebra::DVector;
use serde::{Deserialize, Serialize};

use super::ipm::{DenseIpm, DenseQp, IpmInfo, IpmSettings, IpmStatus, Start};
use super::rows::Constraints;
use super::structured::CondensedRows;
use crate::control::qp::{CondensedQp, IneqRows};

/// Starting point of each dense solve. Measured in closed loop on Case 1 (mean dense
/// iterations per step, floor 1e-2): cold 10.1 / 14.2, primal 10.1 / 10.1, primal–dual
/// 6.5 / 6.1 at (10,5) T = 1 s / (20,10) T = 0.1 s — the shifted multipliers are what
/// make the warm start work; a primal guess alone barely helps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WarmStart {
    /// Mehrotra's heuristic from scratch every cycle.
    Cold,
    /// The previous ΔŨ shifted by one move (last move 0, same M); slacks b − Az and duals
    /// lifted to the floor.
    Primal,
    /// As `Primal`, with the previous multipliers shifted the same way (rate and absolute
    /// rows by one move, slack and corridor rows kept), lifted to the floor.
    PrimalDual,
}

#[derive(Debug, Clone)]
pub(crate) struct FastPath {
    qp: DenseQp<CondensedRows>,
    ipm: DenseIpm,
    /// Dense (row, col) of each stored entry of P's upper triangle (CSC order).
    p_pos: Vec<(usize, usize)>,
    rows: IneqRows,
    nc: usize,
    mode: WarmStart,
    warm_z: DVector<f64>,
    warm_l: DVector<f64>,
    warm_valid: bool,
}

impl FastPath {
    /// Fails when the structured constraint operator does not reproduce the condensed QP's
    /// A (a layout change in `qp.rs` not carried over to `structured.rs`).
    pub fn new(cqp: &CondensedQp, settings: IpmSettings, mode: WarmStart) -> Result<Self, String> {
        let (p_pat, a_pat, rows, nc) = cqp.layout();
        let n = p_pat.n;
        let mut p_pos = Vec::with_capacity(p_pat.nnz());
        for c in 0..p_pat.n {
            for k in p_pat.colptr[c]..p_pat.colptr[c + 1] {
                p_pos.push((p_pat.rowval[k], c));
            }
        }
        let (steps, _) = cqp.corridor();
        let lens: Vec<usize> = steps.iter().map(|&j| 2 * j.min(nc)).collect();
        let a = CondensedRows::new(nc, rows, &lens);
        let m = a.nrows();
        if m != a_pat.m || a.ncols() != a_pat.n {
            return Err(format!(
                "structured A is {m}×{}, the condensed QP's {}×{}",
                a.ncols(),
                a_pat.m,
                a_pat.n
            ));
        }
        let s = Self {
            qp: DenseQp::new(a),
            ipm: DenseIpm::new(n, m, settings),
            p_pos,
            rows,
            nc,
            mode,
            warm_z: DVector::zeros(n),
            warm_l: DVector::zeros(m),
            warm_valid: false,
        };
        let err = s.structure_error(cqp);
        if err > 0.0 {
            return Err(format!(
                "structured A differs from the condensed QP's by {err:e}"
            ));
        }
        Ok(s)
    }

    /// max |A_structured − A_condensed| after loading `cqp`'s corridor coefficients.
    pub fn structure_error(&self, cqp: &CondensedQp) -> f64 {
        let (_, a_pat, _, _) = cqp.layout();
        let (_, _, a_nz, _) = cqp.buffers();
        let mut a = self.qp.a.clone();
        a.set_corridor(cqp.corridor().1);
        let mut reference = nalgebra::DMatrix::zeros(a_pat.m, a_pat.n);
        for c in 0..a_pat.n {
            for k in a_pat.colptr[c]..a_pat.colptr[c + 1] {
                reference[(a_pat.rowval[k], c)] = a_nz[k];
            }
        }
        (a.to_dense() - reference).amax()
    }

    /// Forgets the warm start (after a reset or a cycle the fast path did not solve).
    pub fn invalidate_warm(&mut self) {
        self.warm_valid = false;
    }

    /// The solution of the last `Optimal` solve.
    pub fn z(&self) -> &[f64] {
        self.ipm.z().as_slice()
    }

    #[cfg(test)]
    pub fn ipm(&self) -> &DenseIpm {
        &self.ipm
    }

    #[cfg(test)]
    pub fn qp(&self) -> &DenseQp<CondensedRows> {
        &self.qp
    }

    #[cfg(test)]
    pub fn set_settings(&mut self, s: IpmSettings) {
        self.ipm.set_settings(s);
    }

    /// Loads the assembled condensed QP and solves it.
    pub fn solve(&mut self, cqp: &CondensedQp) -> IpmInfo {
        let (p_nz, q, _, b) = cqp.buffers();
        for (&(r, c), &v) in self.p_pos.iter().zip(p_nz) {
            self.qp.p[(r, c)] = v;
            self.qp.p[(c, r)] = v;
        }
        self.qp.q.as_mut_slice().copy_from_slice(q);
        self.qp.a.set_corridor(cqp.corridor().1);
        self.qp.b.as_mut_slice().copy_from_slice(b);
        let start = match (self.mode, self.warm_valid) {
            (WarmStart::Cold, _) | (_, false) => Start::Cold,
            (WarmStart::Primal, true) => Start::Warm {
                z: &self.warm_z,
                lambda: None,
            },
            (WarmStart::PrimalDual, true) => Start::Warm {
                z: &self.warm_z,
                lambda: Some(&self.warm_l),
            },
        };
        let info = self.ipm.solve(&self.qp, start);
        if info.status == IpmStatus::Optimal {
            self.store_shifted();
        } else {
            self.warm_valid = false;
        }
        info
    }

    /// Next cycle's guess: every per-move block moved one move earlier, the last move
    /// repeated (duals) or zero (ΔŨ); slack and corridor entries kept.
    fn store_shifted(&mut self) {
        let nu = 2 * self.nc;
        let z = self.ipm.z();
        for i in 0..nu {
            self.warm_z[i] = if i + 2 < nu { z[i + 2] } else { 0.0 };
        }
        self.warm_z[nu] = z[nu];
        let l = self.ipm.lambda();
        self.warm_l.copy_from(l);
        let r = self.rows;
        for start in [r.rate_hi, r.rate_lo, r.abs_hi, r.abs_lo] {
            for i in 0..nu {
                self.warm_l[start + i] = l[start + (i + 2).min(nu - 2 + i % 2)];
            }
        }
        self.warm_valid = true;
    }
}
