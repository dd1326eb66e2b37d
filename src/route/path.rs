//! Geometric routes made of line and arc segments, and the time-sampled reference the MPC tracks.

use crate::model::{Pose, VehicleParams, WheelSpeeds};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Most segments a route may have (a lawnmower of 25 000 lanes).
pub const MAX_SEGMENTS: usize = 100_000;
/// Longest route: 4.6 days at 0.5 m/s, as many cycles as a mission may have at 0.1 s
/// (`scenario::MAX_CYCLES`); planning and sampling work grows with the length.
pub const MAX_ROUTE_M: f64 = 200_000.0;

/// Errors from building a route or its reference.
#[derive(Debug, Error, PartialEq)]
pub enum RouteError {
    #[error("route segment {index}: {field} = {value} is out of range; allowed {allowed}")]
    BadSegment {
        index: usize,
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
    #[error("route has no segments")]
    Empty,
    #[error("route has {segments} segments; allowed at most {max}", max = MAX_SEGMENTS)]
    TooManySegments { segments: usize },
    #[error("route is {length_m} m long; allowed at most {max} m", max = MAX_ROUTE_M)]
    TooLong { length_m: f64 },
    #[error("reference {field} = {value} is out of range; allowed {allowed}")]
    BadReference {
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
}

/// One piece of a route. Arcs turn left (counter-clockwise) for a positive angle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Segment {
    Line { length_m: f64 },
    Arc { radius_m: f64, angle_deg: f64 },
}

impl Segment {
    pub fn length_m(&self) -> f64 {
        match *self {
            Segment::Line { length_m } => length_m,
            Segment::Arc {
                radius_m,
                angle_deg,
            } => radius_m * angle_deg.to_radians().abs(),
        }
    }

    /// Pose reached after travelling `s` (0..=length) along the segment from `start`.
    /// The pose `s` along this segment when it starts at `start`.
    pub fn advance_from(&self, start: Pose, s: f64) -> Pose {
        self.advance(start, s)
    }

    fn advance(&self, start: Pose, s: f64) -> Pose {
        match *self {
            Segment::Line { .. } => {
                let (sn, cs) = start.heading_rad.sin_cos();
                Pose::new(start.x_m + s * cs, start.y_m + s * sn, start.heading_rad)
            }
            Segment::Arc {
                radius_m,
                angle_deg,
            } => {
                let dir = angle_deg.signum();
                let dphi = dir * s / radius_m;
                let (s0, c0) = start.heading_rad.sin_cos();
                let (s1, c1) = (start.heading_rad + dphi).sin_cos();
                // Centre lies radius_m to the left (dir > 0) or right of the start pose.
                Pose::new(
                    start.x_m + dir * radius_m * (s1 - s0),
                    start.y_m - dir * radius_m * (c1 - c0),
                    start.heading_rad + dphi,
                )
            }
        }
    }

    /// Curvature of the segment (1/m, positive to the left).
    pub fn curvature(&self) -> f64 {
        match *self {
            Segment::Line { .. } => 0.0,
            Segment::Arc {
                radius_m,
                angle_deg,
            } => angle_deg.signum() / radius_m,
        }
    }
}

/// A route: a start pose and a chain of segments. Past its end it continues straight on,
/// so a prediction horizon reaching beyond the last point stays defined.
#[derive(Debug, Clone, PartialEq)]
pub struct Path {
    start: Pose,
    segments: Vec<Segment>,
    /// Arc length at the start of each segment, plus the total at the end.
    cumulative_m: Vec<f64>,
    /// Pose at the start of each segment, plus the end pose.
    knots: Vec<Pose>,
}

impl Path {
    pub fn new(start: Pose, segments: Vec<Segment>) -> Result<Self, RouteError> {
        if segments.is_empty() {
            return Err(RouteError::Empty);
        }
        if segments.len() > MAX_SEGMENTS {
            return Err(RouteError::TooManySegments {
                segments: segments.len(),
            });
        }
        if !start.is_finite() {
            return Err(RouteError::BadReference {
                field: "start",
                value: f64::NAN,
                allowed: "finite coordinates",
            });
        }
        for (index, seg) in segments.iter().enumerate() {
            match *seg {
                Segment::Line { length_m } => {
                    if !(length_m.is_finite() && length_m > 0.0 && length_m <= 1e6) {
                        return Err(RouteError::BadSegment {
                            index,
                            field: "length_m",
                            value: length_m,
                            allowed: "0 < length_m <= 1e6",
                        });
                    }
                }
                Segment::Arc {
                    radius_m,
                    angle_deg,
                } => {
                    if !(radius_m.is_finite() && (0.5..=1e5).contains(&radius_m)) {
                        return Err(RouteError::BadSegment {
                            index,
                            field: "radius_m",
                            value: radius_m,
                            allowed: "0.5 <= radius_m <= 1e5",
                        });
                    }
                    if !(angle_deg.is_finite() && angle_deg != 0.0 && angle_deg.abs() <= 360.0) {
                        return Err(RouteError::BadSegment {
                            index,
                            field: "angle_deg",
                            value: angle_deg,
                            allowed: "0 < |angle_deg| <= 360",
                        });
                    }
                }
            }
        }
        let mut cumulative_m = Vec::with_capacity(segments.len() + 1);
        let mut knots = Vec::with_capacity(segments.len() + 1);
        let (mut s, mut p) = (0.0, start);
        for seg in &segments {
            cumulative_m.push(s);
            knots.push(p);
            p = seg.advance(p, seg.length_m());
            s += seg.length_m();
        }
        cumulative_m.push(s);
        knots.push(p);
        if s > MAX_ROUTE_M {
            return Err(RouteError::TooLong { length_m: s });
        }
        Ok(Self {
            start,
            segments,
            cumulative_m,
            knots,
        })
    }

    pub fn start(&self) -> Pose {
        self.start
    }

    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    pub fn length_m(&self) -> f64 {
        *self.cumulative_m.last().unwrap_or(&0.0)
    }

    pub fn end(&self) -> Pose {
        *self.knots.last().unwrap_or(&self.start)
    }

    /// Pose at arc length `s` (clamped at 0; straight continuation beyond the end).
    pub fn pose_at(&self, s: f64) -> Pose {
        let s = s.max(0.0);
        let total = self.length_m();
        if s >= total {
            return Segment::Line { length_m: 1.0 }.advance(self.end(), s - total);
        }
        // Segments are few: a partition point search keeps long lawnmower routes cheap.
        let i = self.cumulative_m.partition_point(|&c| c <= s) - 1;
        self.segments[i].advance(self.knots[i], s - self.cumulative_m[i])
    }

    /// The cycle at which each segment ends when the route is driven `step_m` per cycle
    /// (ascending, capped at `cycles`, repeats merged; the last is the route's end).
    /// Arc length at the end of each segment (ascending; the last is the route's length).
    pub fn segment_ends_m(&self) -> &[f64] {
        &self.cumulative_m[1..]
    }

    pub fn segment_end_cycles(&self, step_m: f64, cycles: usize) -> Vec<usize> {
        let mut ends: Vec<usize> = self.cumulative_m[1..]
            .iter()
            .map(|&s_m| ((s_m / step_m).ceil() as usize).min(cycles))
            .collect();
        ends.dedup();
        ends
    }

    /// Curvature at arc length `s`.
    pub fn curvature_at(&self, s: f64) -> f64 {
        if s >= self.length_m() || s < 0.0 {
            return 0.0;
        }
        let i = self.cumulative_m.partition_point(|&c| c <= s) - 1;
        self.segments[i].curvature()
    }
}

/// The time-sampled reference trajectory: poses x_r(k) at t = kT and nominal wheel speeds u_r(k)
/// chosen so that the reference is exactly consistent with the Euler model,
/// x_r(k+1) = x_r(k) + T f(x_r(k), u_r(k)) — the linearisation error of the MPC is then zero on it.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    period_s: f64,
    poses: Vec<Pose>,
    /// `shifted_inputs[i]` = u_r(i − 1), with u_r(−1) := u_r(0), so that a window starting at k
    /// is one contiguous slice.
    shifted_inputs: Vec<WheelSpeeds>,
    cycles: usize,
}

impl Reference {
    /// Samples `path` at s_k = v·T·k for k = 0..cycles + pad (pad ≥ the prediction horizon).
    pub fn sample(
        path: &Path,
        vehicle: &VehicleParams,
        speed_mps: f64,
        period_s: f64,
        cycles: usize,
        pad: usize,
    ) -> Result<Self, RouteError> {
        Self::sample_profile(path, vehicle, speed_mps, period_s, cycles, pad, None)
    }

    /// As [`Self::sample`] for a vehicle at rest: the speed ramps up from zero at `accel_mps2`
    /// to `speed_mps` (s_k = a·t²/2 until then), so that the reference asks for no more than
    /// the vehicle can do while it gets going, in a turn as well as on a straight.
    pub fn sample_from_rest(
        path: &Path,
        vehicle: &VehicleParams,
        speed_mps: f64,
        period_s: f64,
        cycles: usize,
        pad: usize,
        accel_mps2: f64,
    ) -> Result<Self, RouteError> {
        if !(accel_mps2.is_finite() && accel_mps2 > 0.0) {
            return Err(RouteError::BadReference {
                field: "accel_mps2",
                value: accel_mps2,
                allowed: "> 0",
            });
        }
        Self::sample_profile(
            path,
            vehicle,
            speed_mps,
            period_s,
            cycles,
            pad,
            Some(accel_mps2),
        )
    }

    fn sample_profile(
        path: &Path,
        vehicle: &VehicleParams,
        speed_mps: f64,
        period_s: f64,
        cycles: usize,
        pad: usize,
        accel_mps2: Option<f64>,
    ) -> Result<Self, RouteError> {
        if !(speed_mps.is_finite() && speed_mps > 0.0 && speed_mps <= vehicle.max_speed_mps) {
            return Err(RouteError::BadReference {
                field: "speed_mps",
                value: speed_mps,
                allowed: "0 < speed_mps <= vehicle.max_speed_mps",
            });
        }
        if !(period_s.is_finite() && period_s > 0.0) {
            return Err(RouteError::BadReference {
                field: "period_s",
                value: period_s,
                allowed: "> 0",
            });
        }
        let n = cycles + pad + 1;
        let arc = |k: usize| {
            let t = period_s * k as f64;
            match accel_mps2 {
                Some(a) if t * a < speed_mps => 0.5 * a * t * t,
                Some(a) => {
                    let ramp_s = speed_mps / a;
                    0.5 * speed_mps * ramp_s + speed_mps * (t - ramp_s)
                }
                None => speed_mps * period_s * k as f64,
            }
        };
        let pts: Vec<Pose> = (0..=n).map(|k| path.pose_at(arc(k))).collect();
        let mut poses = Vec::with_capacity(n);
        let mut prev_heading = path.start().heading_rad;
        for w in pts.windows(2) {
            let chord = (w[1].y_m - w[0].y_m).atan2(w[1].x_m - w[0].x_m);
            // Unwrap against the previous sample so the heading is continuous.
            let heading = prev_heading + crate::model::wrap_angle(chord - prev_heading);
            prev_heading = heading;
            poses.push(Pose::new(w[0].x_m, w[0].y_m, heading));
        }
        let mut inputs = Vec::with_capacity(n);
        for k in 0..n {
            let v = pts[k].distance_to(&pts[k + 1]) / period_s;
            let yaw = if k + 1 < n {
                (poses[k + 1].heading_rad - poses[k].heading_rad) / period_s
            } else {
                0.0
            };
            inputs.push(vehicle.wheel_speeds(crate::model::BodyRates {
                speed_mps: v,
                yaw_rate_rad_s: yaw,
            }));
        }
        let mut shifted_inputs = Vec::with_capacity(n + 1);
        shifted_inputs.push(inputs[0]);
        shifted_inputs.extend_from_slice(&inputs);
        Ok(Self {
            period_s,
            poses,
            shifted_inputs,
            cycles,
        })
    }

    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    /// Number of control cycles the reference was built for.
    pub fn cycles(&self) -> usize {
        self.cycles
    }

    /// Number of samples available (cycles + padding).
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// x_r(k), clamped to the last sample.
    pub fn pose(&self, k: usize) -> Pose {
        self.poses[k.min(self.poses.len() - 1)]
    }

    /// u_r(k), clamped to the last sample.
    pub fn input(&self, k: usize) -> WheelSpeeds {
        self.shifted_inputs[(k + 1).min(self.shifted_inputs.len() - 1)]
    }

    pub fn poses(&self) -> &[Pose] {
        &self.poses
    }

    /// The window the MPC needs at cycle k: poses x_r(k..=k+np) and inputs u_r(k−1..=k+np−1).
    /// `None` when the padding does not cover the horizon.
    pub fn window(&self, k: usize, np: usize) -> Option<(&[Pose], &[WheelSpeeds])> {
        let end = k.checked_add(np + 1)?;
        if end > self.poses.len() {
            return None;
        }
        Some((&self.poses[k..end], &self.shifted_inputs[k..end]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn case1() -> Path {
        Path::new(
            Pose::default(),
            vec![
                Segment::Line { length_m: 34.0 },
                Segment::Arc {
                    radius_m: 10.0,
                    angle_deg: 180.0,
                },
                Segment::Line { length_m: 34.0 },
            ],
        )
        .unwrap()
    }

    #[test]
    fn case1_geometry() {
        let p = case1();
        assert!((p.length_m() - (68.0 + 10.0 * std::f64::consts::PI)).abs() < 1e-12);
        let mid = p.pose_at(34.0 + 5.0 * std::f64::consts::PI);
        assert!((mid.x_m - 44.0).abs() < 1e-12 && (mid.y_m - 10.0).abs() < 1e-12);
        let end_arc = p.pose_at(34.0 + 10.0 * std::f64::consts::PI);
        assert!((end_arc.x_m - 34.0).abs() < 1e-9 && (end_arc.y_m - 20.0).abs() < 1e-9);
        let e = p.end();
        assert!(e.x_m.abs() < 1e-9 && (e.y_m - 20.0).abs() < 1e-9);
        // Straight continuation past the end.
        let beyond = p.pose_at(p.length_m() + 3.0);
        assert!((beyond.x_m + 3.0).abs() < 1e-9);
        assert!((p.curvature_at(40.0) - 0.1).abs() < 1e-12);
    }

    #[test]
    fn right_turn_goes_clockwise() {
        let p = Path::new(
            Pose::default(),
            vec![Segment::Arc {
                radius_m: 5.0,
                angle_deg: -90.0,
            }],
        )
        .unwrap();
        let e = p.end();
        assert!((e.x_m - 5.0).abs() < 1e-12 && (e.y_m + 5.0).abs() < 1e-12);
        assert!((e.heading_rad + std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn reference_is_euler_consistent() {
        let v = VehicleParams::default();
        let r = Reference::sample(&case1(), &v, 1.0, 1.0, 100, 20).unwrap();
        assert_eq!(r.len(), 121);
        for k in 0..r.len() - 1 {
            let next = v.euler_step(r.pose(k), r.input(k), 1.0);
            assert!(next.distance_to(&r.pose(k + 1)) < 1e-9, "k={k}");
            if k + 2 < r.len() {
                assert!((next.heading_rad - r.pose(k + 1).heading_rad).abs() < 1e-9);
            }
        }
        let (poses, inputs) = r.window(5, 10).unwrap();
        assert_eq!(poses.len(), 11);
        assert_eq!(inputs[0], r.input(4));
        assert_eq!(inputs[1], r.input(5));
        assert!(r.window(111, 10).is_none());
    }

    #[test]
    fn bad_segments_are_rejected_with_field() {
        let e = Path::new(Pose::default(), vec![Segment::Line { length_m: -1.0 }]).unwrap_err();
        assert!(e.to_string().contains("length_m"));
        let e = Path::new(
            Pose::default(),
            vec![Segment::Arc {
                radius_m: 0.1,
                angle_deg: 90.0,
            }],
        )
        .unwrap_err();
        assert!(e.to_string().contains("radius_m"));
        assert_eq!(
            Path::new(Pose::default(), vec![]).unwrap_err(),
            RouteError::Empty
        );
    }
}
