//! Dubins paths: the shortest forward-only paths of bounded curvature between two poses, as
//! arc–line–arc or arc–arc–arc (Dubins 1957; the six words LSL, RSR, LSR, RSL, RLR, LRL). Each
//! candidate is integrated and kept only when it lands on the goal, so a word that does not
//! apply (or a rounding slip near a degenerate case) is dropped rather than trusted.

use crate::model::Pose;
use crate::route::path::Segment;
use std::f64::consts::TAU;

/// How close an integrated candidate must land to the goal (position m, heading rad).
const LAND_TOL: f64 = 1e-6;
/// Parts shorter than this (normalised: radians of turn, or metres / ρ) are left out: a path
/// segment must have a positive length.
const MIN_PART: f64 = 1e-9;

fn mod2pi(a: f64) -> f64 {
    a.rem_euclid(TAU)
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Turn {
    L,
    S,
    R,
}

/// A candidate path between two poses at turning radius ρ: its length and its segments.
#[derive(Debug, Clone, PartialEq)]
pub struct DubinsPath {
    pub length_m: f64,
    pub segments: Vec<Segment>,
}

/// The pose reached from `start` along `segments`.
pub fn integrate(start: Pose, segments: &[Segment]) -> Pose {
    segments
        .iter()
        .fold(start, |p, s| s.advance_from(p, s.length_m()))
}

/// Every Dubins word that joins `start` to `goal` with arcs of radius `rho_m`, shortest first.
/// Empty for non-finite input or a radius that is not positive.
pub fn paths(start: Pose, goal: Pose, rho_m: f64) -> Vec<DubinsPath> {
    if !(start.is_finite() && goal.is_finite() && rho_m.is_finite() && rho_m > 0.0) {
        return Vec::new();
    }
    let (dx, dy) = (goal.x_m - start.x_m, goal.y_m - start.y_m);
    let d = dx.hypot(dy) / rho_m;
    let phi = if d > 0.0 { dy.atan2(dx) } else { 0.0 };
    let a = mod2pi(start.heading_rad - phi);
    let b = mod2pi(goal.heading_rad - phi);
    let (sa, ca, sb, cb) = (a.sin(), a.cos(), b.sin(), b.cos());
    let cab = (a - b).cos();
    let mut words: Vec<([Turn; 3], [f64; 3])> = Vec::with_capacity(6);
    // LSL
    let p2 = 2.0 + d * d - 2.0 * cab + 2.0 * d * (sa - sb);
    if p2 >= 0.0 {
        let tmp = (cb - ca).atan2(d + sa - sb);
        words.push((
            [Turn::L, Turn::S, Turn::L],
            [mod2pi(tmp - a), p2.sqrt(), mod2pi(b - tmp)],
        ));
    }
    // RSR
    let p2 = 2.0 + d * d - 2.0 * cab + 2.0 * d * (sb - sa);
    if p2 >= 0.0 {
        let tmp = (ca - cb).atan2(d - sa + sb);
        words.push((
            [Turn::R, Turn::S, Turn::R],
            [mod2pi(a - tmp), p2.sqrt(), mod2pi(tmp - b)],
        ));
    }
    // LSR
    let p2 = -2.0 + d * d + 2.0 * cab + 2.0 * d * (sa + sb);
    if p2 >= 0.0 {
        let p = p2.sqrt();
        let tmp = (-ca - cb).atan2(d + sa + sb) - (-2.0f64).atan2(p);
        words.push((
            [Turn::L, Turn::S, Turn::R],
            [mod2pi(tmp - a), p, mod2pi(tmp - b)],
        ));
    }
    // RSL
    let p2 = d * d - 2.0 + 2.0 * cab - 2.0 * d * (sa + sb);
    if p2 >= 0.0 {
        let p = p2.sqrt();
        let tmp = (ca + cb).atan2(d - sa - sb) - 2.0f64.atan2(p);
        words.push((
            [Turn::R, Turn::S, Turn::L],
            [mod2pi(a - tmp), p, mod2pi(b - tmp)],
        ));
    }
    // RLR
    let c = (6.0 - d * d + 2.0 * cab + 2.0 * d * (sa - sb)) / 8.0;
    if c.abs() <= 1.0 {
        let p = mod2pi(TAU - c.acos());
        let t = mod2pi(a - (ca - cb).atan2(d - sa + sb) + p / 2.0);
        words.push(([Turn::R, Turn::L, Turn::R], [t, p, mod2pi(a - b - t + p)]));
    }
    // LRL
    let c = (6.0 - d * d + 2.0 * cab + 2.0 * d * (sb - sa)) / 8.0;
    if c.abs() <= 1.0 {
        let p = mod2pi(TAU - c.acos());
        let t = mod2pi(-a - (ca - cb).atan2(d + sa - sb) + p / 2.0);
        words.push(([Turn::L, Turn::R, Turn::L], [t, p, mod2pi(b - a - t + p)]));
    }
    let mut out: Vec<DubinsPath> = words
        .into_iter()
        .filter_map(|(turns, parts)| {
            let segments: Vec<Segment> = turns
                .iter()
                .zip(parts)
                .filter(|&(_, x)| x > MIN_PART)
                .map(|(t, x)| match t {
                    Turn::S => Segment::Line {
                        length_m: x * rho_m,
                    },
                    Turn::L => Segment::Arc {
                        radius_m: rho_m,
                        angle_deg: x.to_degrees(),
                    },
                    Turn::R => Segment::Arc {
                        radius_m: rho_m,
                        angle_deg: -x.to_degrees(),
                    },
                })
                .collect();
            let end = integrate(start, &segments);
            let lands = end.distance_to(&goal) <= LAND_TOL * (1.0 + rho_m)
                && crate::model::wrap_angle(end.heading_rad - goal.heading_rad).abs() <= LAND_TOL;
            lands.then(|| DubinsPath {
                length_m: parts.iter().sum::<f64>() * rho_m,
                segments,
            })
        })
        .collect();
    out.sort_by(|x, y| x.length_m.total_cmp(&y.length_m));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn straight_ahead_is_one_line() {
        let p = paths(Pose::new(0.0, 0.0, 0.0), Pose::new(10.0, 0.0, 0.0), 2.0);
        assert!((p[0].length_m - 10.0).abs() < 1e-9, "{:?}", p[0]);
        assert_eq!(p[0].segments, vec![Segment::Line { length_m: 10.0 }]);
    }

    #[test]
    fn a_u_turn_at_twice_the_radius_is_a_half_circle() {
        // Goal 2ρ to the left, heading back: a left half circle of length πρ.
        let rho = 5.0;
        let p = paths(
            Pose::new(0.0, 0.0, 0.0),
            Pose::new(0.0, 2.0 * rho, std::f64::consts::PI),
            rho,
        );
        assert!(
            (p[0].length_m - std::f64::consts::PI * rho).abs() < 1e-6,
            "{:?}",
            p[0]
        );
        assert!(
            matches!(p[0].segments[..], [Segment::Arc { angle_deg, .. }] if (angle_deg - 180.0).abs() < 1e-6)
        );
    }

    #[test]
    fn bad_input_gives_no_path() {
        let o = Pose::new(0.0, 0.0, 0.0);
        assert!(paths(o, Pose::new(f64::NAN, 0.0, 0.0), 1.0).is_empty());
        assert!(paths(o, Pose::new(1.0, 0.0, 0.0), 0.0).is_empty());
    }

    proptest! {
        /// Between any two poses some word lands on the goal, no shorter than the straight
        /// distance, with every arc at the radius.
        #[test]
        fn some_word_always_lands(x in -50.0f64..50.0, y in -50.0f64..50.0,
                                  h0 in -7.0f64..7.0, h1 in -7.0f64..7.0, rho in 0.5f64..20.0) {
            let (s, g) = (Pose::new(1.0, -2.0, h0), Pose::new(x, y, h1));
            let p = paths(s, g, rho);
            prop_assert!(!p.is_empty());
            let best = &p[0];
            prop_assert!(best.length_m + 1e-6 >= s.distance_to(&g));
            let end = integrate(s, &best.segments);
            prop_assert!(end.distance_to(&g) < 1e-5);
            for seg in &best.segments {
                if let Segment::Arc { radius_m, .. } = seg {
                    prop_assert!((radius_m - rho).abs() < 1e-12);
                }
            }
            let sum: f64 = best.segments.iter().map(Segment::length_m).sum();
            prop_assert!((sum - best.length_m).abs() < 1e-6);
        }
    }
}
