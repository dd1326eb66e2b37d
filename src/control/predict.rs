//! Linearised error model along the reference window and the condensed prediction
//! Y = Ψ ξ(t) + Θ ΔŨ (+ reference residual response), the paper's Eq. (3–5) (README.md).
//!
//! Augmented state ξ(k) = [X̃(k); Ũ(k−1)], Ã_k = [[A_k, B_k],[0, I]], B̃_k = [B_k; I],
//! C̃ = [I₃, 0]. Θ(j,i) = C̃ Ã_{j−1}⋯Ã_{i+1} B̃_i (j = 1..Np, i = 0..Nc−1, zero for j ≤ i).
//! Because the lower block of every Ã_k B̃ product stays I, the position/heading part obeys
//! G ← A_k G + B_k, so Θ costs one 3×3·3×2 product per block instead of 5×5 products.

use nalgebra::{Matrix3, Matrix3x2, SMatrix, Vector2, Vector3};

use super::{Disturbance, Linearisation, ReferenceWindow};
use crate::model::{VehicleParams, WheelSpeeds, wrap_angle};

/// 5×5 augmented state matrix Ã_k.
pub type Matrix5 = SMatrix<f64, 5, 5>;
/// 5×2 augmented input matrix B̃_k.
pub type Matrix5x2 = SMatrix<f64, 5, 2>;
/// 3×5 block row Ψ_j of Ψ.
pub type Matrix3x5 = SMatrix<f64, 3, 5>;

/// Preallocated linearisation and prediction over one horizon.
#[derive(Debug, Clone)]
pub struct Prediction {
    np: usize,
    nc: usize,
    a: Vec<Matrix3<f64>>,
    b: Vec<Matrix3x2<f64>>,
    c: Vec<Vector3<f64>>,
    theta: Vec<Matrix3x2<f64>>,
    free: Vec<Vector3<f64>>,
}

impl Prediction {
    pub fn new(np: usize, nc: usize) -> Self {
        Self {
            np,
            nc,
            a: vec![Matrix3::identity(); np],
            b: vec![Matrix3x2::zeros(); np],
            c: vec![Vector3::zeros(); np],
            theta: vec![Matrix3x2::zeros(); np * nc],
            free: vec![Vector3::zeros(); np],
        }
    }

    pub fn np(&self) -> usize {
        self.np
    }

    pub fn nc(&self) -> usize {
        self.nc
    }

    /// Evaluates A_k, B_k (k = 0..Np−1) and the reference residuals c_k. The window must
    /// have been checked for length and finiteness.
    ///
    /// With a disturbance estimate the model is x(k+1) = f(x(k), S u(k)) + T c: wheel speeds
    /// scaled by the tracks' slip S = diag(1 + s_l, 1 + s_r) and the current's displacement T c.
    /// Linearised about (x_r, u_r): A_k at S u_r, B_k S, and the residual c_k gains
    /// f(x_r, S u_r) − f(x_r, u_r) + T c. A zero disturbance leaves every number unchanged.
    pub fn linearise(
        &mut self,
        vehicle: &VehicleParams,
        dt_s: f64,
        mode: Linearisation,
        feedforward_residual: bool,
        window: &ReferenceWindow,
        disturbance: &Disturbance,
    ) {
        let (kl, kr) = (1.0 + disturbance.slip_left, 1.0 + disturbance.slip_right);
        let scaled = |u: WheelSpeeds| WheelSpeeds::new(kl * u.left_rad_s, kr * u.right_rad_s);
        let drift = Vector3::new(
            dt_s * disturbance.current_east_mps,
            dt_s * disturbance.current_north_mps,
            0.0,
        );
        let active = !disturbance.is_zero();
        // Skid steering as an effective gauge (the yaw rate scales, the speed does not).
        let mut dv = *vehicle;
        dv.gauge_m = vehicle.gauge_m / (1.0 + disturbance.yaw_efficiency);
        let dv = &dv;
        for k in 0..self.np {
            let at = match mode {
                Linearisation::Ltv => k,
                Linearisation::Frozen => 0,
            };
            let j = dv.jacobians(window.poses[at], scaled(window.inputs[at + 1]), dt_s);
            self.a[k] = j.a;
            self.b[k] = j.b;
            self.b[k].column_mut(0).scale_mut(kl);
            self.b[k].column_mut(1).scale_mut(kr);
            let (p, u) = (window.poses[k], window.inputs[k + 1]);
            self.c[k] = if feedforward_residual {
                let next = dv.euler_step(p, scaled(u), dt_s);
                let r = window.poses[k + 1];
                Vector3::new(
                    next.x_m - r.x_m,
                    next.y_m - r.y_m,
                    wrap_angle(next.heading_rad - r.heading_rad),
                ) + drift
            } else if active {
                let (with, without) = (
                    dv.euler_step(p, scaled(u), dt_s),
                    vehicle.euler_step(p, u, dt_s),
                );
                Vector3::new(
                    with.x_m - without.x_m,
                    with.y_m - without.y_m,
                    with.heading_rad - without.heading_rad,
                ) + drift
            } else {
                Vector3::zeros()
            };
        }
    }

    /// Fills Θ from the current A_k, B_k.
    pub fn compute_theta(&mut self) {
        let (np, nc) = (self.np, self.nc);
        for i in 0..nc {
            for j in 1..=i.min(np) {
                self.theta[(j - 1) * nc + i] = Matrix3x2::zeros();
            }
            let mut g = self.b[i];
            self.theta[i * nc + i] = g;
            for j in (i + 2)..=np {
                g = self.a[j - 1] * g + self.b[j - 1];
                self.theta[(j - 1) * nc + i] = g;
            }
        }
    }

    /// Free response E_j = C̃ (Ψ-part) for ξ(t) = [x̃0; ũ_prev] with ΔŨ = 0, including
    /// the residual response (j = 1..Np).
    pub fn compute_free_response(&mut self, x_err: Vector3<f64>, u_err_prev: Vector2<f64>) {
        let mut e = x_err;
        for k in 0..self.np {
            e = self.a[k] * e + self.b[k] * u_err_prev + self.c[k];
            self.free[k] = e;
        }
    }

    /// Θ(j, i), j = 1..=Np, i = 0..Nc−1.
    #[inline]
    pub fn theta(&self, j: usize, i: usize) -> &Matrix3x2<f64> {
        &self.theta[(j - 1) * self.nc + i]
    }

    /// E_j, j = 1..=Np.
    #[inline]
    pub fn free(&self, j: usize) -> &Vector3<f64> {
        &self.free[j - 1]
    }

    #[inline]
    pub fn a(&self, k: usize) -> &Matrix3<f64> {
        &self.a[k]
    }

    #[inline]
    pub fn b(&self, k: usize) -> &Matrix3x2<f64> {
        &self.b[k]
    }

    #[inline]
    pub fn residual(&self, k: usize) -> &Vector3<f64> {
        &self.c[k]
    }

    /// Ã_k and B̃_k of step k.
    pub fn augmented(&self, k: usize) -> (Matrix5, Matrix5x2) {
        let mut at = Matrix5::identity();
        at.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.a[k]);
        at.fixed_view_mut::<3, 2>(0, 3).copy_from(&self.b[k]);
        let mut bt = Matrix5x2::zeros();
        bt.fixed_view_mut::<3, 2>(0, 0).copy_from(&self.b[k]);
        bt[(3, 0)] = 1.0;
        bt[(4, 1)] = 1.0;
        (at, bt)
    }

    /// Block rows Ψ_j = C̃ Ã_{j−1}⋯Ã_0 (j = 1..Np). Not used in the hot path (the free
    /// response is propagated directly); kept for inspection and tests.
    pub fn psi(&self) -> Vec<Matrix3x5> {
        let mut m = Matrix5::identity();
        (0..self.np)
            .map(|k| {
                m = self.augmented(k).0 * m;
                m.fixed_view::<3, 5>(0, 0).into_owned()
            })
            .collect()
    }

    /// Predicted error x̃(t+j) = E_j + Σ_i Θ(j,i) Δũ_i for a move sequence `du` (len Nc).
    pub fn predict_error(&self, j: usize, du: &[Vector2<f64>]) -> Vector3<f64> {
        let mut y = self.free[j - 1];
        for (i, d) in du.iter().enumerate().take(j.min(self.nc)) {
            y += self.theta(j, i) * d;
        }
        y
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::refgen::EulerReference;
    use crate::model::{Pose, WheelSpeeds};
    use nalgebra::SVector;

    fn window_data(offset: usize) -> EulerReference {
        let v = VehicleParams::default();
        EulerReference::straight_then_arc(&v, 5.0, 8.0, 1.0, 1.0, 0.0, offset + 30)
    }

    fn check_prediction(mode: Linearisation, feedforward: bool) {
        let v = VehicleParams::default();
        let (np, nc) = (12, 5);
        let mut r = window_data(0);
        // perturb the reference so it is not Euler-consistent (residuals non-zero)
        for (k, p) in r.poses.iter_mut().enumerate() {
            p.y_m += 0.01 * (k as f64).sin();
            p.heading_rad += 0.02 * (0.7 * k as f64).cos();
        }
        let w = r.window(3, np).unwrap();
        let mut p = Prediction::new(np, nc);
        p.linearise(&v, 1.0, mode, feedforward, &w, &Disturbance::default());
        p.compute_theta();
        let x0 = Vector3::new(0.3, -0.2, 0.05);
        let u0 = Vector2::new(0.2, -0.1);
        p.compute_free_response(x0, u0);
        let du: Vec<Vector2<f64>> = (0..nc)
            .map(|i| Vector2::new(0.1 * i as f64 - 0.2, 0.05 * (i as f64).cos()))
            .collect();
        // step the augmented model
        let mut xi = SVector::<f64, 5>::new(x0[0], x0[1], x0[2], u0[0], u0[1]);
        let psi = p.psi();
        let mut xi_free = xi;
        for k in 0..np {
            let (at, bt) = p.augmented(k);
            let d = if k < nc { du[k] } else { Vector2::zeros() };
            let mut cx = SVector::<f64, 5>::zeros();
            cx.fixed_rows_mut::<3>(0).copy_from(p.residual(k));
            xi = at * xi + bt * d + cx;
            xi_free = at * xi_free + cx;
            let j = k + 1;
            let y = p.predict_error(j, &du);
            let stepped = xi.fixed_rows::<3>(0).into_owned();
            assert!(
                (y - stepped).norm() < 1e-10,
                "{mode:?} j={j}: {y} vs {stepped}"
            );
            // Ψ ξ(t) + Θ ΔŨ + residual response
            let xi0 = SVector::<f64, 5>::new(x0[0], x0[1], x0[2], u0[0], u0[1]);
            let resid = xi_free.fixed_rows::<3>(0) - psi[k] * xi0;
            let mut y2 = psi[k] * xi0 + resid;
            for (i, d) in du.iter().enumerate().take(j.min(nc)) {
                y2 += p.theta(j, i) * d;
            }
            assert!((y2 - stepped).norm() < 1e-10);
            if !feedforward {
                assert!(
                    resid.norm() < 1e-12,
                    "no residual response without feedforward"
                );
            }
        }
        // Θ(j,i) = 0 for j <= i
        for i in 0..nc {
            for j in 1..=i {
                assert_eq!(*p.theta(j, i), Matrix3x2::zeros());
            }
        }
    }

    #[test]
    fn psi_theta_match_stepping_the_augmented_model_ltv() {
        check_prediction(Linearisation::Ltv, true);
        check_prediction(Linearisation::Ltv, false);
    }

    #[test]
    fn psi_theta_match_stepping_the_augmented_model_frozen() {
        check_prediction(Linearisation::Frozen, true);
        check_prediction(Linearisation::Frozen, false);
    }

    #[test]
    fn frozen_uses_the_current_point_and_ltv_each_point() {
        let v = VehicleParams::default();
        let r = window_data(0);
        let w = r.window(3, 10).unwrap();
        let mut ltv = Prediction::new(10, 5);
        ltv.linearise(
            &v,
            1.0,
            Linearisation::Ltv,
            false,
            &w,
            &Disturbance::default(),
        );
        let mut fr = Prediction::new(10, 5);
        fr.linearise(
            &v,
            1.0,
            Linearisation::Frozen,
            false,
            &w,
            &Disturbance::default(),
        );
        let j0 = v.jacobians(w.poses[0], w.inputs[1], 1.0);
        let j9 = v.jacobians(w.poses[9], w.inputs[10], 1.0);
        for k in 0..10 {
            assert_eq!(*fr.a(k), j0.a);
        }
        assert_eq!(*ltv.a(9), j9.a);
        assert_eq!(*ltv.b(9), j9.b);
        assert!((ltv.a(9) - fr.a(9)).norm() > 1e-3, "the window turns");
    }

    #[test]
    fn euler_consistent_reference_has_zero_residual() {
        let v = VehicleParams::default();
        let r = window_data(0);
        let w = r.window(0, 20).unwrap();
        let mut p = Prediction::new(20, 5);
        p.linearise(
            &v,
            1.0,
            Linearisation::Ltv,
            true,
            &w,
            &Disturbance::default(),
        );
        for k in 0..20 {
            assert!(p.residual(k).norm() < 1e-12, "k={k}: {}", p.residual(k));
        }
        let _ = (Pose::default(), WheelSpeeds::ZERO);
    }

    /// On the reference itself (zero error, u = u_r), one predicted step must equal the
    /// disturbed nonlinear model: the Euler step at slip-scaled wheel speeds plus T·current.
    #[test]
    fn disturbance_enters_as_scaled_inputs_and_drift() {
        let v = VehicleParams::default();
        let r = window_data(0);
        let w = r.window(0, 20).unwrap();
        let d = Disturbance {
            current_east_mps: 0.03,
            current_north_mps: -0.05,
            slip_left: -0.04,
            slip_right: 0.02,
            yaw_efficiency: 0.0,
        };
        for ff in [true, false] {
            let (mut plain, mut dist) = (Prediction::new(20, 5), Prediction::new(20, 5));
            plain.linearise(&v, 1.0, Linearisation::Ltv, ff, &w, &Disturbance::default());
            dist.linearise(&v, 1.0, Linearisation::Ltv, ff, &w, &d);
            for k in 0..20 {
                let (p, u) = (w.poses[k], w.inputs[k + 1]);
                let scaled = WheelSpeeds::new(0.96 * u.left_rad_s, 1.02 * u.right_rad_s);
                let a = v.euler_step(p, scaled, 1.0);
                let b = v.euler_step(p, u, 1.0);
                let want = Vector3::new(
                    a.x_m - b.x_m + 0.03,
                    a.y_m - b.y_m - 0.05,
                    a.heading_rad - b.heading_rad,
                );
                let got = dist.residual(k) - plain.residual(k);
                assert!(
                    (got - want).norm() < 1e-12,
                    "k={k} ff={ff}: {got} vs {want}"
                );
                // B scales with the slip, column by column.
                let bl = plain.b(k).column(0) * 0.96;
                assert!((dist.b(k).column(0) - bl).norm() < 1e-9);
            }
        }
    }
}
