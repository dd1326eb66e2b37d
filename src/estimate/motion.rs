//! Process model of the pose filter: the 8-element state layout [x, y, φ, c_e, c_n, s_l, s_r, e_φ],
//! the odometry arc (optionally with the estimated current drift and per-track slip applied),
//! its Jacobian and process noise.
//!
//! The disturbance states are the two the paper names as what its filters fight: the ocean
//! current that moves a vehicle pressed on the bed (east/north velocity, m/s) and the residual
//! slip of each track after the calibrated correction (true track speed = (1 + s)·corrected),
//! plus the skid-steering efficiency: a tracked vehicle turns slower than its track-speed
//! difference says (yaw rate = (1 + e_φ)(v_r − v_l)/B; χ = 1.4 on soft sediment is e_φ ≈ −0.29),
//! which per-track slip cannot express because it depends on how hard the vehicle turns.
//! Each is a first-order Gauss–Markov process that relaxes to zero with correlation time τ and
//! has stationary standard deviation σ: where the sensors cannot see a disturbance (no position
//! fixes; current along a straight lane against common slip) its estimate decays toward zero
//! and its variance toward σ², instead of wandering off as a random walk would.
//!
//! When the filter runs without disturbance states (the paper's KF/AKF) the disturbance block
//! has no coupling: its columns of F are zero, its process noise is zero and its covariance
//! never mixes with the pose block, so the pose estimate is the 3-state filter's exactly.

use super::kalman::{LinearKf, SparseTransition};
use super::{DisturbanceConfig, EstimateError};
use crate::model::BodyRates;
use nalgebra::{SMatrix, SVector};

/// Size of the filter state.
pub const STATE: usize = 8;
pub type StateVec = SVector<f64, STATE>;
pub type StateMat = SMatrix<f64, STATE, STATE>;

/// Indices into the state.
pub const X: usize = 0;
pub const Y: usize = 1;
pub const PHI: usize = 2;
pub const CURRENT_E: usize = 3;
pub const CURRENT_N: usize = 4;
pub const SLIP_L: usize = 5;
pub const SLIP_R: usize = 6;
pub const YAW_EFF: usize = 7;

/// Odometry process noise of the pose (see `EstimatorConfig`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProcessNoise {
    pub along_m2_per_m: f64,
    pub cross_m2_per_m: f64,
    pub position_m2_per_s: f64,
    pub heading_rad2_per_s: f64,
    pub heading_rad2_per_rad: f64,
}

impl ProcessNoise {
    /// From the config; with disturbance states the current's share of the position noise is
    /// modelled by them and only the residual remains.
    pub fn of(cfg: &super::EstimatorConfig, disturbance: bool) -> Self {
        Self {
            along_m2_per_m: cfg.along_track_var_m2_per_m,
            cross_m2_per_m: cfg.cross_track_var_m2_per_m,
            position_m2_per_s: if disturbance {
                cfg.disturbance.residual_position_var_m2_per_s
            } else {
                cfg.position_var_m2_per_s
            },
            heading_rad2_per_s: cfg.heading_var_rad2_per_s,
            heading_rad2_per_rad: cfg.heading_var_rad2_per_rad,
        }
    }
}

/// The disturbance model in use, when the filter estimates disturbances.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisturbanceModel {
    /// Track gauge B, to split odometry body rates back into track speeds.
    pub gauge_m: f64,
    pub current_tau_s: f64,
    pub current_sigma_mps: f64,
    pub slip_tau_s: f64,
    pub slip_sigma: f64,
    pub yaw_tau_s: f64,
    pub yaw_sigma: f64,
}

impl DisturbanceModel {
    pub fn new(cfg: &DisturbanceConfig, gauge_m: f64) -> Result<Self, EstimateError> {
        cfg.validate()?;
        if !(gauge_m.is_finite() && gauge_m > 0.0) {
            return Err(EstimateError::OutOfRange {
                field: "disturbance gauge_m",
                value: gauge_m,
                allowed: "> 0 m",
            });
        }
        Ok(Self {
            gauge_m,
            current_tau_s: cfg.current_tau_s,
            current_sigma_mps: cfg.current_sigma_mps,
            slip_tau_s: cfg.slip_tau_s,
            slip_sigma: cfg.slip_sigma,
            yaw_tau_s: cfg.yaw_efficiency_tau_s,
            yaw_sigma: cfg.yaw_efficiency_sigma,
        })
    }
}

/// Initial covariance of the disturbance filter: the pose sigmas given, the disturbances at
/// their stationary σ (or an inert unit block when they are not estimated).
pub fn initial_covariance(pose_sigma: [f64; 3], d: Option<&DisturbanceModel>) -> StateMat {
    let (c2, s2, y2) = d.map_or((1.0, 1.0, 1.0), |d| {
        (
            d.current_sigma_mps.powi(2),
            d.slip_sigma.powi(2),
            d.yaw_sigma.powi(2),
        )
    });
    StateMat::from_diagonal(&StateVec::from([
        pose_sigma[0].powi(2),
        pose_sigma[1].powi(2),
        pose_sigma[2].powi(2),
        c2,
        c2,
        s2,
        s2,
        y2,
    ]))
}

/// Propagates over `dt_s` with `rates` (from the corrected track speeds) held constant: the mean
/// follows the exact arc of the (slip-scaled) rates plus the current's displacement, the
/// covariance the Jacobian of that step.
///
/// `N` is 3 (pose only; `d` must be `None`) or [`STATE`] (with disturbances): the paper's
/// filter stays a 3-state filter at a 3-state filter's cost.
pub fn propagate<const N: usize>(
    kf: &mut LinearKf<N>,
    q: &ProcessNoise,
    d: Option<&DisturbanceModel>,
    rates: BodyRates,
    dt_s: f64,
) -> Result<(), EstimateError> {
    if dt_s <= 0.0 {
        return Ok(());
    }
    if d.is_some() && N != STATE {
        return Err(EstimateError::NonFinite {
            what: "disturbance model on a pose-only filter",
        });
    }
    let x = *kf.state();
    // Track speeds back from the body rates (v = (l + r)/2, φ̇ = (r − l)/B), scaled by slip.
    let (v_l, v_r, v, w_tracks, w) = match d {
        Some(d) => {
            let half_b = 0.5 * d.gauge_m;
            let v_l = rates.speed_mps - rates.yaw_rate_rad_s * half_b;
            let v_r = rates.speed_mps + rates.yaw_rate_rad_s * half_b;
            let (l, r) = ((1.0 + x[SLIP_L]) * v_l, (1.0 + x[SLIP_R]) * v_r);
            let w_tracks = (r - l) / d.gauge_m;
            (
                v_l,
                v_r,
                0.5 * (l + r),
                w_tracks,
                (1.0 + x[YAW_EFF]) * w_tracks,
            )
        }
        None => (0.0, 0.0, rates.speed_mps, 0.0, rates.yaw_rate_rad_s),
    };
    let dist_m = v * dt_s;
    let dphi = w * dt_s;
    let half = 0.5 * dphi;
    // sin(h)/h; the series is exact to rounding below 1e-4.
    let sinc = if half.abs() < 1e-4 {
        1.0 - half * half / 6.0
    } else {
        half.sin() / half
    };
    let (s, c) = (x[PHI] + half).sin_cos();
    let dx = dist_m * sinc * c;
    let dy = dist_m * sinc * s;
    let mut x_pred = x;
    x_pred[X] += dx;
    x_pred[Y] += dy;
    x_pred[PHI] += dphi;
    let mut f = SparseTransition::<N>::identity();
    f.set(X, PHI, -dy);
    f.set(Y, PHI, dx);
    let mut qm = SMatrix::<f64, N, N>::zeros();
    if let Some(d) = d {
        x_pred[X] += x[CURRENT_E] * dt_s;
        x_pred[Y] += x[CURRENT_N] * dt_s;
        f.set(X, CURRENT_E, dt_s);
        f.set(Y, CURRENT_N, dt_s);
        // ∂(dx, dy, dφ)/∂s through v and φ̇ (mid-step heading; steps are one encoder period).
        let k = 1.0 + x[YAW_EFF];
        let (dv_dl, dv_dr) = (0.5 * v_l, 0.5 * v_r);
        let (dw_dl, dw_dr) = (-k * v_l / d.gauge_m, k * v_r / d.gauge_m);
        for (col, dv, dw) in [
            (SLIP_L, dv_dl, dw_dl),
            (SLIP_R, dv_dr, dw_dr),
            (YAW_EFF, 0.0, w_tracks),
        ] {
            f.set(X, col, dt_s * (dv * c - v * s * 0.5 * dt_s * dw));
            f.set(Y, col, dt_s * (dv * s + v * c * 0.5 * dt_s * dw));
            f.set(PHI, col, dt_s * dw);
        }
        let ac = decay(dt_s / d.current_tau_s);
        let as_ = decay(dt_s / d.slip_tau_s);
        let ay = decay(dt_s / d.yaw_tau_s);
        x_pred[YAW_EFF] *= ay;
        f.set_diag(YAW_EFF, ay);
        qm[(YAW_EFF, YAW_EFF)] = d.yaw_sigma.powi(2) * (1.0 - ay * ay);
        x_pred[CURRENT_E] *= ac;
        x_pred[CURRENT_N] *= ac;
        x_pred[SLIP_L] *= as_;
        x_pred[SLIP_R] *= as_;
        f.set_diag(CURRENT_E, ac);
        f.set_diag(CURRENT_N, ac);
        f.set_diag(SLIP_L, as_);
        f.set_diag(SLIP_R, as_);
        let qc = d.current_sigma_mps.powi(2) * (1.0 - ac * ac);
        let qs = d.slip_sigma.powi(2) * (1.0 - as_ * as_);
        qm[(CURRENT_E, CURRENT_E)] = qc;
        qm[(CURRENT_N, CURRENT_N)] = qc;
        qm[(SLIP_L, SLIP_L)] = qs;
        qm[(SLIP_R, SLIP_R)] = qs;
    }
    let along = q.along_m2_per_m * dist_m.abs() + q.position_m2_per_s * dt_s;
    let cross = q.cross_m2_per_m * dist_m.abs() + q.position_m2_per_s * dt_s;
    // Along/cross-track variances rotated into east/north at the mid-step heading.
    let qxy = c * s * (along - cross);
    qm[(X, X)] = c * c * along + s * s * cross;
    qm[(X, Y)] = qxy;
    qm[(Y, X)] = qxy;
    qm[(Y, Y)] = s * s * along + c * c * cross;
    qm[(PHI, PHI)] = q.heading_rad2_per_s * dt_s + q.heading_rad2_per_rad * dphi.abs();
    kf.predict_sparse(x_pred, &f, &qm)
}

/// e^(−h) for h ≥ 0. Odometry steps are milliseconds against correlation times of minutes, so
/// h is ~1e-5: there the Taylor series to h⁴ is exact to rounding (its error h⁵/120 is below
/// 1e-17 for h < 1e-3) and costs a fraction of a libm `exp`, which ran three times per step.
fn decay(h: f64) -> f64 {
    if h < 1e-3 {
        1.0 - h * (1.0 - h * (0.5 - h * (1.0 / 6.0 - h / 24.0)))
    } else {
        (-h).exp()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> DisturbanceModel {
        DisturbanceModel::new(&DisturbanceConfig::default(), 3.6).unwrap()
    }

    fn quiet() -> ProcessNoise {
        ProcessNoise {
            along_m2_per_m: 0.0,
            cross_m2_per_m: 0.0,
            position_m2_per_s: 0.0,
            heading_rad2_per_s: 0.0,
            heading_rad2_per_rad: 0.0,
        }
    }

    /// The mean of one step as a function of the full state, for finite differences.
    fn step(x0: StateVec, rates: BodyRates, dt: f64) -> StateVec {
        let d = model();
        let mut kf = LinearKf::new(x0, initial_covariance([1.0; 3], Some(&d))).unwrap();
        propagate(&mut kf, &quiet(), Some(&d), rates, dt).unwrap();
        *kf.state()
    }

    #[test]
    fn slip_and_current_move_the_mean_as_the_truth_would() {
        let rates = BodyRates {
            speed_mps: 1.0,
            yaw_rate_rad_s: 0.0,
        };
        let mut x0 = StateVec::zeros();
        x0[CURRENT_N] = 0.05;
        x0[SLIP_L] = -0.1;
        x0[SLIP_R] = -0.1;
        let x = step(x0, rates, 0.02);
        // 10 % slower over ground, drifting north at 5 cm/s.
        assert!((x[X] - 0.9 * 0.02).abs() < 1e-12, "{}", x[X]);
        assert!((x[Y] - 0.05 * 0.02).abs() < 1e-12, "{}", x[Y]);
        // Equal slip on both tracks does not turn the vehicle; unequal slip does.
        assert_eq!(x[PHI], 0.0);
        x0[SLIP_R] = 0.0;
        let x = step(x0, rates, 0.02);
        assert!((x[PHI] - 0.1 * 1.0 / 3.6 * 0.02).abs() < 1e-12);
    }

    #[test]
    fn jacobian_matches_finite_differences_of_the_mean() {
        let d = model();
        let rates = BodyRates {
            speed_mps: 0.8,
            yaw_rate_rad_s: 0.12,
        };
        let dt = 0.02;
        let x0 = StateVec::from([3.0, -1.0, 0.7, 0.03, -0.02, 0.04, -0.05, -0.2]);
        let mut kf = LinearKf::new(x0, StateMat::identity()).unwrap();
        propagate(&mut kf, &quiet(), Some(&d), rates, dt).unwrap();
        // P⁻ = F I Fᵀ: recover F's columns by finite differences instead and compare F Fᵀ.
        let h = 1e-6;
        let mut f = StateMat::zeros();
        for j in 0..STATE {
            let (mut xp, mut xm) = (x0, x0);
            xp[j] += h;
            xm[j] -= h;
            let col = (step(xp, rates, dt) - step(xm, rates, dt)) / (2.0 * h);
            f.set_column(j, &col);
        }
        let ffd = f * f.transpose();
        let err = (kf.covariance() - ffd).abs().max();
        // Mid-step approximation of the slip columns: O(dt²) relative to the column.
        assert!(err < 1e-5, "max |F Fᵀ − P⁻| = {err}");
    }

    #[test]
    fn decay_series_matches_exp() {
        for h in [0.0, 1e-9, 3.3e-5, 1e-4, 9.99e-4, 1e-3, 0.5, 20.0] {
            let (a, b) = (decay(h), (-h).exp());
            assert!(
                (a - b).abs() <= 2.0 * f64::EPSILON * b,
                "h = {h}: {a} vs {b}"
            );
        }
    }

    #[test]
    fn unobserved_disturbances_relax_to_zero_with_bounded_variance() {
        let d = model();
        let mut x0 = StateVec::zeros();
        x0[CURRENT_E] = 0.1;
        let mut kf = LinearKf::new(x0, initial_covariance([0.1; 3], Some(&d))).unwrap();
        let still = BodyRates {
            speed_mps: 0.0,
            yaw_rate_rad_s: 0.0,
        };
        for _ in 0..(10.0 * d.current_tau_s) as usize {
            propagate(&mut kf, &quiet(), Some(&d), still, 1.0).unwrap();
        }
        assert!(kf.state()[CURRENT_E].abs() < 1e-4);
        let var = kf.covariance()[(CURRENT_E, CURRENT_E)];
        assert!((var - d.current_sigma_mps.powi(2)).abs() < 1e-9, "{var}");
    }

    #[test]
    fn without_a_disturbance_model_the_block_stays_decoupled() {
        let mut kf =
            LinearKf::<STATE>::new(StateVec::zeros(), initial_covariance([1.0; 3], None)).unwrap();
        let q = ProcessNoise {
            along_m2_per_m: 0.01,
            ..quiet()
        };
        let rates = BodyRates {
            speed_mps: 1.0,
            yaw_rate_rad_s: 0.1,
        };
        for _ in 0..100 {
            propagate(&mut kf, &q, None, rates, 0.02).unwrap();
        }
        let p = kf.covariance();
        for i in 0..3 {
            for j in 3..STATE {
                assert_eq!(p[(i, j)], 0.0);
            }
        }
        assert_eq!(p.fixed_view::<5, 5>(3, 3), SMatrix::<f64, 5, 5>::identity());
        // ... and its pose block is the 3-state filter's, number for number.
        let mut small =
            LinearKf::<3>::new(nalgebra::Vector3::zeros(), nalgebra::Matrix3::identity()).unwrap();
        for _ in 0..100 {
            propagate(&mut small, &q, None, rates, 0.02).unwrap();
        }
        assert_eq!(p.fixed_view::<3, 3>(0, 0), *small.covariance());
        assert_eq!(kf.state().fixed_rows::<3>(0), *small.state());
        assert!(propagate(&mut small, &q, Some(&model()), rates, 0.02).is_err());
    }
}
