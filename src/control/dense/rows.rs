//! Row-compressed constraint matrix with a fixed pattern, and the two dense kernels the
//! interior-point method needs on it (in-place lower Cholesky and its triangular solves).
//!
//! The condensed QP's A is mostly ±1 bound rows (rate, absolute, slack) with a few dense
//! corridor rows, so the Gram update Σ wᵢ aᵢaᵢᵀ over the stored entries costs Σ nnzᵢ²
//! instead of m·n² (at (20,10): ~4·10³ against ~4·10⁴ flops an iteration).

use nalgebra::{DMatrix, DVector};

/// m × n matrix stored by rows; the pattern is fixed at construction, values change.
#[derive(Debug, Clone, PartialEq)]
pub struct RowMatrix {
    m: usize,
    n: usize,
    rowptr: Vec<usize>,
    col: Vec<usize>,
    /// Values in row order (`rowptr[i]..rowptr[i + 1]` is row i, columns ascending).
    pub val: Vec<f64>,
}

impl RowMatrix {
    /// Builds the pattern from distinct (row, col) entries (row < m, col < n) in any order;
    /// values start at 0.
    /// Returns the matrix and, for each input entry, its index in `val`.
    pub fn from_entries(m: usize, n: usize, entries: &[(usize, usize)]) -> (Self, Vec<usize>) {
        let mut order: Vec<usize> = (0..entries.len()).collect();
        order.sort_by_key(|&k| entries[k]);
        let mut rowptr = vec![0usize; m + 1];
        for &(r, _) in entries {
            rowptr[r + 1] += 1;
        }
        for r in 0..m {
            rowptr[r + 1] += rowptr[r];
        }
        let mut slot = vec![0usize; entries.len()];
        let col: Vec<usize> = order
            .iter()
            .enumerate()
            .map(|(pos, &k)| {
                slot[k] = pos;
                entries[k].1
            })
            .collect();
        let nnz = entries.len();
        (
            Self {
                m,
                n,
                rowptr,
                col,
                val: vec![0.0; nnz],
            },
            slot,
        )
    }

    /// Every entry of `a` stored (a dense pattern), for general problems and tests.
    pub fn from_dense(a: &DMatrix<f64>) -> Self {
        let (m, n) = a.shape();
        let entries: Vec<(usize, usize)> =
            (0..m).flat_map(|r| (0..n).map(move |c| (r, c))).collect();
        let (mut s, slot) = Self::from_entries(m, n, &entries);
        for (k, &(r, c)) in entries.iter().enumerate() {
            s.val[slot[k]] = a[(r, c)];
        }
        s
    }

    pub fn nrows(&self) -> usize {
        self.m
    }

    pub fn ncols(&self) -> usize {
        self.n
    }

    pub fn nnz(&self) -> usize {
        self.val.len()
    }

    /// out = A x.
    pub fn mul(&self, x: &DVector<f64>, out: &mut DVector<f64>) {
        for r in 0..self.m {
            let mut acc = 0.0;
            for k in self.rowptr[r]..self.rowptr[r + 1] {
                acc += self.val[k] * x[self.col[k]];
            }
            out[r] = acc;
        }
    }

    /// out = Aᵀ y.
    pub fn tr_mul(&self, y: &DVector<f64>, out: &mut DVector<f64>) {
        out.fill(0.0);
        for r in 0..self.m {
            let yr = y[r];
            if yr == 0.0 {
                continue;
            }
            for k in self.rowptr[r]..self.rowptr[r + 1] {
                out[self.col[k]] += self.val[k] * yr;
            }
        }
    }

    /// Adds Σ w_r a_r a_rᵀ to the lower triangle of `k` (n × n).
    pub fn add_gram_lower(&self, w: &DVector<f64>, k: &mut DMatrix<f64>) {
        let n = self.n;
        let ks = k.as_mut_slice();
        for r in 0..self.m {
            let (lo, hi) = (self.rowptr[r], self.rowptr[r + 1]);
            let wr = w[r];
            for a in lo..hi {
                // columns ascending: entry (col[b], col[a]) with b ≥ a is in the lower part
                let ca = self.col[a];
                let wa = wr * self.val[a];
                let base = ca * n;
                for b in a..hi {
                    ks[base + self.col[b]] += wa * self.val[b];
                }
            }
        }
    }

    /// max |entry|.
    pub fn max_abs(&self) -> f64 {
        self.val.iter().fold(0.0, |m, v| m.max(v.abs()))
    }

    /// Dense copy.
    pub fn to_dense(&self) -> DMatrix<f64> {
        let mut d = DMatrix::zeros(self.m, self.n);
        for r in 0..self.m {
            for k in self.rowptr[r]..self.rowptr[r + 1] {
                d[(r, self.col[k])] = self.val[k];
            }
        }
        d
    }
}

/// In-place Cholesky K = L Lᵀ of the lower triangle of `k` (the upper part is ignored and
/// left as is). Err(j) when pivot j is not positive and finite.
pub fn cholesky_in_place(k: &mut DMatrix<f64>) -> Result<(), usize> {
    let n = k.nrows();
    let s = k.as_mut_slice();
    for j in 0..n {
        let d = s[j * n + j];
        if !(d > 0.0 && d.is_finite()) {
            return Err(j);
        }
        let l = d.sqrt();
        s[j * n + j] = l;
        let inv = 1.0 / l;
        for i in (j + 1)..n {
            s[j * n + i] *= inv;
        }
        // right-looking update of the trailing lower triangle, one column at a time
        for c in (j + 1)..n {
            let lcj = s[j * n + c];
            if lcj == 0.0 {
                continue;
            }
            for i in c..n {
                s[c * n + i] -= s[j * n + i] * lcj;
            }
        }
    }
    Ok(())
}

/// Solves L Lᵀ x = r in place (r becomes x) with the factor from [`cholesky_in_place`].
pub fn cholesky_solve(l: &DMatrix<f64>, r: &mut DVector<f64>) {
    let n = l.nrows();
    let s = l.as_slice();
    for j in 0..n {
        let y = r[j] / s[j * n + j];
        r[j] = y;
        for i in (j + 1)..n {
            r[i] -= s[j * n + i] * y;
        }
    }
    for j in (0..n).rev() {
        let mut acc = r[j];
        for i in (j + 1)..n {
            acc -= s[j * n + i] * r[i];
        }
        r[j] = acc / s[j * n + j];
    }
}
