//! The constraint-operator interface of the interior-point method, the row-compressed
//! matrix with a fixed pattern that implements it for general problems, and the two dense
//! kernels the method needs (in-place lower Cholesky and its triangular solves).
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
        let xs = x.as_slice();
        for (o, w) in out.as_mut_slice().iter_mut().zip(self.rowptr.windows(2)) {
            let (v, c) = (&self.val[w[0]..w[1]], &self.col[w[0]..w[1]]);
            *o = v.iter().zip(c).map(|(a, &j)| a * xs[j]).sum();
        }
    }

    /// out = Aᵀ y.
    pub fn tr_mul(&self, y: &DVector<f64>, out: &mut DVector<f64>) {
        out.fill(0.0);
        let os = out.as_mut_slice();
        for (&yr, w) in y.as_slice().iter().zip(self.rowptr.windows(2)) {
            let (v, c) = (&self.val[w[0]..w[1]], &self.col[w[0]..w[1]]);
            for (a, &j) in v.iter().zip(c) {
                os[j] += a * yr;
            }
        }
    }

    /// Adds Σ w_r a_r a_rᵀ to the lower triangle of `k` (n × n).
    pub fn add_gram_lower(&self, w: &DVector<f64>, k: &mut DMatrix<f64>) {
        let n = self.n;
        let ks = k.as_mut_slice();
        for (&wr, win) in w.as_slice().iter().zip(self.rowptr.windows(2)) {
            let (v, c) = (&self.val[win[0]..win[1]], &self.col[win[0]..win[1]]);
            for a in 0..v.len() {
                // columns ascending: entry (col[b], col[a]) with b ≥ a is in the lower part
                let wa = wr * v[a];
                let col = &mut ks[c[a] * n..(c[a] + 1) * n];
                for (vb, &cb) in v[a..].iter().zip(&c[a..]) {
                    col[cb] += wa * vb;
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

/// The constraint matrix A as the solver uses it: products and the weighted Gram update.
pub trait Constraints {
    fn nrows(&self) -> usize;
    fn ncols(&self) -> usize;
    /// out = A x.
    fn mul(&self, x: &DVector<f64>, out: &mut DVector<f64>);
    /// out = Aᵀ y.
    fn tr_mul(&self, y: &DVector<f64>, out: &mut DVector<f64>);
    /// Adds Σ w_r a_r a_rᵀ to the lower triangle of `k`.
    fn add_gram_lower(&self, w: &DVector<f64>, k: &mut DMatrix<f64>);
    /// max |entry| (at least 1 for structural ±1 rows).
    fn max_abs(&self) -> f64;
    fn is_finite(&self) -> bool;
    fn to_dense(&self) -> DMatrix<f64>;
}

impl Constraints for RowMatrix {
    fn nrows(&self) -> usize {
        RowMatrix::nrows(self)
    }
    fn ncols(&self) -> usize {
        RowMatrix::ncols(self)
    }
    fn mul(&self, x: &DVector<f64>, out: &mut DVector<f64>) {
        RowMatrix::mul(self, x, out)
    }
    fn tr_mul(&self, y: &DVector<f64>, out: &mut DVector<f64>) {
        RowMatrix::tr_mul(self, y, out)
    }
    fn add_gram_lower(&self, w: &DVector<f64>, k: &mut DMatrix<f64>) {
        RowMatrix::add_gram_lower(self, w, k)
    }
    fn max_abs(&self) -> f64 {
        RowMatrix::max_abs(self)
    }
    fn is_finite(&self) -> bool {
        self.val.iter().all(|v| v.is_finite())
    }
    fn to_dense(&self) -> DMatrix<f64> {
        RowMatrix::to_dense(self)
    }
}

/// In-place Cholesky K = L Lᵀ of the lower triangle of `k` (the upper part is ignored and
/// left as is). Err(j) when pivot j is not positive and finite.
pub fn cholesky_in_place(k: &mut DMatrix<f64>) -> Result<(), usize> {
    let n = k.nrows();
    let s = k.as_mut_slice();
    for j in 0..n {
        let (head, tail) = s.split_at_mut((j + 1) * n);
        let col_j = &mut head[j * n..];
        let d = col_j[j];
        if !(d > 0.0 && d.is_finite()) {
            return Err(j);
        }
        let l = d.sqrt();
        col_j[j] = l;
        let inv = 1.0 / l;
        col_j[j + 1..].iter_mut().for_each(|v| *v *= inv);
        // right-looking update of the trailing lower triangle, one column at a time
        for (c, col_c) in ((j + 1)..n).zip(tail.chunks_exact_mut(n)) {
            let lcj = col_j[c];
            if lcj == 0.0 {
                continue;
            }
            for (a, b) in col_c[c..].iter_mut().zip(&col_j[c..]) {
                *a -= b * lcj;
            }
        }
    }
    Ok(())
}

/// Solves L Lᵀ x = r in place (r becomes x) with the factor from [`cholesky_in_place`].
pub fn cholesky_solve(l: &DMatrix<f64>, r: &mut DVector<f64>) {
    let n = l.nrows();
    let s = l.as_slice();
    let r = r.as_mut_slice();
    for (j, col) in s.chunks_exact(n).enumerate() {
        let y = r[j] / col[j];
        r[j] = y;
        for (ri, li) in r[j + 1..].iter_mut().zip(&col[j + 1..]) {
            *ri -= li * y;
        }
    }
    for (j, col) in s.chunks_exact(n).enumerate().rev() {
        let dot: f64 = r[j + 1..]
            .iter()
            .zip(&col[j + 1..])
            .map(|(a, b)| a * b)
            .sum();
        r[j] = (r[j] - dot) / col[j];
    }
}
