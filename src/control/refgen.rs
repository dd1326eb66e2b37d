//! Euler-consistent reference trajectories sampled along lines and arcs (for tests,
//! benches and the built-in scenarios): poses at s = v·T·k, heading = chord direction,
//! u_r such that one Euler step of the nominal model maps pose k exactly onto pose k+1.

use super::ReferenceWindow;
use crate::model::{BodyRates, Pose, VehicleParams, WheelSpeeds};

/// One piece of a planar path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Segment {
    Straight {
        length_m: f64,
    },
    /// Constant-curvature arc; positive `angle_rad` turns left (counter-clockwise).
    Arc {
        radius_m: f64,
        angle_rad: f64,
    },
}

impl Segment {
    fn length_m(&self) -> f64 {
        match *self {
            Segment::Straight { length_m } => length_m,
            Segment::Arc {
                radius_m,
                angle_rad,
            } => radius_m * angle_rad.abs(),
        }
    }
}

/// Position at arc length `s` along `segments` starting at (0,0) with heading `h0`;
/// beyond the end the last heading is continued straight.
pub fn path_point(segments: &[Segment], h0: f64, mut s: f64) -> (f64, f64) {
    let (mut x, mut y, mut h) = (0.0, 0.0, h0);
    for seg in segments {
        let len = seg.length_m();
        let d = s.min(len);
        match *seg {
            Segment::Straight { .. } => {
                x += d * h.cos();
                y += d * h.sin();
            }
            Segment::Arc {
                radius_m,
                angle_rad,
            } => {
                let sign = angle_rad.signum();
                let dh = sign * d / radius_m;
                // chord of the arc travelled so far
                let chord = 2.0 * radius_m * (dh / 2.0).sin().abs();
                x += chord * (h + dh / 2.0).cos();
                y += chord * (h + dh / 2.0).sin();
                h += dh;
            }
        }
        s -= d;
        if s <= 0.0 {
            return (x, y);
        }
    }
    (x + s * h.cos(), y + s * h.sin())
}

/// A sampled reference: `poses[k]` = x_r(k), `inputs_ext[k]` = u_r(k − 1) (so that a
/// window starting at k is `poses[k..]`, `inputs_ext[k..]`); u_r(−1) = u_r(0).
#[derive(Debug, Clone, PartialEq)]
pub struct EulerReference {
    pub poses: Vec<Pose>,
    pub inputs_ext: Vec<WheelSpeeds>,
    pub dt_s: f64,
}

impl EulerReference {
    /// Makes the chord-heading, Euler-consistent reference through `points`.
    pub fn from_points(vehicle: &VehicleParams, points: &[(f64, f64)], dt_s: f64) -> Self {
        let n = points.len();
        let mut poses = Vec::with_capacity(n);
        let mut prev_h: Option<f64> = None;
        for k in 0..n {
            let h = if k + 1 < n {
                let (dx, dy) = (points[k + 1].0 - points[k].0, points[k + 1].1 - points[k].1);
                let raw = dy.atan2(dx);
                match prev_h {
                    // unwrap against the previous heading
                    Some(p) => p + crate::model::wrap_angle(raw - p),
                    None => raw,
                }
            } else {
                prev_h.unwrap_or(0.0)
            };
            prev_h = Some(h);
            poses.push(Pose::new(points[k].0, points[k].1, h));
        }
        let mut inputs = Vec::with_capacity(n);
        for k in 0..n {
            let u = if k + 1 < n {
                let chord = poses[k].distance_to(&poses[k + 1]);
                vehicle.wheel_speeds(BodyRates {
                    speed_mps: chord / dt_s,
                    yaw_rate_rad_s: (poses[k + 1].heading_rad - poses[k].heading_rad) / dt_s,
                })
            } else {
                inputs.last().copied().unwrap_or(WheelSpeeds::ZERO)
            };
            inputs.push(u);
        }
        let mut inputs_ext = Vec::with_capacity(n + 1);
        inputs_ext.push(inputs.first().copied().unwrap_or(WheelSpeeds::ZERO));
        inputs_ext.extend_from_slice(&inputs);
        Self {
            poses,
            inputs_ext,
            dt_s,
        }
    }

    /// Samples `segments` at s = v·T·k, k = 0..n_points.
    pub fn along(
        vehicle: &VehicleParams,
        segments: &[Segment],
        h0: f64,
        speed_mps: f64,
        dt_s: f64,
        n_points: usize,
    ) -> Self {
        let pts: Vec<(f64, f64)> = (0..n_points)
            .map(|k| path_point(segments, h0, speed_mps * dt_s * k as f64))
            .collect();
        Self::from_points(vehicle, &pts, dt_s)
    }

    /// A straight of `straight_m` then a left arc of `radius_m` (continued as needed).
    pub fn straight_then_arc(
        vehicle: &VehicleParams,
        straight_m: f64,
        radius_m: f64,
        speed_mps: f64,
        dt_s: f64,
        h0: f64,
        n_points: usize,
    ) -> Self {
        let segs = [
            Segment::Straight {
                length_m: straight_m,
            },
            Segment::Arc {
                radius_m,
                angle_rad: std::f64::consts::TAU,
            },
        ];
        Self::along(vehicle, &segs, h0, speed_mps, dt_s, n_points)
    }

    /// Case 1 (scenarios/case1.toml): 34 m east, 180° left turn of radius 10 m, 34 m west (+ `extra_m`).
    pub fn case1(vehicle: &VehicleParams, speed_mps: f64, dt_s: f64, extra_m: f64) -> Self {
        let segs = [
            Segment::Straight { length_m: 34.0 },
            Segment::Arc {
                radius_m: 10.0,
                angle_rad: std::f64::consts::PI,
            },
            Segment::Straight {
                length_m: 34.0 + extra_m,
            },
        ];
        let total = 68.0 + extra_m + 10.0 * std::f64::consts::PI;
        let n = (total / (speed_mps * dt_s)).floor() as usize + 1;
        Self::along(vehicle, &segs, 0.0, speed_mps, dt_s, n)
    }

    pub fn len(&self) -> usize {
        self.poses.len()
    }

    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Window starting at step k for horizon np, if the reference is long enough.
    pub fn window(&self, k: usize, np: usize) -> Option<ReferenceWindow<'_>> {
        (k + np < self.poses.len()).then(|| ReferenceWindow {
            poses: &self.poses[k..=k + np],
            inputs: &self.inputs_ext[k..=k + np],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_is_euler_consistent_through_the_turn() {
        let v = VehicleParams::default();
        let r = EulerReference::case1(&v, 1.0, 1.0, 0.0);
        assert_eq!(r.len(), 100);
        for k in 0..r.len() - 1 {
            let next = v.euler_step(r.poses[k], r.inputs_ext[k + 1], 1.0);
            assert!(next.distance_to(&r.poses[k + 1]) < 1e-9, "k={k}");
            assert!((next.heading_rad - r.poses[k + 1].heading_rad).abs() < 1e-12);
        }
        // 1 m/s everywhere (chords of a 10 m arc are 0.04 % shorter than the arc)
        for u in &r.inputs_ext[..99] {
            let b = v.body_rates(*u);
            assert!((b.speed_mps - 1.0).abs() < 1e-3, "{b:?}");
        }
        // after the 180° turn the heading is π and the lane is 20 m north
        let last = r.poses[98];
        assert!((last.heading_rad - std::f64::consts::PI).abs() < 1e-9);
        assert!((last.y_m - 20.0).abs() < 1e-9, "{last:?}");
        assert!(r.window(89, 10).is_some() && r.window(90, 10).is_none());
    }

    #[test]
    fn arc_points_lie_on_the_circle() {
        let segs = [Segment::Arc {
            radius_m: 5.0,
            angle_rad: -1.0,
        }];
        for s in [0.5, 2.0, 4.9] {
            let (x, y) = path_point(&segs, 0.0, s);
            // right turn from heading 0: centre at (0, -5)
            assert!(((x * x + (y + 5.0) * (y + 5.0)).sqrt() - 5.0).abs() < 1e-12);
        }
    }
}
