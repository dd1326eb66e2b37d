//! Vehicle kinematics of the paper (Eq. 1–3, 23): parameters, body rates, Euler step, Jacobians, curvature.
//!
//! Convention: ω1 / `left` is the left drive wheel, ω2 / `right` the right one; a positive
//! yaw rate turns the vehicle counter-clockwise (to the left), so the right track runs faster.

use nalgebra::{Matrix3, Matrix3x2};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Errors from validating vehicle parameters.
#[derive(Debug, Error, PartialEq)]
pub enum ModelError {
    #[error("vehicle.{field} = {value} is out of range; allowed {allowed}")]
    OutOfRange {
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
}

/// Geometry and limits of the vehicle (paper Table 1; the track gauge is not in the paper).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleParams {
    /// Drive-wheel (sprocket) radius r.
    pub wheel_radius_m: f64,
    /// Track gauge B, centre to centre of the two tracks.
    pub gauge_m: f64,
    /// Top speed of the vehicle over ground.
    pub max_speed_mps: f64,
    /// Body length (used for clearance and plots).
    pub length_m: f64,
    /// Body width (used to inflate obstacles).
    pub width_m: f64,
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self {
            wheel_radius_m: 0.3,
            gauge_m: 3.6,
            max_speed_mps: 1.5,
            length_m: 8.8,
            width_m: 4.8,
        }
    }
}

impl VehicleParams {
    /// Checks every field is finite and physically plausible.
    pub fn validate(&self) -> Result<(), ModelError> {
        check(
            "wheel_radius_m",
            self.wheel_radius_m,
            0.01,
            5.0,
            "0.01..=5.0 m",
        )?;
        check("gauge_m", self.gauge_m, 0.1, 20.0, "0.1..=20.0 m")?;
        check(
            "max_speed_mps",
            self.max_speed_mps,
            0.01,
            10.0,
            "0.01..=10.0 m/s",
        )?;
        check("length_m", self.length_m, 0.1, 100.0, "0.1..=100.0 m")?;
        check("width_m", self.width_m, 0.1, 100.0, "0.1..=100.0 m")?;
        Ok(())
    }

    /// Largest nominal wheel speed, v_max / r.
    pub fn max_wheel_speed_rad_s(&self) -> f64 {
        self.max_speed_mps / self.wheel_radius_m
    }

    /// Eq. (1): forward speed and yaw rate from wheel speeds (nominal, no slip).
    pub fn body_rates(&self, w: WheelSpeeds) -> BodyRates {
        let r = self.wheel_radius_m;
        BodyRates {
            speed_mps: r * (w.left_rad_s + w.right_rad_s) / 2.0,
            yaw_rate_rad_s: r * (w.right_rad_s - w.left_rad_s) / self.gauge_m,
        }
    }

    /// Inverse of [`Self::body_rates`].
    pub fn wheel_speeds(&self, b: BodyRates) -> WheelSpeeds {
        let r = self.wheel_radius_m;
        let half = b.yaw_rate_rad_s * self.gauge_m / 2.0;
        WheelSpeeds {
            left_rad_s: (b.speed_mps - half) / r,
            right_rad_s: (b.speed_mps + half) / r,
        }
    }

    /// Body rates from the two track speeds over ground (after slip / correction).
    pub fn body_rates_from_tracks(&self, left_mps: f64, right_mps: f64) -> BodyRates {
        BodyRates {
            speed_mps: (left_mps + right_mps) / 2.0,
            yaw_rate_rad_s: (right_mps - left_mps) / self.gauge_m,
        }
    }

    /// Eq. (3), forward Euler over `dt_s` of the nominal model.
    pub fn euler_step(&self, p: Pose, w: WheelSpeeds, dt_s: f64) -> Pose {
        euler_step_rates(p, self.body_rates(w), dt_s)
    }

    /// Jacobians A_k, B_k of the Euler step about (pose_ref, u_ref) (Eq. 3).
    pub fn jacobians(&self, pose_ref: Pose, u_ref: WheelSpeeds, dt_s: f64) -> Jacobians {
        let r = self.wheel_radius_m;
        let v_r = self.body_rates(u_ref).speed_mps;
        let (s, c) = pose_ref.heading_rad.sin_cos();
        let t = dt_s;
        let a = Matrix3::new(1.0, 0.0, -t * v_r * s, 0.0, 1.0, t * v_r * c, 0.0, 0.0, 1.0);
        let h = t * r / 2.0;
        let g = r * t / self.gauge_m;
        let b = Matrix3x2::new(h * c, h * c, h * s, h * s, -g, g);
        Jacobians { a, b }
    }

    /// Eq. (23): path curvature κ = φ̇ / v; `None` when the vehicle does not move forward or back.
    pub fn curvature(&self, w: WheelSpeeds) -> Option<f64> {
        let b = self.body_rates(w);
        (b.speed_mps.abs() > 1e-12).then(|| b.yaw_rate_rad_s / b.speed_mps)
    }
}

fn check(
    field: &'static str,
    value: f64,
    lo: f64,
    hi: f64,
    allowed: &'static str,
) -> Result<(), ModelError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(ModelError::OutOfRange {
            field,
            value,
            allowed,
        })
    }
}

/// Forward Euler of the unicycle with given body rates.
pub fn euler_step_rates(p: Pose, b: BodyRates, dt_s: f64) -> Pose {
    let (s, c) = p.heading_rad.sin_cos();
    Pose {
        x_m: p.x_m + dt_s * b.speed_mps * c,
        y_m: p.y_m + dt_s * b.speed_mps * s,
        heading_rad: p.heading_rad + dt_s * b.yaw_rate_rad_s,
    }
}

/// Planar pose in the local metric frame: x east, y north, heading counter-clockwise from east.
/// Heading is kept unwrapped where continuity matters (references); use [`wrap_angle`] to compare.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    pub x_m: f64,
    pub y_m: f64,
    pub heading_rad: f64,
}

impl Pose {
    pub fn new(x_m: f64, y_m: f64, heading_rad: f64) -> Self {
        Self {
            x_m,
            y_m,
            heading_rad,
        }
    }

    /// Euclidean distance between the positions of two poses.
    pub fn distance_to(&self, o: &Pose) -> f64 {
        (self.x_m - o.x_m).hypot(self.y_m - o.y_m)
    }

    /// Error of `self` relative to `reference`, split along the reference heading:
    /// (longitudinal, lateral); lateral is positive to the left of the reference.
    pub fn along_cross_error(&self, reference: &Pose) -> (f64, f64) {
        let (s, c) = reference.heading_rad.sin_cos();
        let dx = self.x_m - reference.x_m;
        let dy = self.y_m - reference.y_m;
        (c * dx + s * dy, -s * dx + c * dy)
    }

    pub fn is_finite(&self) -> bool {
        self.x_m.is_finite() && self.y_m.is_finite() && self.heading_rad.is_finite()
    }
}

/// Left/right drive-wheel angular speeds (ω1, ω2).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct WheelSpeeds {
    pub left_rad_s: f64,
    pub right_rad_s: f64,
}

impl WheelSpeeds {
    pub const ZERO: WheelSpeeds = WheelSpeeds {
        left_rad_s: 0.0,
        right_rad_s: 0.0,
    };

    pub fn new(left_rad_s: f64, right_rad_s: f64) -> Self {
        Self {
            left_rad_s,
            right_rad_s,
        }
    }

    pub fn is_finite(&self) -> bool {
        self.left_rad_s.is_finite() && self.right_rad_s.is_finite()
    }
}

/// Forward speed over ground and yaw rate.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct BodyRates {
    pub speed_mps: f64,
    pub yaw_rate_rad_s: f64,
}

/// Linearisation of the Euler step: X̃(k+1) = A X̃(k) + B Ũ(k).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jacobians {
    pub a: Matrix3<f64>,
    pub b: Matrix3x2<f64>,
}

/// Wraps an angle to (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut w = (a + std::f64::consts::PI).rem_euclid(two_pi) - std::f64::consts::PI;
    if w <= -std::f64::consts::PI {
        w += two_pi;
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> VehicleParams {
        VehicleParams::default()
    }

    #[test]
    fn body_rates_round_trip() {
        let p = params();
        let w = WheelSpeeds::new(2.5, 4.0);
        let b = p.body_rates(w);
        assert!((b.speed_mps - 0.3 * 6.5 / 2.0).abs() < 1e-15);
        assert!((b.yaw_rate_rad_s - 0.3 * 1.5 / 3.6).abs() < 1e-15);
        let back = p.wheel_speeds(b);
        assert!((back.left_rad_s - 2.5).abs() < 1e-12 && (back.right_rad_s - 4.0).abs() < 1e-12);
    }

    #[test]
    fn jacobians_match_finite_differences() {
        let p = params();
        let dt = 0.7;
        for &(phi, ul, ur) in &[(0.3, 3.0, 3.5), (-2.0, 1.0, -0.5), (3.1, 4.9, 4.0)] {
            let x0 = Pose::new(1.0, -2.0, phi);
            let u0 = WheelSpeeds::new(ul, ur);
            let j = p.jacobians(x0, u0, dt);
            let h = 1e-6;
            let f = |x: Pose, u: WheelSpeeds| {
                let n = p.euler_step(x, u, dt);
                [n.x_m, n.y_m, n.heading_rad]
            };
            for col in 0..3 {
                let mut xp = x0;
                let mut xm = x0;
                match col {
                    0 => {
                        xp.x_m += h;
                        xm.x_m -= h
                    }
                    1 => {
                        xp.y_m += h;
                        xm.y_m -= h
                    }
                    _ => {
                        xp.heading_rad += h;
                        xm.heading_rad -= h
                    }
                }
                let (fp, fm) = (f(xp, u0), f(xm, u0));
                for row in 0..3 {
                    let fd = (fp[row] - fm[row]) / (2.0 * h);
                    assert!((fd - j.a[(row, col)]).abs() < 1e-7, "A[{row},{col}]");
                }
            }
            for col in 0..2 {
                let mut up = u0;
                let mut um = u0;
                if col == 0 {
                    up.left_rad_s += h;
                    um.left_rad_s -= h;
                } else {
                    up.right_rad_s += h;
                    um.right_rad_s -= h;
                }
                let (fp, fm) = (f(x0, up), f(x0, um));
                for row in 0..3 {
                    let fd = (fp[row] - fm[row]) / (2.0 * h);
                    assert!((fd - j.b[(row, col)]).abs() < 1e-7, "B[{row},{col}]");
                }
            }
        }
    }

    #[test]
    fn curvature_of_a_turn() {
        let p = params();
        // Radius 10 m at 1 m/s: yaw rate 0.1 rad/s.
        let w = p.wheel_speeds(BodyRates {
            speed_mps: 1.0,
            yaw_rate_rad_s: 0.1,
        });
        let k = p.curvature(w).unwrap();
        assert!((k - 0.1).abs() < 1e-12);
        // Eq. (23) written with wheel speeds.
        let k23 =
            2.0 * (w.right_rad_s - w.left_rad_s) / (p.gauge_m * (w.left_rad_s + w.right_rad_s));
        assert!((k - k23).abs() < 1e-12);
        assert_eq!(p.curvature(WheelSpeeds::new(1.0, -1.0)), None);
    }

    #[test]
    fn along_cross_error_signs() {
        let r = Pose::new(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let (lon, lat) = Pose::new(-1.0, 2.0, 0.0).along_cross_error(&r);
        assert!((lon - 2.0).abs() < 1e-12 && (lat - 1.0).abs() < 1e-12);
    }

    #[test]
    fn validation_names_the_field() {
        let p = VehicleParams {
            gauge_m: -1.0,
            ..params()
        };
        let e = p.validate().unwrap_err().to_string();
        assert!(e.contains("gauge_m") && e.contains("0.1..=20.0"), "{e}");
        assert!(params().validate().is_ok());
    }

    #[test]
    fn wrap_angle_range() {
        for a in [-10.0, -3.2, 0.0, 3.2, 7.0, std::f64::consts::PI] {
            let w = wrap_angle(a);
            assert!(w > -std::f64::consts::PI && w <= std::f64::consts::PI);
            assert!(
                ((a - w) / std::f64::consts::TAU).fract().abs() < 1e-9
                    || ((a - w) / std::f64::consts::TAU).fract().abs() > 1.0 - 1e-9
            );
        }
    }
}
