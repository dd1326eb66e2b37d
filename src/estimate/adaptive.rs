//! Sage–Husa adaptive measurement noise (paper Eq. 19–20, residual form), bounding of R, and the
//! gated measurement channel shared by the KF and the AKF.
//!
//! Gating and adaptation interplay (why it is done this way): if R were adapted from gated
//! samples only, a genuine step increase of the noise would be gated out and never learnt (the
//! filter would lock itself out). So the AKF learns from *every* valid sample, before the gate
//! decision, but each sample's innovation is shrunk onto the gate ellipsoid when its NIS exceeds
//! the gate (a robust cap: ε ← ε·√(gate/NIS)). One outlier can then raise R by at most the factor
//! 1 + d_k·gate (e eᵀ ≤ gate·R and H P⁺ Hᵀ ≤ R), a run of outliers grows R geometrically but only
//! up to the ceiling, and a real noise step is still followed: with b = 0.97 a 5× step in sigma
//! is within ±25 % of the new variance after ~80 samples (the cap binds only for the first ~10).
//! The state itself is updated only with samples that pass the gate (measured against the R in
//! use for that sample).
//!
//! R is adapted on the measurement whitened by its stated sigma (z/σ, H/σ): the adapted quantity
//! is the dimensionless ratio R̃ = R/σ², starting at I ("R starts from the stated sigma"). For a
//! constant stated σ this is exactly Eq. 20 times σ²; when the stated σ changes (USBL accuracy
//! scales with slant range) the learnt mismatch carries over instead of being averaged with
//! samples of a different scale.

use super::kalman::{LinearKf, symmetrise};
use super::{EstimateError, EstimatorKind};
use nalgebra::{Cholesky, SMatrix, SVector};

/// Residual-form Sage–Husa estimator of an M×M measurement covariance with forgetting factor b.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SageHusa<const M: usize> {
    r: SMatrix<f64, M, M>,
    forgetting_factor: f64,
    samples: u64,
}

impl<const M: usize> SageHusa<M> {
    /// `prior_samples` is the weight of `r0` counted in samples: 0 is the paper's Eq. 19 from
    /// k = 1 (d₁ = 1, the first residual replaces r0 outright).
    pub fn new(
        forgetting_factor: f64,
        r0: SMatrix<f64, M, M>,
        prior_samples: u32,
    ) -> Result<Self, EstimateError> {
        if !(0.95..=0.99).contains(&forgetting_factor) {
            return Err(EstimateError::OutOfRange {
                field: "forgetting_factor",
                value: forgetting_factor,
                allowed: "0.95..=0.99",
            });
        }
        let r0 = symmetrise(&r0);
        if !r0.iter().all(|v| v.is_finite()) || Cholesky::new(r0).is_none() {
            return Err(EstimateError::NotPositiveDefinite {
                what: "initial measurement noise",
            });
        }
        Ok(Self {
            r: r0,
            forgetting_factor,
            samples: u64::from(prior_samples),
        })
    }

    pub fn r(&self) -> &SMatrix<f64, M, M> {
        &self.r
    }

    /// Number of samples seen (including the prior weight).
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// Eq. (19): d_k = (1 − b)/(1 − b^k) for the next sample k.
    pub fn next_weight(&self) -> f64 {
        let b = self.forgetting_factor;
        // b^k underflows harmlessly long before k reaches i32::MAX.
        let k = i32::try_from(self.samples.saturating_add(1)).unwrap_or(i32::MAX);
        (1.0 - b) / (1.0 - b.powi(k))
    }

    /// Eq. (20), residual form: R_k = (1 − d_k) R_{k−1} + d_k (e eᵀ + H P⁺ Hᵀ).
    /// A non-finite sample is ignored (R and k unchanged).
    pub fn update(&mut self, post_fit_residual: &SVector<f64, M>, hph: &SMatrix<f64, M, M>) {
        let sample = post_fit_residual * post_fit_residual.transpose() + hph;
        if !sample.iter().all(|v| v.is_finite()) {
            return;
        }
        let d = self.next_weight();
        self.r = symmetrise(&(self.r * (1.0 - d) + sample * d));
        self.samples = self.samples.saturating_add(1);
    }

    /// Replaces R (after bounding) without counting a sample.
    pub fn set_r(&mut self, r: SMatrix<f64, M, M>) {
        self.r = r;
    }
}

/// Bounds every diagonal element of a covariance to [floor_var, ceiling_var] and keeps it
/// symmetric positive definite: the matrix is rescaled by a diagonal congruence D R D (which
/// keeps the correlations, hence definiteness), correlations are limited to ±0.99, and if the
/// result still fails a Cholesky test the correlations are dropped.
pub fn bound_covariance<const M: usize>(
    r: &SMatrix<f64, M, M>,
    floor_var: f64,
    ceiling_var: f64,
) -> SMatrix<f64, M, M> {
    const MAX_CORRELATION: f64 = 0.99;
    let r = symmetrise(r);
    let mut target = [floor_var; M];
    let mut healthy = r.iter().all(|v| v.is_finite());
    for (i, t) in target.iter_mut().enumerate() {
        let d = r[(i, i)];
        if d.is_finite() && d > 0.0 {
            *t = d.clamp(floor_var, ceiling_var);
        } else {
            healthy = false;
        }
    }
    let mut out = SMatrix::<f64, M, M>::zeros();
    for i in 0..M {
        out[(i, i)] = target[i];
        if !healthy {
            continue;
        }
        for j in 0..i {
            let corr = r[(i, j)] / (r[(i, i)] * r[(j, j)]).sqrt();
            let c = corr.clamp(-MAX_CORRELATION, MAX_CORRELATION) * (target[i] * target[j]).sqrt();
            out[(i, j)] = c;
            out[(j, i)] = c;
        }
    }
    if Cholesky::new(out).is_some() {
        out
    } else {
        SMatrix::from_diagonal(&SVector::from(target))
    }
}

/// Configuration of one measurement channel, in the channel's units (m or rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelParams {
    /// Lower bound of every diagonal sigma of R (both modes).
    pub sigma_floor: f64,
    /// Upper bound of every diagonal sigma of the adapted R (AKF only).
    pub sigma_ceiling: f64,
    /// NIS above which a sample is an outlier (a χ² quantile for M dof).
    pub gate_nis: f64,
    /// After this many consecutive rejections the next sample is accepted anyway (0 = never):
    /// stops a diverged estimate from gating out every fix for ever.
    pub reacquire_after_rejections: u32,
    pub forgetting_factor: f64,
    pub prior_samples: u32,
}

/// Verdict of a channel on one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ChannelOutcome {
    Accepted { nis: f64, forced: bool },
    Rejected { nis: f64 },
}

/// Mutable state of one measurement channel (small and `Copy`: the pose filter snapshots it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelState<const M: usize> {
    ratio: SageHusa<M>,
    last_sigma: Option<f64>,
    consecutive_rejections: u32,
}

impl<const M: usize> ChannelState<M> {
    pub fn new(params: &ChannelParams) -> Result<Self, EstimateError> {
        Ok(Self {
            ratio: SageHusa::new(
                params.forgetting_factor,
                SMatrix::identity(),
                params.prior_samples,
            )?,
            last_sigma: None,
            consecutive_rejections: 0,
        })
    }

    /// The R this channel uses for a sample with stated `sigma`.
    pub fn noise(
        &self,
        kind: EstimatorKind,
        params: &ChannelParams,
        sigma: f64,
    ) -> SMatrix<f64, M, M> {
        let var = sigma * sigma;
        let floor = params.sigma_floor * params.sigma_floor;
        match kind {
            EstimatorKind::Kalman => SMatrix::identity() * var.max(floor),
            EstimatorKind::Adaptive => bound_covariance(
                &(self.ratio.r() * var),
                floor,
                params.sigma_ceiling * params.sigma_ceiling,
            ),
        }
    }

    /// The R the next sample would get if stated like the last one; `None` before the first.
    pub fn last_noise(
        &self,
        kind: EstimatorKind,
        params: &ChannelParams,
    ) -> Option<SMatrix<f64, M, M>> {
        self.last_sigma.map(|s| self.noise(kind, params, s))
    }

    /// The adapter (ratio R̃ = R/σ²).
    pub fn adapter(&self) -> &SageHusa<M> {
        &self.ratio
    }

    /// Gates one sample with residual ε (computed by the caller, e.g. wrapped), applies it to
    /// `kf` if accepted and, in AKF mode, adapts R (see the module notes). On error neither `kf`
    /// nor the channel changes.
    pub fn process<const N: usize>(
        &mut self,
        kind: EstimatorKind,
        params: &ChannelParams,
        kf: &mut LinearKf<N>,
        residual: SVector<f64, M>,
        h: &SMatrix<f64, M, N>,
        sigma: f64,
    ) -> Result<ChannelOutcome, EstimateError> {
        if !sigma.is_finite() || sigma <= 0.0 {
            return Err(EstimateError::NonFinite {
                what: "measurement sigma",
            });
        }
        let r = self.noise(kind, params, sigma);
        let inn = kf.innovation(residual, h, &r)?;
        let (candidate, post) = kf.posterior(&inn, h, &r)?;
        let outlier = inn.nis > params.gate_nis;
        let forced = outlier
            && params.reacquire_after_rejections > 0
            && self.consecutive_rejections >= params.reacquire_after_rejections;
        if kind == EstimatorKind::Adaptive {
            let cap = if outlier {
                (params.gate_nis / inn.nis).sqrt()
            } else {
                1.0
            };
            let var = sigma * sigma;
            self.ratio
                .update(&(post.post_fit_residual * (cap / sigma)), &(post.hph / var));
            let floor = params.sigma_floor * params.sigma_floor;
            let ceiling = params.sigma_ceiling * params.sigma_ceiling;
            self.ratio
                .set_r(bound_covariance(&(self.ratio.r() * var), floor, ceiling) / var);
        }
        self.last_sigma = Some(sigma);
        if outlier && !forced {
            self.consecutive_rejections = self.consecutive_rejections.saturating_add(1);
            return Ok(ChannelOutcome::Rejected { nis: inn.nis });
        }
        *kf = if forced {
            reacquire(kf, &residual, h, &r)?
        } else {
            candidate
        };
        self.consecutive_rejections = 0;
        Ok(ChannelOutcome::Accepted {
            nis: inn.nis,
            forced,
        })
    }
}

/// Update after a run of rejections: the prior is first widened by H⁺ ε εᵀ H⁺ᵀ (H⁺ = Hᵀ(HHᵀ)⁻¹),
/// so that H P Hᵀ grows by exactly ε εᵀ and the measurement, not the stale estimate, decides.
/// Without it a confident but diverged estimate would only creep towards the fixes and be
/// gated out again.
fn reacquire<const N: usize, const M: usize>(
    kf: &LinearKf<N>,
    residual: &SVector<f64, M>,
    h: &SMatrix<f64, M, N>,
    r: &SMatrix<f64, M, M>,
) -> Result<LinearKf<N>, EstimateError> {
    let hht = Cholesky::new(h * h.transpose()).ok_or(EstimateError::NotPositiveDefinite {
        what: "H Hᵀ of the measurement",
    })?;
    let spread = h.transpose() * hht.solve(residual);
    let mut widened = *kf;
    widened.predict_with_mean(
        *kf.state(),
        &SMatrix::identity(),
        &(spread * spread.transpose()),
    )?;
    let inn = widened.innovation(*residual, h, r)?;
    Ok(widened.posterior(&inn, h, r)?.0)
}

#[cfg(test)]
mod tests;
