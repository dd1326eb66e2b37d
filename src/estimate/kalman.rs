//! Generic linear Kalman filter on fixed-size nalgebra matrices (paper Eq. 14–18): predict, gain,
//! Joseph-form update with symmetrisation, innovation covariance and NIS. No heap allocation.

use super::EstimateError;
use nalgebra::{ArrayStorage, Cholesky, SMatrix, SVector};

/// State estimate x̂ and covariance P of an N-state linear(ised) system.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearKf<const N: usize> {
    x: SVector<f64, N>,
    p: SMatrix<f64, N, N>,
}

/// Innovation of one measurement against the prior: ε, S = H P⁻ Hᵀ + R, K = P⁻ Hᵀ S⁻¹ (Eq. 16)
/// and NIS = εᵀ S⁻¹ ε.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Innovation<const N: usize, const M: usize> {
    pub residual: SVector<f64, M>,
    pub s: SMatrix<f64, M, M>,
    pub gain: SMatrix<f64, N, M>,
    pub nis: f64,
}

/// What an update leaves for noise adaptation: the post-fit residual e = z − H x̂⁺ = (I − H K) ε
/// and H P⁺ Hᵀ (the two terms of the residual-form Sage–Husa estimator, Eq. 20).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Posterior<const M: usize> {
    pub nis: f64,
    pub post_fit_residual: SVector<f64, M>,
    pub hph: SMatrix<f64, M, M>,
}

impl<const N: usize> LinearKf<N> {
    /// Starts from x̂₀, P₀; P₀ must be finite and positive definite (it is symmetrised first).
    pub fn new(x: SVector<f64, N>, p: SMatrix<f64, N, N>) -> Result<Self, EstimateError> {
        if !finite(x.as_slice()) || !finite(p.as_slice()) {
            return Err(EstimateError::NonFinite {
                what: "initial state or covariance",
            });
        }
        let p = symmetrise(&p);
        if Cholesky::new(p).is_none() {
            return Err(EstimateError::NotPositiveDefinite {
                what: "initial covariance",
            });
        }
        Ok(Self { x, p })
    }

    pub fn state(&self) -> &SVector<f64, N> {
        &self.x
    }

    pub fn covariance(&self) -> &SMatrix<f64, N, N> {
        &self.p
    }

    /// Eq. (14–15): x⁻ = F x + G u, P⁻ = F P Fᵀ + Q. On failure the filter is unchanged.
    pub fn predict<const U: usize>(
        &mut self,
        f: &SMatrix<f64, N, N>,
        g: &SMatrix<f64, N, U>,
        u: &SVector<f64, U>,
        q: &SMatrix<f64, N, N>,
    ) -> Result<(), EstimateError> {
        let x = f * self.x + g * u;
        self.predict_with_mean(x, f, q)
    }

    /// EKF form of Eq. (14–15): the mean comes from the nonlinear model, the covariance from its
    /// Jacobian `f_jac`. On failure the filter is unchanged.
    pub fn predict_with_mean(
        &mut self,
        x_pred: SVector<f64, N>,
        f_jac: &SMatrix<f64, N, N>,
        q: &SMatrix<f64, N, N>,
    ) -> Result<(), EstimateError> {
        let p = symmetrise(&(f_jac * self.p * f_jac.transpose() + q));
        self.commit_prediction(x_pred, p)
    }

    /// Eq. (14–15) for a transition F = D + L with D diagonal and L a few off-diagonal entries
    /// (the odometry Jacobian: identity plus the lever arms of heading, current and slip, and the
    /// Gauss–Markov decay of the disturbances). P⁻ = F P Fᵀ + Q in O(N² + N·nnz) instead of the
    /// 2N³ of two dense products, which dominated the 8-state filter. On failure the filter is
    /// unchanged.
    pub fn predict_sparse(
        &mut self,
        x_pred: SVector<f64, N>,
        f: &SparseTransition<N>,
        q: &SMatrix<f64, N, N>,
    ) -> Result<(), EstimateError> {
        // Column operations only, on nalgebra's column-major arrays: with P symmetric,
        // F P = (P Fᵀ)ᵀ, so F P Fᵀ is two right-multiplications with a transpose between.
        let a = transpose(&f.right_mul_transpose(&self.p.data.0));
        let b = f.right_mul_transpose(&a);
        let q = &q.data.0;
        let mut out = b;
        for j in 0..N {
            for i in 0..=j {
                let v = 0.5 * (b[j][i] + b[i][j]) + 0.5 * (q[j][i] + q[i][j]);
                out[j][i] = v;
                out[i][j] = v;
            }
        }
        let p = SMatrix::from_data(ArrayStorage(out));
        self.commit_prediction(x_pred, p)
    }

    /// Takes a predicted mean and covariance if both are finite; otherwise leaves the filter
    /// unchanged.
    fn commit_prediction(
        &mut self,
        x_pred: SVector<f64, N>,
        p: SMatrix<f64, N, N>,
    ) -> Result<(), EstimateError> {
        if !finite(x_pred.as_slice()) || !finite(p.as_slice()) {
            return Err(EstimateError::NonFinite {
                what: "predicted state or covariance",
            });
        }
        self.x = x_pred;
        self.p = p;
        Ok(())
    }

    /// Innovation for a residual computed by the caller (e.g. a wrapped angle difference).
    pub fn innovation<const M: usize>(
        &self,
        residual: SVector<f64, M>,
        h: &SMatrix<f64, M, N>,
        r: &SMatrix<f64, M, M>,
    ) -> Result<Innovation<N, M>, EstimateError> {
        if !finite(residual.as_slice()) || !finite(r.as_slice()) || !finite(h.as_slice()) {
            return Err(EstimateError::NonFinite {
                what: "innovation, measurement matrix or measurement noise",
            });
        }
        let ph_t = self.p * h.transpose();
        let s = symmetrise(&(h * ph_t + r));
        let chol = Cholesky::new(s).ok_or(EstimateError::SingularInnovation { dims: M })?;
        // S and P are symmetric, so Kᵀ = S⁻¹ (P Hᵀ)ᵀ: one Cholesky solve instead of an inverse.
        let gain = chol.solve(&ph_t.transpose()).transpose();
        let nis = residual.dot(&chol.solve(&residual));
        if !nis.is_finite() || !finite(gain.as_slice()) {
            return Err(EstimateError::NonFinite {
                what: "Kalman gain or NIS",
            });
        }
        Ok(Innovation {
            residual,
            s,
            gain,
            nis,
        })
    }

    /// Innovation of a linear measurement z = H x + v: ε = z − H x̂⁻.
    pub fn innovation_of<const M: usize>(
        &self,
        z: &SVector<f64, M>,
        h: &SMatrix<f64, M, N>,
        r: &SMatrix<f64, M, M>,
    ) -> Result<Innovation<N, M>, EstimateError> {
        self.innovation(z - h * self.x, h, r)
    }

    /// Eq. (17–18) without committing: x̂⁺ = x̂⁻ + K ε and the Joseph form
    /// P⁺ = (I − K H) P⁻ (I − K H)ᵀ + K R Kᵀ, symmetrised. Returns the candidate filter.
    pub fn posterior<const M: usize>(
        &self,
        inn: &Innovation<N, M>,
        h: &SMatrix<f64, M, N>,
        r: &SMatrix<f64, M, M>,
    ) -> Result<(Self, Posterior<M>), EstimateError> {
        let k_eps = inn.gain * inn.residual;
        let x = self.x + k_eps;
        let p = joseph(&self.p, &inn.gain, h, r);
        if !finite(x.as_slice()) || !finite(p.as_slice()) {
            return Err(EstimateError::NonFinite {
                what: "posterior state or covariance",
            });
        }
        if (0..N).any(|i| p[(i, i)] <= 0.0) {
            return Err(EstimateError::NotPositiveDefinite {
                what: "posterior covariance",
            });
        }
        let post_fit_residual = inn.residual - h * k_eps;
        let hph = symmetrise(&(h * p * h.transpose()));
        Ok((
            Self { x, p },
            Posterior {
                nis: inn.nis,
                post_fit_residual,
                hph,
            },
        ))
    }

    /// Applies an innovation (Eq. 17–18). On failure the filter is unchanged.
    pub fn apply<const M: usize>(
        &mut self,
        inn: &Innovation<N, M>,
        h: &SMatrix<f64, M, N>,
        r: &SMatrix<f64, M, M>,
    ) -> Result<Posterior<M>, EstimateError> {
        let (next, post) = self.posterior(inn, h, r)?;
        *self = next;
        Ok(post)
    }

    /// Ungated linear update z = H x + v, v ~ (0, R). On failure the filter is unchanged.
    pub fn update<const M: usize>(
        &mut self,
        z: &SVector<f64, M>,
        h: &SMatrix<f64, M, N>,
        r: &SMatrix<f64, M, M>,
    ) -> Result<Posterior<M>, EstimateError> {
        let inn = self.innovation_of(z, h, r)?;
        self.apply(&inn, h, r)
    }

    /// Normalised estimation error squared (x̂ − x)ᵀ P⁻¹ (x̂ − x) against a known truth.
    pub fn nees(&self, truth: &SVector<f64, N>) -> Result<f64, EstimateError> {
        let chol = Cholesky::new(self.p).ok_or(EstimateError::NotPositiveDefinite {
            what: "state covariance",
        })?;
        let e = self.x - truth;
        Ok(e.dot(&chol.solve(&e)))
    }
}

/// Maximum number of off-diagonal entries of a [`SparseTransition`].
pub const MAX_TRANSITION_ENTRIES: usize = 16;

/// A state transition F = diag(d) + Σ v·e_i e_kᵀ (i ≠ k) stored as its diagonal and a short
/// list of off-diagonal entries; built without allocation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SparseTransition<const N: usize> {
    diag: SVector<f64, N>,
    off: [(usize, usize, f64); MAX_TRANSITION_ENTRIES],
    len: usize,
}

impl<const N: usize> Default for SparseTransition<N> {
    fn default() -> Self {
        Self::identity()
    }
}

impl<const N: usize> SparseTransition<N> {
    pub fn identity() -> Self {
        Self {
            diag: SVector::repeat(1.0),
            off: [(0, 0, 0.0); MAX_TRANSITION_ENTRIES],
            len: 0,
        }
    }

    pub fn set_diag(&mut self, i: usize, v: f64) {
        self.diag[i] = v;
    }

    /// Sets F[i][k] for i ≠ k (a repeated (i, k) adds). Panics only on a programming error:
    /// more than [`MAX_TRANSITION_ENTRIES`] entries or an index out of range.
    pub fn set(&mut self, i: usize, k: usize, v: f64) {
        assert!(
            i < N && k < N && i != k,
            "off-diagonal entry ({i}, {k}) of {N}×{N}"
        );
        assert!(self.len < MAX_TRANSITION_ENTRIES, "too many entries");
        self.off[self.len] = (i, k, v);
        self.len += 1;
    }

    fn entries(&self) -> &[(usize, usize, f64)] {
        &self.off[..self.len]
    }

    /// M Fᵀ (M as columns): column j of the result is d_j·M[:, j] + Σ over entries (j, k, v)
    /// of v·M[:, k].
    fn right_mul_transpose(&self, m: &[[f64; N]; N]) -> [[f64; N]; N] {
        let mut out = *m;
        for (col, &d) in out.iter_mut().zip(self.diag.iter()) {
            if d != 1.0 {
                col.iter_mut().for_each(|c| *c *= d);
            }
        }
        for &(j, k, v) in self.entries() {
            let from = &m[k];
            for (t, f) in out[j].iter_mut().zip(from) {
                *t += v * f;
            }
        }
        out
    }

    /// The dense F (for tests and the general predict).
    pub fn to_dense(&self) -> SMatrix<f64, N, N> {
        let mut f = SMatrix::from_diagonal(&self.diag);
        for &(i, k, v) in self.entries() {
            f[(i, k)] += v;
        }
        f
    }
}

/// The Joseph form (I − K H) P (I − K H)ᵀ + K R Kᵀ, expanded into rank-M corrections:
/// P − K Cᵀ − C Kᵀ + K (H C + R) Kᵀ with C = P Hᵀ. The same algebra, valid for any K (unlike
/// P − K S Kᵀ, which needs the optimal gain), in O(N²M) instead of O(N³); computed on one
/// triangle and mirrored, so exactly symmetric.
fn joseph<const N: usize, const M: usize>(
    p: &SMatrix<f64, N, N>,
    gain: &SMatrix<f64, N, M>,
    h: &SMatrix<f64, M, N>,
    r: &SMatrix<f64, M, M>,
) -> SMatrix<f64, N, N> {
    let (pa, ka) = (&p.data.0, &gain.data.0);
    // c[m] = column m of P Hᵀ.
    let mut c = [[0.0; N]; M];
    for (m, cm) in c.iter_mut().enumerate() {
        for (j, pj) in pa.iter().enumerate() {
            let hmj = h[(m, j)];
            if hmj != 0.0 {
                for (ci, &pij) in cm.iter_mut().zip(pj) {
                    *ci += pij * hmj;
                }
            }
        }
    }
    // S' = H C + R, then ks[m] = column m of K S'.
    let mut s = *r;
    for a in 0..M {
        for (b, cb) in c.iter().enumerate() {
            s[(a, b)] += (0..N).map(|j| h[(a, j)] * cb[j]).sum::<f64>();
        }
    }
    let mut ks = [[0.0; N]; M];
    for (m, ksm) in ks.iter_mut().enumerate() {
        for (l, kl) in ka.iter().enumerate() {
            let slm = 0.5 * (s[(l, m)] + s[(m, l)]);
            for (o, &k) in ksm.iter_mut().zip(kl) {
                *o += k * slm;
            }
        }
    }
    let mut out = *pa;
    for j in 0..N {
        for i in 0..=j {
            let mut v = pa[j][i];
            for m in 0..M {
                v += ks[m][i] * ka[m][j] - ka[m][i] * c[m][j] - c[m][i] * ka[m][j];
            }
            out[j][i] = v;
            out[i][j] = v;
        }
    }
    SMatrix::from_data(ArrayStorage(out))
}

fn transpose<const N: usize>(m: &[[f64; N]; N]) -> [[f64; N]; N] {
    let mut t = [[0.0; N]; N];
    for (j, col) in m.iter().enumerate() {
        for (i, &v) in col.iter().enumerate() {
            t[i][j] = v;
        }
    }
    t
}

/// (M + Mᵀ)/2; exactly symmetric because floating-point addition commutes.
pub(crate) fn symmetrise<const N: usize>(m: &SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
    (m + m.transpose()) * 0.5
}

pub(crate) fn finite(v: &[f64]) -> bool {
    v.iter().all(|a| a.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix1, Matrix1x2, Matrix2, Vector1, Vector2};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    /// Constant-velocity system, position measured: the textbook consistency test bed.
    struct Cv {
        f: Matrix2<f64>,
        q: Matrix2<f64>,
        q_chol: Matrix2<f64>,
        h: Matrix1x2<f64>,
        r: Matrix1<f64>,
    }

    fn cv(dt: f64, q_density: f64, r_var: f64) -> Cv {
        let q = Matrix2::new(dt.powi(3) / 3.0, dt * dt / 2.0, dt * dt / 2.0, dt) * q_density;
        let q_chol = Cholesky::new(q)
            .map(|c| c.l())
            .unwrap_or_else(Matrix2::zeros);
        Cv {
            f: Matrix2::new(1.0, dt, 0.0, 1.0),
            q,
            q_chol,
            h: Matrix1x2::new(1.0, 0.0),
            r: Matrix1::new(r_var),
        }
    }

    fn gauss2(rng: &mut ChaCha8Rng) -> Vector2<f64> {
        Vector2::new(StandardNormal.sample(rng), StandardNormal.sample(rng))
    }

    /// Wilson–Hilferty approximation of the χ² quantile with `k` degrees of freedom.
    fn chi2_quantile(k: f64, z: f64) -> f64 {
        let a = 2.0 / (9.0 * k);
        k * (1.0 - a + z * a.sqrt()).powi(3)
    }

    #[test]
    fn nees_and_nis_inside_chi_square_band() {
        let sys = cv(1.0, 0.05, 0.25);
        let (runs, steps) = (100usize, 200usize);
        let mut nees_sum = vec![0.0; steps];
        let mut nis_sum = vec![0.0; steps];
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let p0 = Matrix2::new(4.0, 0.0, 0.0, 1.0);
        let p0_sd = Vector2::new(2.0, 1.0);
        for _ in 0..runs {
            let x_hat0 = Vector2::new(0.0, 1.0);
            let mut truth = x_hat0 + gauss2(&mut rng).component_mul(&p0_sd);
            let mut kf = LinearKf::new(x_hat0, p0).unwrap();
            for k in 0..steps {
                truth = sys.f * truth + sys.q_chol * gauss2(&mut rng);
                let noise: f64 = StandardNormal.sample(&mut rng);
                let z = Vector1::new(truth[0] + sys.r[(0, 0)].sqrt() * noise);
                kf.predict(&sys.f, &Matrix2::zeros(), &Vector2::zeros(), &sys.q)
                    .unwrap();
                let post = kf.update(&z, &sys.h, &sys.r).unwrap();
                nis_sum[k] += post.nis;
                nees_sum[k] += kf.nees(&truth).unwrap();
            }
        }
        let r = runs as f64;
        // Per step: the run-average of NEES (2 dof) / NIS (1 dof) against the two-sided 95 % band.
        let nees_band = (
            chi2_quantile(2.0 * r, -1.959964) / r,
            chi2_quantile(2.0 * r, 1.959964) / r,
        );
        let nis_band = (
            chi2_quantile(r, -1.959964) / r,
            chi2_quantile(r, 1.959964) / r,
        );
        let inside = |sums: &[f64], band: (f64, f64)| {
            sums.iter()
                .filter(|s| (band.0..=band.1).contains(&(*s / r)))
                .count() as f64
                / steps as f64
        };
        let nees_in = inside(&nees_sum, nees_band);
        let nis_in = inside(&nis_sum, nis_band);
        let nees_mean = nees_sum.iter().sum::<f64>() / (r * steps as f64);
        let nis_mean = nis_sum.iter().sum::<f64>() / (r * steps as f64);
        assert!(
            nees_in >= 0.90,
            "NEES inside band {nees_in}, band {nees_band:?}"
        );
        assert!(
            nis_in >= 0.90,
            "NIS inside band {nis_in}, band {nis_band:?}"
        );
        assert!((nees_mean - 2.0).abs() < 0.1, "mean NEES {nees_mean}");
        assert!((nis_mean - 1.0).abs() < 0.05, "mean NIS {nis_mean}");
    }

    #[test]
    fn mismatched_noise_leaves_the_band() {
        // The same test must fail when the filter's R is 4× too small: NIS mean ≈ 3, not 1.
        let truth_sys = cv(1.0, 0.05, 1.0);
        let filt_r = Matrix1::new(0.25);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut truth = Vector2::new(0.0, 1.0);
        let mut kf = LinearKf::new(truth, Matrix2::identity()).unwrap();
        let mut nis = 0.0;
        let n = 5000;
        for _ in 0..n {
            truth = truth_sys.f * truth + truth_sys.q_chol * gauss2(&mut rng);
            let noise: f64 = StandardNormal.sample(&mut rng);
            let z = Vector1::new(truth[0] + noise);
            kf.predict(
                &truth_sys.f,
                &Matrix2::zeros(),
                &Vector2::zeros(),
                &truth_sys.q,
            )
            .unwrap();
            nis += kf.update(&z, &truth_sys.h, &filt_r).unwrap().nis;
        }
        assert!(nis / n as f64 > 2.0, "mean NIS {}", nis / n as f64);
    }

    #[test]
    fn joseph_form_keeps_covariance_spd_with_extreme_r() {
        let sys = cv(0.1, 1e-3, 1.0);
        let mut kf = LinearKf::new(Vector2::zeros(), Matrix2::identity() * 10.0).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut min_eig = f64::INFINITY;
        for k in 0..10_000 {
            kf.predict(&sys.f, &Matrix2::zeros(), &Vector2::zeros(), &sys.q)
                .unwrap();
            let r = Matrix1::new(match k % 4 {
                0 => 1e-12,
                1 => 1e12,
                2 => 1e-9,
                _ => 1e9,
            });
            let z = Vector1::new(StandardNormal.sample(&mut rng));
            kf.update(&z, &sys.h, &r).unwrap();
            let p = kf.covariance();
            assert_eq!(*p, p.transpose(), "step {k}: P not symmetric");
            assert!(Cholesky::new(*p).is_some(), "step {k}: P not PD: {p}");
            let eig = p.symmetric_eigenvalues();
            min_eig = min_eig.min(eig.min());
        }
        assert!(min_eig > 0.0, "smallest eigenvalue {min_eig}");
    }

    #[test]
    fn gain_and_update_match_hand_computation() {
        // Scalar: P⁻ = 4, R = 1 ⇒ S = 5, K = 0.8, x⁺ = 0.8 z, P⁺ = 0.8.
        let mut kf = LinearKf::new(Vector1::new(0.0), Matrix1::new(4.0)).unwrap();
        let h = Matrix1::new(1.0);
        let r = Matrix1::new(1.0);
        let inn = kf.innovation_of(&Vector1::new(2.0), &h, &r).unwrap();
        assert!((inn.s[(0, 0)] - 5.0).abs() < 1e-15);
        assert!((inn.gain[(0, 0)] - 0.8).abs() < 1e-15);
        assert!((inn.nis - 0.8).abs() < 1e-15);
        let post = kf.apply(&inn, &h, &r).unwrap();
        assert!((kf.state()[0] - 1.6).abs() < 1e-15);
        assert!((kf.covariance()[(0, 0)] - 0.8).abs() < 1e-15);
        // e = (1 − K) ε = 0.4, H P⁺ Hᵀ = 0.8.
        assert!((post.post_fit_residual[0] - 0.4).abs() < 1e-15);
        assert!((post.hph[(0, 0)] - 0.8).abs() < 1e-15);
        // Prediction with input: x = 1.6 + 0.5·2 = 2.6, P = 0.8 + 0.1.
        kf.predict(
            &Matrix1::new(1.0),
            &Matrix1::new(0.5),
            &Vector1::new(2.0),
            &Matrix1::new(0.1),
        )
        .unwrap();
        assert!((kf.state()[0] - 2.6).abs() < 1e-15);
        assert!((kf.covariance()[(0, 0)] - 0.9).abs() < 1e-15);
    }

    #[test]
    fn failures_are_typed_and_leave_the_filter_unchanged() {
        let mut kf = LinearKf::new(Vector2::zeros(), Matrix2::identity()).unwrap();
        let before = kf;
        let h = Matrix1x2::new(1.0, 0.0);
        let e = kf.update(&Vector1::new(f64::NAN), &h, &Matrix1::new(1.0));
        assert!(matches!(e, Err(EstimateError::NonFinite { .. })), "{e:?}");
        // S = P_xx + R = 1 − 1 = 0: not invertible.
        let e = kf.update(&Vector1::new(1.0), &h, &Matrix1::new(-1.0));
        assert_eq!(e, Err(EstimateError::SingularInnovation { dims: 1 }));
        let e = kf.predict(
            &Matrix2::identity(),
            &Matrix2::zeros(),
            &Vector2::zeros(),
            &(Matrix2::identity() * f64::INFINITY),
        );
        assert!(matches!(e, Err(EstimateError::NonFinite { .. })));
        assert_eq!(kf, before);
        assert!(matches!(
            LinearKf::new(Vector2::zeros(), Matrix2::new(1.0, 2.0, 2.0, 1.0)),
            Err(EstimateError::NotPositiveDefinite { .. })
        ));
        assert!(matches!(
            LinearKf::new(Vector2::new(f64::NAN, 0.0), Matrix2::identity()),
            Err(EstimateError::NonFinite { .. })
        ));
    }
}
