//! Joining the route from anywhere: a curvature-bounded path (Dubins: arc, line, arc, at the
//! vehicle's minimum turn radius) from a pose off the route onto a point of the route ahead,
//! followed by the rest of the route.
//!
//! A vehicle that starts at rest beside its route (or resumes after a restart, or after being
//! moved) cannot be handed the route's first sample: the MPC would be asked for a lateral step
//! it cannot make, and would spend the corridor getting there. The join path is what a tracked
//! vehicle can drive — arcs no tighter than `radius_m` and straight lines — and it meets the route
//! tangentially, so tracking continues without a kink. Among the points a few radii ahead of the
//! nearest route point, the one with the shortest join path plus skipped route wins.

use super::path::{Path, RouteError, Segment};
use crate::model::{Pose, wrap_angle};
use std::f64::consts::TAU;
use thiserror::Error;

/// Why no join path was made.
#[derive(Debug, Error, PartialEq)]
pub enum JoinError {
    #[error(
        "the vehicle is {distance_m:.2} m from the route (nearest point {along_m:.2} m along it); joining is allowed up to {max_m} m"
    )]
    TooFar {
        distance_m: f64,
        along_m: f64,
        max_m: f64,
    },
    #[error("{field} = {value} is out of range; allowed {allowed}")]
    BadParameter {
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
    #[error("no curvature-bounded path reaches the route within {searched_m:.1} m of it")]
    NoPath { searched_m: f64 },
    #[error(transparent)]
    Route(#[from] RouteError),
}

/// How a join is planned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JoinParams {
    /// Tightest turn of the join path (m).
    pub radius_m: f64,
    /// Farthest the vehicle may be from the route (m).
    pub max_offset_m: f64,
}

/// A scenario's `[join]`: when and how the supervisor joins the route from a pose beside it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JoinConfig {
    /// Farthest the vehicle may start from the route (m); farther is a refusal to start
    /// (`route_blocked`). 0 = never join: the route is tracked from its first sample, as in
    /// the paper.
    pub max_offset_m: f64,
    /// Tightest turn of the join path (m). 8 m: at 1 m/s a 3.6 m-gauge vehicle within
    /// u_max = 4.578 rad/s turns no tighter than ~5 m, and the MPC needs headroom to track.
    pub radius_m: f64,
    /// Start offsets up to this (m) and heading errors up to `heading_threshold_deg` are tracked
    /// as they are (the MPC absorbs them); beyond either, the route is joined.
    pub threshold_m: f64,
    pub heading_threshold_deg: f64,
}

impl Default for JoinConfig {
    fn default() -> Self {
        Self {
            max_offset_m: 25.0,
            radius_m: 8.0,
            threshold_m: 1.0,
            heading_threshold_deg: 30.0,
        }
    }
}

impl JoinConfig {
    /// Checks every field; the error names it with its allowed range.
    pub fn validate(&self) -> Result<(), JoinError> {
        let check = |field, value: f64, lo: f64, hi: f64, allowed| {
            if value.is_finite() && (lo..=hi).contains(&value) {
                Ok(())
            } else {
                Err(JoinError::BadParameter {
                    field,
                    value,
                    allowed,
                })
            }
        };
        check(
            "join.max_offset_m",
            self.max_offset_m,
            0.0,
            1e4,
            "0..=1e4 m",
        )?;
        check("join.radius_m", self.radius_m, 0.5, 1e4, "0.5..=1e4 m")?;
        check(
            "join.threshold_m",
            self.threshold_m,
            0.0,
            100.0,
            "0..=100 m",
        )?;
        check(
            "join.heading_threshold_deg",
            self.heading_threshold_deg,
            0.0,
            180.0,
            "0..=180 deg",
        )
    }

    /// Whether a pose `offset_m` from the route start with heading error `heading_err_rad` is
    /// joined rather than tracked as it is.
    pub fn wants_join(&self, offset_m: f64, heading_err_rad: f64) -> bool {
        self.max_offset_m > 0.0
            && (offset_m > self.threshold_m
                || heading_err_rad.abs() > self.heading_threshold_deg.to_radians())
    }

    pub fn params(&self) -> JoinParams {
        JoinParams {
            radius_m: self.radius_m,
            max_offset_m: self.max_offset_m,
        }
    }
}

/// A joined route: the join path, then the route from `joined_at_route_m` on.
#[derive(Debug, Clone, PartialEq)]
pub struct Join {
    pub path: Path,
    /// Length of the join part (m), where the route proper begins on `path`.
    pub join_length_m: f64,
    /// Arc length along the original route where the join meets it (m).
    pub joined_at_route_m: f64,
    /// Distance from the pose to the nearest route point (m).
    pub offset_m: f64,
}

/// Shortest arc–line–arc path (the four CSC words of Dubins) from `from` to `to` with turns of
/// radius `r`, as route segments; `None` if no such word connects them. Every candidate is
/// integrated and checked against `to`, so a word is used only if it really arrives.
pub fn dubins_csc(from: Pose, to: Pose, r: f64) -> Option<Vec<Segment>> {
    let (dx, dy) = (to.x_m - from.x_m, to.y_m - from.y_m);
    let d = dx.hypot(dy) / r;
    let phi = dy.atan2(dx);
    let a = (from.heading_rad - phi).rem_euclid(TAU);
    let b = (to.heading_rad - phi).rem_euclid(TAU);
    let (sa, ca, sb, cb) = (a.sin(), a.cos(), b.sin(), b.cos());
    let cab = (a - b).cos();
    let m = |x: f64| x.rem_euclid(TAU);
    // (first turn +1 left / -1 right, t, p, second turn, q) in radians and radii.
    let mut words: Vec<(f64, f64, f64, f64, f64)> = Vec::with_capacity(4);
    // LSL
    let p2 = 2.0 + d * d - 2.0 * cab + 2.0 * d * (sa - sb);
    if p2 >= 0.0 {
        let tmp = (cb - ca).atan2(d + sa - sb);
        words.push((1.0, m(tmp - a), p2.sqrt(), 1.0, m(b - tmp)));
    }
    // RSR
    let p2 = 2.0 + d * d - 2.0 * cab + 2.0 * d * (sb - sa);
    if p2 >= 0.0 {
        let tmp = (ca - cb).atan2(d - sa + sb);
        words.push((-1.0, m(a - tmp), p2.sqrt(), -1.0, m(tmp - b)));
    }
    // LSR
    let p2 = -2.0 + d * d + 2.0 * cab + 2.0 * d * (sa + sb);
    if p2 >= 0.0 {
        let p = p2.sqrt();
        let tmp = (-ca - cb).atan2(d + sa + sb) - (-2.0f64).atan2(p);
        words.push((1.0, m(tmp - a), p, -1.0, m(tmp - b)));
    }
    // RSL
    let p2 = -2.0 + d * d + 2.0 * cab - 2.0 * d * (sa + sb);
    if p2 >= 0.0 {
        let p = p2.sqrt();
        let tmp = (ca + cb).atan2(d - sa - sb) - 2.0f64.atan2(p);
        words.push((-1.0, m(a - tmp), p, 1.0, m(b - tmp)));
    }
    let mut best: Option<(f64, Vec<Segment>)> = None;
    for (s1, t, p, s2, q) in words {
        let segs = csc_segments(s1, t, p, s2, q, r);
        if segs.is_empty() {
            continue;
        }
        let Ok(path) = Path::new(from, segs.clone()) else {
            continue;
        };
        let end = path.end();
        let arrives = end.distance_to(&to) <= 1e-6 * r.max(1.0)
            && wrap_angle(end.heading_rad - to.heading_rad).abs() <= 1e-6;
        let len = path.length_m();
        if arrives && best.as_ref().is_none_or(|(l, _)| len < *l) {
            best = Some((len, segs));
        }
    }
    best.map(|(_, s)| s)
}

/// The segments of one CSC word, leaving out pieces too short for a route segment.
fn csc_segments(s1: f64, t: f64, p: f64, s2: f64, q: f64, r: f64) -> Vec<Segment> {
    const MIN_ANGLE_RAD: f64 = 1e-9;
    // A turn of 2π less rounding is no turn: rem_euclid maps -1e-17 to just under 2π.
    let turn = |a: f64| if a > TAU - MIN_ANGLE_RAD { 0.0 } else { a };
    let (t, q) = (turn(t), turn(q));
    let mut out = Vec::with_capacity(3);
    let arc = |sign: f64, angle: f64| Segment::Arc {
        radius_m: r,
        angle_deg: sign * angle.to_degrees(),
    };
    if t > MIN_ANGLE_RAD {
        out.push(arc(s1, t));
    }
    if p * r > 1e-9 {
        out.push(Segment::Line { length_m: p * r });
    }
    if q > MIN_ANGLE_RAD {
        out.push(arc(s2, q));
    }
    out
}

/// Arc length of the route point nearest to `pose` (sampled every `step_m`, then refined
/// between the neighbouring samples) and its distance.
pub fn nearest_point(route: &Path, pose: &Pose, step_m: f64) -> (f64, f64) {
    nearest_point_in(route, pose, 0.0, route.length_m(), step_m)
}

/// [`nearest_point`] among the route points from arc length `lo` to `hi` (clamped to the route).
pub fn nearest_point_in(route: &Path, pose: &Pose, lo: f64, hi: f64, step_m: f64) -> (f64, f64) {
    let total = route.length_m();
    let lo = lo.clamp(0.0, total);
    let hi = hi.clamp(lo, total);
    let n = ((hi - lo) / step_m).ceil().max(1.0) as usize;
    let dist = |s: f64| {
        let p = route.pose_at(s);
        (p.x_m - pose.x_m).hypot(p.y_m - pose.y_m)
    };
    let (mut best_s, mut best_d) = (lo, dist(lo));
    for i in 1..=n {
        let s = (lo + i as f64 * step_m).min(hi);
        let d = dist(s);
        if d < best_d {
            (best_s, best_d) = (s, d);
        }
    }
    // Golden-section refinement on the bracketing interval.
    let (mut a, mut b) = ((best_s - step_m).max(lo), (best_s + step_m).min(hi));
    let g = 0.5 * (5f64.sqrt() - 1.0);
    for _ in 0..40 {
        let (x1, x2) = (b - g * (b - a), a + g * (b - a));
        if dist(x1) < dist(x2) {
            b = x2;
        } else {
            a = x1;
        }
    }
    let s = 0.5 * (a + b);
    let d = dist(s);
    if d < best_d { (s, d) } else { (best_s, best_d) }
}

/// The route from arc length `s` on: the pose there and the remaining segments (the segment
/// holding `s` cut at it). `None` at or beyond the end.
pub fn tail_from(route: &Path, s: f64) -> Option<(Pose, Vec<Segment>)> {
    let mut start = 0.0;
    for (i, seg) in route.segments().iter().enumerate() {
        let len = seg.length_m();
        if s < start + len - 1e-9 {
            let rest = start + len - s;
            let first = match *seg {
                Segment::Line { .. } => Segment::Line { length_m: rest },
                Segment::Arc {
                    radius_m,
                    angle_deg,
                } => Segment::Arc {
                    radius_m,
                    angle_deg: angle_deg.signum() * (rest / radius_m).to_degrees(),
                },
            };
            let mut segs = vec![first];
            segs.extend_from_slice(&route.segments()[i + 1..]);
            return Some((route.pose_at(s), segs));
        }
        start += len;
    }
    None
}

/// Plans the join from `pose` onto `route`: the nearest route point within
/// `params.max_offset_m`, then among targets 2–8 radii (and at least the offset) ahead of it the
/// one with the shortest join path plus route skipped (a survey route is to be covered). A pose already on the route (within 1 mm,
/// heading within 1 mrad) gets the route from its nearest point with an empty join.
pub fn plan(route: &Path, pose: &Pose, params: &JoinParams) -> Result<Join, JoinError> {
    let JoinParams {
        radius_m,
        max_offset_m,
    } = *params;
    if !(radius_m.is_finite() && (0.5..=1e4).contains(&radius_m)) {
        return Err(JoinError::BadParameter {
            field: "join.radius_m",
            value: radius_m,
            allowed: "0.5..=1e4 m",
        });
    }
    if !(max_offset_m.is_finite() && (0.0..=1e4).contains(&max_offset_m)) {
        return Err(JoinError::BadParameter {
            field: "join.max_offset_m",
            value: max_offset_m,
            allowed: "0..=1e4 m",
        });
    }
    if !pose.is_finite() {
        return Err(JoinError::BadParameter {
            field: "join pose",
            value: f64::NAN,
            allowed: "finite coordinates",
        });
    }
    let (s0, offset_m) = nearest_point(route, pose, (radius_m / 4.0).min(1.0));
    if offset_m > max_offset_m {
        return Err(JoinError::TooFar {
            distance_m: offset_m,
            along_m: s0,
            max_m: max_offset_m,
        });
    }
    let on_route = route.pose_at(s0);
    if offset_m <= 1e-3 && wrap_angle(on_route.heading_rad - pose.heading_rad).abs() <= 1e-3 {
        let (start, segs) = tail_from(route, s0).ok_or(JoinError::NoPath { searched_m: 0.0 })?;
        return Ok(Join {
            path: Path::new(start, segs)?,
            join_length_m: 0.0,
            joined_at_route_m: s0,
            offset_m,
        });
    }
    let total = route.length_m();
    let first = s0 + (2.0 * radius_m).max(offset_m);
    let last = s0 + 8.0 * radius_m + offset_m;
    let step = radius_m / 8.0;
    let mut best: Option<(f64, f64, Vec<Segment>)> = None;
    let mut s = first;
    while s <= last.min(total) {
        if let Some(segs) = dubins_csc(*pose, route.pose_at(s), radius_m) {
            let len: f64 = segs.iter().map(Segment::length_m).sum();
            // The route skipped counts as much as the path driven: a survey route is to be
            // covered, so the join meets it as early as its radius allows.
            let cost = len + (s - s0);
            if best.as_ref().is_none_or(|(c, _, _)| cost < *c) {
                best = Some((cost, s, segs));
            }
        }
        s += step;
    }
    let (_, s_join, mut segs) = best.ok_or(JoinError::NoPath {
        searched_m: last.min(total) - s0,
    })?;
    let join_length_m = segs.iter().map(Segment::length_m).sum();
    let (_, tail) = tail_from(route, s_join).ok_or(JoinError::NoPath {
        searched_m: last.min(total) - s0,
    })?;
    segs.extend(tail);
    Ok(Join {
        path: Path::new(*pose, segs)?,
        join_length_m,
        joined_at_route_m: s_join,
        offset_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn close(a: &Pose, b: &Pose) -> bool {
        a.distance_to(b) < 1e-6 && wrap_angle(a.heading_rad - b.heading_rad).abs() < 1e-6
    }

    fn max_curvature(segs: &[Segment]) -> f64 {
        segs.iter().map(|s| s.curvature().abs()).fold(0.0, f64::max)
    }

    #[test]
    fn dubins_words_arrive_and_respect_the_radius_on_a_grid_of_poses() {
        let r = 5.0;
        let from = Pose::new(0.0, 0.0, 0.0);
        let mut found = 0;
        for ix in -4..=4 {
            for iy in -4..=4 {
                for ih in 0..8 {
                    let to = Pose::new(ix as f64 * 7.5, iy as f64 * 7.5, ih as f64 * PI / 4.0);
                    if from.distance_to(&to) < 4.0 * r {
                        continue; // CSC is always a solution beyond 4 r
                    }
                    let segs =
                        dubins_csc(from, to, r).unwrap_or_else(|| panic!("no CSC path to {to:?}"));
                    let end = Path::new(from, segs.clone()).unwrap().end();
                    assert!(close(&end, &to), "{to:?}: ends at {end:?}");
                    assert!(max_curvature(&segs) <= 1.0 / r + 1e-12);
                    found += 1;
                }
            }
        }
        assert!(found > 300, "{found} targets");
    }

    #[test]
    fn dubins_known_lengths() {
        let r = 2.0;
        // Straight ahead: one line.
        let segs = dubins_csc(Pose::new(0.0, 0.0, 0.0), Pose::new(10.0, 0.0, 0.0), r).unwrap();
        assert_eq!(segs, vec![Segment::Line { length_m: 10.0 }]);
        // A U-turn of diameter 2r: a half circle, length π r.
        let segs = dubins_csc(Pose::new(0.0, 0.0, 0.0), Pose::new(0.0, 2.0 * r, PI), r).unwrap();
        let len: f64 = segs.iter().map(Segment::length_m).sum();
        assert!((len - PI * r).abs() < 1e-9, "{segs:?}");
        // Sideways 20 m, same heading: two quarter turns and the line between.
        let segs = dubins_csc(
            Pose::new(0.0, 0.0, FRAC_PI_2),
            Pose::new(20.0, 20.0, FRAC_PI_2),
            r,
        )
        .unwrap();
        let len: f64 = segs.iter().map(Segment::length_m).sum();
        assert!(len < 20.0 + 20.0, "shorter than the two legs: {len}");
    }

    #[test]
    fn config_defaults_validate_and_bad_values_are_named() {
        let c = JoinConfig::default();
        assert_eq!(c.validate(), Ok(()));
        assert!(!c.wants_join(0.5, 0.2), "small errors are the MPC's");
        assert!(c.wants_join(5.0, 0.0));
        assert!(c.wants_join(0.0, FRAC_PI_2));
        let off = JoinConfig {
            max_offset_m: 0.0,
            ..c
        };
        assert!(!off.wants_join(5.0, FRAC_PI_2), "0 = never");
        for (bad, field) in [
            (JoinConfig { radius_m: 0.1, ..c }, "join.radius_m"),
            (
                JoinConfig {
                    max_offset_m: f64::NAN,
                    ..c
                },
                "join.max_offset_m",
            ),
            (
                JoinConfig {
                    heading_threshold_deg: 200.0,
                    ..c
                },
                "join.heading_threshold_deg",
            ),
        ] {
            let e = bad.validate().unwrap_err().to_string();
            assert!(e.contains(field), "{e}");
        }
        let parsed: JoinConfig = toml::from_str("max_offset_m = 10.0").unwrap();
        assert_eq!(parsed.max_offset_m, 10.0);
        assert_eq!(parsed.radius_m, 8.0);
        assert!(toml::from_str::<JoinConfig>("radius = 3.0").is_err());
    }

    #[test]
    fn nearest_point_and_tail_cut_the_route_where_the_pose_is() {
        let route = Path::new(
            Pose::new(0.0, 0.0, 0.0),
            vec![
                Segment::Line { length_m: 50.0 },
                Segment::Arc {
                    radius_m: 10.0,
                    angle_deg: 180.0,
                },
                Segment::Line { length_m: 50.0 },
            ],
        )
        .unwrap();
        let (s, d) = nearest_point(&route, &Pose::new(20.0, 5.0, 0.0), 1.0);
        assert!((s - 20.0).abs() < 1e-6 && (d - 5.0).abs() < 1e-6, "{s} {d}");
        let (s, d) = nearest_point(&route, &Pose::new(53.0, 10.0, 0.0), 1.0);
        // On the arc (centre (50, 10), radius 10): 3 m from the centre, 7 m from the arc.
        assert!((d - 7.0).abs() < 1e-6, "{s} {d}");
        let (start, segs) = tail_from(&route, 55.0).unwrap();
        let tail = Path::new(start, segs).unwrap();
        assert!((tail.length_m() - (route.length_m() - 55.0)).abs() < 1e-9);
        assert!(close(&tail.end(), &route.end()));
        assert!(tail_from(&route, route.length_m()).is_none());
    }

    #[test]
    fn joining_from_rest_beside_the_route_meets_it_tangentially_ahead() {
        let route = Path::new(
            Pose::new(0.0, 0.0, 0.0),
            vec![Segment::Line { length_m: 100.0 }],
        )
        .unwrap();
        let params = JoinParams {
            radius_m: 3.0,
            max_offset_m: 10.0,
        };
        // 5 m to the left, heading 90° off (pointing away from the route).
        let pose = Pose::new(0.0, 5.0, FRAC_PI_2);
        let j = plan(&route, &pose, &params).unwrap();
        assert!((j.offset_m - 5.0).abs() < 1e-6);
        assert!(j.joined_at_route_m >= 6.0, "{j:?}");
        assert!(close(&j.path.start(), &pose));
        assert!(
            close(&j.path.end(), &route.end()),
            "ends where the route ends"
        );
        let at_join = j.path.pose_at(j.join_length_m);
        assert!(
            close(&at_join, &route.pose_at(j.joined_at_route_m)),
            "tangential"
        );
        assert!(max_curvature(j.path.segments()) <= 1.0 / 3.0 + 1e-12);
        // Too far is refused by name.
        let e = plan(&route, &Pose::new(0.0, 30.0, 0.0), &params).unwrap_err();
        assert!(e.to_string().contains("30.00 m from the route"), "{e}");
        // On the route: no join.
        let j = plan(&route, &Pose::new(40.0, 0.0, 0.0), &params).unwrap();
        assert_eq!(j.join_length_m, 0.0);
        assert!((j.path.length_m() - 60.0).abs() < 1e-6);
        // Bad parameters are named.
        let bad = JoinParams {
            radius_m: f64::NAN,
            ..params
        };
        assert!(
            plan(&route, &pose, &bad)
                .unwrap_err()
                .to_string()
                .contains("radius_m")
        );
    }
}
