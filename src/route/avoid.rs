//! Re-planning around obstacles (paper §4): the equal-radius tri-circular-arc detour on straight
//! lanes, merging of obstacles whose detours collide, dead-zone detection and the reverse-first
//! escape, all verified by sampling the planned path against every inflated obstacle.
//!
//! Lane frame: origin at the line's start, x along the heading, y to the left. A detour on the
//! left (+y) side is arc 1 left θ, arc 2 right 2θ, arc 3 left θ, all of radius ρ; the middle arc
//! is centred at C₂ = (x_o, y_o + R_i − ρ) so its peak clears the obstacle centre by exactly R_i;
//! with h = y_o + R_i, Δy = 2ρ − h, Δx = √(4ρ² − Δy²), θ = 90° − asin(Δy/2ρ), the detour leaves
//! the lane at x_o − Δx and rejoins at x_o + Δx. The right side is the mirror image (h = R_i − y_o).
//! ρ = max(ρ_min, R_i, h/4): ρ ≥ R_i keeps the obstacle centre inside the middle circle, which puts
//! every point of all three arcs and of the lane at least R_i from it.

use super::obstacle::{
    Circle, InflatedObstacle, Obstacle, ObstacleError, inflate_and_merge, merge_two,
};
use super::path::{Path, RouteError, Segment};
use crate::model::Pose;
use serde::Deserialize;
use thiserror::Error;

mod deadzone;
pub use deadzone::{DeadZone, Detour, dead_zone, escape};

/// Errors from re-planning.
#[derive(Debug, Error, PartialEq)]
pub enum AvoidError {
    #[error("avoid.{field} = {value} is out of range; allowed {allowed}")]
    BadParam {
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
    #[error(transparent)]
    Obstacle(#[from] ObstacleError),
    /// The detour method only re-plans straight lanes; an inflated obstacle reaching a turn (an
    /// arc segment) is refused rather than shifted.
    #[error(
        "obstacle(s) {members:?} come within {distance_m:.3} m of turn segment {segment_index} (inflated radius {radius_m:.3} m); only straight lanes are re-planned"
    )]
    ObstacleOnTurn {
        segment_index: usize,
        members: Vec<usize>,
        distance_m: f64,
        radius_m: f64,
    },
    #[error(
        "detour around obstacle(s) {members:?} needs lane segment {segment_index} from {start_along_m:.3} m to {end_along_m:.3} m but the line is {line_length_m:.3} m long"
    )]
    DetourOutsideLine {
        segment_index: usize,
        members: Vec<usize>,
        start_along_m: f64,
        end_along_m: f64,
        line_length_m: f64,
    },
    #[error(
        "planned path comes within {distance_m:.6} m of obstacle(s) {members:?} at s = {s_m:.3} m; required {required_m:.6} m"
    )]
    ClearanceViolated {
        members: Vec<usize>,
        s_m: f64,
        distance_m: f64,
        required_m: f64,
    },
    /// No curvature-bounded path gets past these circles (inflated; the search planner's
    /// verdict, after the tri-circular arc could not be used).
    #[error(
        "route blocked from s = {from_s_m:.3} m to {to_s_m:.3} m by obstacle(s) {members:?} (inflated circles (x, y, r) {circles:.3?}); narrowest gap between them {}",
        narrowest_gap_m.map_or_else(|| "n/a (one circle)".to_string(), |g| format!("{g:.3} m"))
    )]
    Blocked {
        members: Vec<usize>,
        circles: Vec<(f64, f64, f64)>,
        from_s_m: f64,
        to_s_m: f64,
        narrowest_gap_m: Option<f64>,
    },
    #[error("vehicle_s_m = {value} is out of range; allowed 0..={length_m} (the path length)")]
    BadVehiclePosition { value: f64, length_m: f64 },
    #[error("re-planned path is invalid: {0}")]
    Route(#[from] RouteError),
}

/// Re-planning parameters.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AvoidParams {
    /// Vehicle body width W (half of it inflates obstacles).
    pub vehicle_width_m: f64,
    /// Extra clearance m: R_i = R + W/2 + m.
    pub margin_m: f64,
    /// Smallest turning radius the vehicle tracks well (ρ_min).
    pub min_turn_radius_m: f64,
    /// Spacing of the clearance check along the planned path.
    pub sample_step_m: f64,
}

impl Default for AvoidParams {
    fn default() -> Self {
        Self {
            vehicle_width_m: 4.8,
            margin_m: 0.5,
            min_turn_radius_m: 5.0,
            sample_step_m: 0.1,
        }
    }
}

impl AvoidParams {
    pub fn validate(&self) -> Result<(), AvoidError> {
        let check = |field, value: f64, lo: f64, hi: f64, allowed| {
            if value.is_finite() && (lo..=hi).contains(&value) {
                Ok(())
            } else {
                tracing::warn!(field, value, "rejected avoid parameter");
                Err(AvoidError::BadParam {
                    field,
                    value,
                    allowed,
                })
            }
        };
        check(
            "vehicle_width_m",
            self.vehicle_width_m,
            0.1,
            100.0,
            "0.1..=100 m",
        )?;
        check("margin_m", self.margin_m, 0.0, 100.0, "0..=100 m")?;
        check(
            "min_turn_radius_m",
            self.min_turn_radius_m,
            0.5,
            1e4,
            "0.5..=1e4 m",
        )?;
        check(
            "sample_step_m",
            self.sample_step_m,
            1e-3,
            0.1,
            "0.001..=0.1 m",
        )
    }

    /// R_i − R = W/2 + margin.
    pub fn inflation_m(&self) -> f64 {
        self.vehicle_width_m / 2.0 + self.margin_m
    }
}

/// Which side of the lane a detour passes on (left = +y of the lane frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    Left,
    Right,
}

/// The three-arc detour in a lane frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriArc {
    pub side: Side,
    /// Obstacle centre in the lane frame.
    pub x_o_m: f64,
    pub y_o_m: f64,
    /// Inflated radius R_i.
    pub r_i_m: f64,
    pub rho_m: f64,
    /// Turn of arcs 1 and 3 (arc 2 turns 2θ the other way).
    pub theta_rad: f64,
    /// Δx: the detour spans x_o − Δx ..= x_o + Δx along the lane.
    pub half_span_m: f64,
    /// Largest lateral distance from the lane, h (unsigned).
    pub peak_offset_m: f64,
}

impl TriArc {
    /// Designs the detour on `side`; `None` when that side cannot work (h ≤ 0, non-finite input).
    pub fn design(x_o_m: f64, y_o_m: f64, r_i_m: f64, rho_min_m: f64, side: Side) -> Option<Self> {
        let h = match side {
            Side::Left => y_o_m + r_i_m,
            Side::Right => r_i_m - y_o_m,
        };
        if !(h.is_finite() && h > 0.0 && x_o_m.is_finite() && rho_min_m.is_finite()) {
            return None;
        }
        let rho = rho_min_m.max(r_i_m).max(h / 4.0);
        let dy = 2.0 * rho - h;
        let dx = (4.0 * rho * rho - dy * dy).max(0.0).sqrt();
        let theta = std::f64::consts::FRAC_PI_2 - (dy / (2.0 * rho)).clamp(-1.0, 1.0).asin();
        Some(Self {
            side,
            x_o_m,
            y_o_m,
            r_i_m,
            rho_m: rho,
            theta_rad: theta,
            half_span_m: dx,
            peak_offset_m: h,
        })
    }

    /// The side with the smaller peak offset (left on a tie).
    pub fn preferred_side(y_o_m: f64) -> Side {
        if y_o_m <= 0.0 {
            Side::Left
        } else {
            Side::Right
        }
    }

    pub fn start_along_m(&self) -> f64 {
        self.x_o_m - self.half_span_m
    }

    pub fn end_along_m(&self) -> f64 {
        self.x_o_m + self.half_span_m
    }

    fn sign(&self) -> f64 {
        match self.side {
            Side::Left => 1.0,
            Side::Right => -1.0,
        }
    }

    /// Arcs 1, 2, 3 as path segments (positive angles turn left).
    pub fn segments(&self) -> [Segment; 3] {
        let t = self.sign() * self.theta_rad.to_degrees();
        let arc = |angle_deg| Segment::Arc {
            radius_m: self.rho_m,
            angle_deg,
        };
        [arc(t), arc(-2.0 * t), arc(t)]
    }

    /// Centres C₁, C₂, C₃ of the three arcs in the lane frame.
    pub fn centres(&self) -> [(f64, f64); 3] {
        let s = self.sign();
        let (x0, x1) = (self.start_along_m(), self.end_along_m());
        let h = self.peak_offset_m;
        [
            (x0, s * self.rho_m),
            (self.x_o_m, s * (h - self.rho_m)),
            (x1, s * self.rho_m),
        ]
    }

    pub fn length_m(&self) -> f64 {
        4.0 * self.rho_m * self.theta_rad
    }
}

/// One detour of a re-planned path.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedDetour {
    /// Index of the line segment in the original path.
    pub segment_index: usize,
    /// The tri-circular arc; `None` for a detour found by the search planner (`search.rs`).
    pub tri_arc: Option<TriArc>,
    /// Inflated (possibly merged) obstacle the detour avoids.
    pub obstacle: InflatedObstacle,
    /// Arc length where the detour leaves / rejoins the lane, on the original path.
    pub original_start_s_m: f64,
    pub original_end_s_m: f64,
    /// The same two points on the re-planned path.
    pub start_s_m: f64,
    pub end_s_m: f64,
    /// Start pose of arc 1 (on the lane).
    pub start_pose: Pose,
}

/// A re-planned route with what was done to it.
#[derive(Debug, Clone, PartialEq)]
pub struct Replan {
    pub path: Path,
    /// In order along the path.
    pub detours: Vec<PlannedDetour>,
    /// The inflated, merged obstacles the path was planned and verified against.
    pub obstacles: Vec<InflatedObstacle>,
    /// Smallest sampled (distance − R_i) over the path and all obstacles (≥ 0 up to rounding);
    /// +∞ with no obstacles.
    pub min_clearance_m: f64,
    /// Where the route now ends, when its end lay inside an obstacle (original arc length).
    pub shortened_at_m: Option<f64>,
}

/// Tolerance on clearance: the detour's peak touches R_i exactly, up to rounding.
const CLEARANCE_TOL_M: f64 = 1e-6;
/// Lines shorter than this between detours are dropped (Path rejects zero-length lines).
const MIN_LINE_M: f64 = 1e-9;

/// Re-plans `path` around raw obstacles (inflated here by W/2 + margin and merged).
pub fn replan(
    path: &Path,
    obstacles: &[Obstacle],
    params: &AvoidParams,
) -> Result<Path, AvoidError> {
    plan(path, obstacles, params).map(|r| r.path)
}

/// As [`replan`], returning the detours and the verified clearance too.
pub fn plan(
    path: &Path,
    obstacles: &[Obstacle],
    params: &AvoidParams,
) -> Result<Replan, AvoidError> {
    plan_within(path, obstacles, params, None)
}

/// As [`plan`], inside `bounds` (see [`plan_inflated_within`]).
pub fn plan_within(
    path: &Path,
    obstacles: &[Obstacle],
    params: &AvoidParams,
    bounds: Option<super::search::Region>,
) -> Result<Replan, AvoidError> {
    params.validate()?;
    let inflated = inflate_and_merge(obstacles, params.inflation_m())?;
    plan_inflated_within(path, inflated, obstacles, params, bounds)
}

/// Start pose and arc length of every segment.
fn knots(path: &Path) -> Vec<(Pose, f64)> {
    let mut s = 0.0;
    let mut out = Vec::with_capacity(path.segments().len());
    for seg in path.segments() {
        out.push((path.pose_at(s), s));
        s += seg.length_m();
    }
    out
}

/// Exact distance from a point to a segment that starts at `start`.
fn distance_to_segment(seg: &Segment, start: Pose, x: f64, y: f64) -> f64 {
    let q = Pose::new(x, y, 0.0);
    match *seg {
        Segment::Line { length_m } => {
            let (u, v) = q.along_cross_error(&start);
            if u < 0.0 {
                u.hypot(v)
            } else if u > length_m {
                (u - length_m).hypot(v)
            } else {
                v.abs()
            }
        }
        Segment::Arc {
            radius_m,
            angle_deg,
        } => {
            let dir = angle_deg.signum();
            let (sn, cs) = start.heading_rad.sin_cos();
            let (cx, cy) = (
                start.x_m - dir * radius_m * sn,
                start.y_m + dir * radius_m * cs,
            );
            let a0 = (start.y_m - cy).atan2(start.x_m - cx);
            let sweep = angle_deg.to_radians().abs();
            let t = (dir * ((y - cy).atan2(x - cx) - a0)).rem_euclid(std::f64::consts::TAU);
            if t <= sweep {
                ((x - cx).hypot(y - cy) - radius_m).abs()
            } else {
                let end_a = a0 + dir * sweep;
                let (ex, ey) = (cx + radius_m * end_a.cos(), cy + radius_m * end_a.sin());
                (x - start.x_m)
                    .hypot(y - start.y_m)
                    .min((x - ex).hypot(y - ey))
            }
        }
    }
}

/// Smallest sampled clearance (distance − radius) of `path` to `circles`, sampling every
/// segment at spacing ≤ `step_m` including both ends: (clearance, circle index, s). `None` with
/// no circles or a step that is not a positive finite number.
pub fn sampled_clearance(
    path: &Path,
    circles: &[Circle],
    step_m: f64,
) -> Option<(f64, usize, f64)> {
    if !(step_m.is_finite() && step_m > 0.0) {
        return None;
    }
    let mut worst: Option<(f64, usize, f64)> = None;
    for (seg, (_, s0)) in path.segments().iter().zip(knots(path)) {
        let len = seg.length_m();
        let n = (len / step_m).ceil().max(1.0) as usize;
        for k in 0..=n {
            let s = s0 + len * k as f64 / n as f64;
            let p = path.pose_at(s);
            for (i, c) in circles.iter().enumerate() {
                let cl = (p.x_m - c.x_m).hypot(p.y_m - c.y_m) - c.radius_m;
                if worst.is_none_or(|w| cl < w.0) {
                    worst = Some((cl, i, s));
                }
            }
        }
    }
    worst
}

struct Request {
    segment_index: usize,
    circle: usize,
    tri: TriArc,
}

enum Step {
    Done(Replan),
    Merge(usize, usize),
}

/// Plans against already inflated obstacles. `raw` are the obstacles the members index (used to
/// rebuild merged circles); pass `&[]` when the inflated circles have no raw source.
pub fn plan_inflated(
    path: &Path,
    circles: Vec<InflatedObstacle>,
    raw: &[Obstacle],
    params: &AvoidParams,
) -> Result<Replan, AvoidError> {
    plan_inflated_within(path, circles, raw, params, None)
}

/// As [`plan_inflated`], keeping the path inside `bounds` (a survey's terrain: beyond it the
/// slopes are unknown). A tri-circular arc that leaves the bounds is planned again by search.
pub fn plan_inflated_within(
    path: &Path,
    mut circles: Vec<InflatedObstacle>,
    raw: &[Obstacle],
    params: &AvoidParams,
    bounds: Option<super::search::Region>,
) -> Result<Replan, AvoidError> {
    params.validate()?;
    // The search works on the circles as given, not as merged for the tri-circular arcs (a
    // merged circle covers gaps the search can use).
    let given = circles.clone();
    let search = |why: &dyn std::fmt::Display| {
        tracing::info!(tri_arc = %why, "tri-circular arc does not fit; searching");
        super::search::plan(path, &given, params, bounds)
            .inspect_err(|e| tracing::warn!(%e, "re-planning refused"))
    };
    loop {
        match plan_once(path, &circles, params) {
            Ok(Step::Done(r)) => {
                return match bounds {
                    Some(b) if !super::search::inside(&r.path, &b, path, params.sample_step_m) => {
                        search(&"it leaves the survey's bounds")
                    }
                    _ => Ok(r),
                };
            }
            Ok(Step::Merge(i, j)) => {
                // Each merge removes one circle, so the loop ends.
                let (i, j) = (i.min(j), i.max(j));
                let b = circles.swap_remove(j);
                let a = circles.swap_remove(i);
                circles.push(merge_two(a, b, raw, params.inflation_m())?);
                circles = super::obstacle::merge_overlapping(circles, raw, params.inflation_m())?;
            }
            Err(
                e @ (AvoidError::ObstacleOnTurn { .. }
                | AvoidError::DetourOutsideLine { .. }
                | AvoidError::ClearanceViolated { .. }),
            ) => {
                // Where the paper's detour does not fit, the search planner looks for a path.
                return search(&e);
            }
            Err(e) => {
                tracing::warn!(%e, "re-planning refused");
                return Err(e);
            }
        }
    }
}

fn plan_once(
    path: &Path,
    circles: &[InflatedObstacle],
    params: &AvoidParams,
) -> Result<Step, AvoidError> {
    let knots = knots(path);
    let plain: Vec<Circle> = circles.iter().map(|c| c.circle).collect();
    let mut requests: Vec<Request> = Vec::new();
    for (ci, c) in circles.iter().enumerate() {
        let (cx, cy, r) = (c.circle.x_m, c.circle.y_m, c.circle.radius_m);
        for (i, (seg, &(start, _))) in path.segments().iter().zip(&knots).enumerate() {
            let d = distance_to_segment(seg, start, cx, cy);
            if d >= r {
                continue;
            }
            let Segment::Line { length_m } = *seg else {
                return Err(AvoidError::ObstacleOnTurn {
                    segment_index: i,
                    members: c.members.clone(),
                    distance_m: d,
                    radius_m: r,
                });
            };
            let (x_o, y_o) = Pose::new(cx, cy, 0.0).along_cross_error(&start);
            let preferred = TriArc::preferred_side(y_o);
            let other = if preferred == Side::Left {
                Side::Right
            } else {
                Side::Left
            };
            let mut blocked_by = None;
            let mut chosen = None;
            for side in [preferred, other] {
                let Some(tri) = TriArc::design(x_o, y_o, r, params.min_turn_radius_m, side) else {
                    continue;
                };
                if tri.start_along_m() < 0.0 || tri.end_along_m() > length_m {
                    if side == preferred {
                        return Err(AvoidError::DetourOutsideLine {
                            segment_index: i,
                            members: c.members.clone(),
                            start_along_m: tri.start_along_m(),
                            end_along_m: tri.end_along_m(),
                            line_length_m: length_m,
                        });
                    }
                    continue;
                }
                match first_blocking(&tri, start, &plain, ci, params.sample_step_m)? {
                    None => {
                        chosen = Some(tri);
                        break;
                    }
                    Some(b) => {
                        blocked_by.get_or_insert(b);
                    }
                }
            }
            match (chosen, blocked_by) {
                (Some(tri), _) => requests.push(Request {
                    segment_index: i,
                    circle: ci,
                    tri,
                }),
                (None, Some(b)) => return Ok(Step::Merge(ci, b)),
                (None, None) => {
                    return Err(AvoidError::ClearanceViolated {
                        members: c.members.clone(),
                        s_m: knots[i].1 + x_o,
                        distance_m: d,
                        required_m: r,
                    });
                }
            }
        }
    }
    requests.sort_by(|a, b| {
        (a.segment_index, a.tri.start_along_m())
            .partial_cmp(&(b.segment_index, b.tri.start_along_m()))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    for w in requests.windows(2) {
        if w[0].segment_index == w[1].segment_index
            && w[0].tri.end_along_m() > w[1].tri.start_along_m()
        {
            return Ok(Step::Merge(w[0].circle, w[1].circle));
        }
    }
    build(path, &knots, circles, &plain, requests, params).map(Step::Done)
}

/// The first other circle the detour's arcs come closer to than its radius (sampled).
fn first_blocking(
    tri: &TriArc,
    lane_start: Pose,
    circles: &[Circle],
    own: usize,
    step_m: f64,
) -> Result<Option<usize>, AvoidError> {
    let (sn, cs) = lane_start.heading_rad.sin_cos();
    let u = tri.start_along_m();
    let start = Pose::new(
        lane_start.x_m + u * cs,
        lane_start.y_m + u * sn,
        lane_start.heading_rad,
    );
    let arcs = Path::new(start, tri.segments().to_vec())?;
    let others: Vec<(usize, Circle)> = circles
        .iter()
        .copied()
        .enumerate()
        .filter(|&(i, _)| i != own)
        .collect();
    let only: Vec<Circle> = others.iter().map(|o| o.1).collect();
    Ok(sampled_clearance(&arcs, &only, step_m)
        .filter(|w| w.0 < -CLEARANCE_TOL_M)
        .map(|w| others[w.1].0))
}

fn build(
    path: &Path,
    knots: &[(Pose, f64)],
    circles: &[InflatedObstacle],
    plain: &[Circle],
    requests: Vec<Request>,
    params: &AvoidParams,
) -> Result<Replan, AvoidError> {
    let mut segments = Vec::with_capacity(path.segments().len() + 4 * requests.len());
    let mut detours = Vec::with_capacity(requests.len());
    let mut s_new = 0.0;
    let mut next = requests.into_iter().peekable();
    for (i, seg) in path.segments().iter().enumerate() {
        let mut cursor = 0.0;
        let line_len = seg.length_m();
        while let Some(req) = next.next_if(|r| r.segment_index == i) {
            let (u0, u1) = (req.tri.start_along_m(), req.tri.end_along_m());
            if u0 - cursor > MIN_LINE_M {
                segments.push(Segment::Line {
                    length_m: u0 - cursor,
                });
                s_new += u0 - cursor;
            }
            let start_s_m = s_new;
            segments.extend(req.tri.segments());
            s_new += req
                .tri
                .segments()
                .iter()
                .map(Segment::length_m)
                .sum::<f64>();
            detours.push(PlannedDetour {
                segment_index: i,
                tri_arc: Some(req.tri),
                obstacle: circles[req.circle].clone(),
                original_start_s_m: knots[i].1 + u0,
                original_end_s_m: knots[i].1 + u1,
                start_s_m,
                end_s_m: s_new,
                start_pose: path.pose_at(knots[i].1 + u0),
            });
            cursor = u1;
        }
        if cursor == 0.0 {
            segments.push(*seg);
            s_new += line_len;
        } else if line_len - cursor > MIN_LINE_M {
            segments.push(Segment::Line {
                length_m: line_len - cursor,
            });
            s_new += line_len - cursor;
        }
    }
    let new_path = Path::new(path.start(), segments)?;
    let worst = sampled_clearance(&new_path, plain, params.sample_step_m);
    if let Some((cl, ci, s)) = worst
        && cl < -CLEARANCE_TOL_M
    {
        return Err(AvoidError::ClearanceViolated {
            members: circles[ci].members.clone(),
            s_m: s,
            distance_m: cl + plain[ci].radius_m,
            required_m: plain[ci].radius_m,
        });
    }
    Ok(Replan {
        path: new_path,
        detours,
        obstacles: circles.to_vec(),
        min_clearance_m: worst.map_or(f64::INFINITY, |w| w.0),
        shortened_at_m: None,
    })
}

#[cfg(test)]
mod tests;
