//! Dead zones (paper §4.2): detection of an impassable component that blocks a lane ahead and
//! walls it in on both sides, and the escape that first reverses out of it along the lane.

use super::{AvoidError, AvoidParams, Replan, distance_to_segment, knots, plan_inflated};
use crate::model::Pose;
use crate::route::obstacle::{Circle, InflatedObstacle, Obstacle, inflate_and_merge};
use crate::route::path::{Path, Segment};

/// Where an obstacle forms a dead zone around a lane (lane-frame distances from the line start).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeadZone {
    pub segment_index: usize,
    /// First impassable cell centre inside the corridor, along the lane.
    pub block_along_m: f64,
    /// Nearest-to-start wall cell on each side (both at least one corridor half-width before the
    /// block, so a convex mound never counts).
    pub left_wall_along_m: f64,
    pub right_wall_along_m: f64,
}

/// Tests whether the obstacle's cells block a line of `path` within the corridor
/// |lateral| ≤ `corridor_half_width_m` and also lie beyond the corridor on both sides at least
/// one half-width before that block: impassable slopes on three sides of the lane. The enclosing
/// circle of such a component contains the pocket (the circle is convex), so the obstacle as
/// found by the terrain already is "the dead zone treated as one obstacle". Obstacles without
/// cells are never dead zones. Returns the first lane (in path order) that qualifies.
pub fn dead_zone(path: &Path, obstacle: &Obstacle, corridor_half_width_m: f64) -> Option<DeadZone> {
    let w = corridor_half_width_m;
    if !(w.is_finite() && w > 0.0) || obstacle.cells.is_empty() {
        return None;
    }
    let mut s0 = 0.0;
    for (segment_index, seg) in path.segments().iter().enumerate() {
        let start = path.pose_at(s0);
        s0 += seg.length_m();
        let Segment::Line { length_m } = *seg else {
            continue;
        };
        let local: Vec<(f64, f64)> = obstacle
            .cells
            .iter()
            .map(|c| Pose::new(c.x_m, c.y_m, 0.0).along_cross_error(&start))
            .collect();
        let Some(block) = local
            .iter()
            .filter(|&&(u, v)| v.abs() <= w && (0.0..=length_m).contains(&u))
            .map(|p| p.0)
            .min_by(f64::total_cmp)
        else {
            continue;
        };
        let wall = |left: bool| {
            local
                .iter()
                .filter(|&&(u, v)| (if left { v > w } else { v < -w }) && u <= block - w)
                .map(|p| p.0)
                .min_by(f64::total_cmp)
        };
        if let (Some(l), Some(r)) = (wall(true), wall(false)) {
            return Some(DeadZone {
                segment_index,
                block_along_m: block,
                left_wall_along_m: l,
                right_wall_along_m: r,
            });
        }
    }
    None
}

/// A dead-zone escape: drive `reverse_m` straight backwards along the current heading (the
/// vehicle's own track on the lane), which brings the vehicle to `plan.path.pose_at(resume_s_m)`,
/// then drive forward along `plan.path` from `resume_s_m`. `reverse_m` is 0 when no reversing is
/// needed. The reverse move is not a `Segment` because a `Path` is driven forwards only.
#[derive(Debug, Clone, PartialEq)]
pub struct Detour {
    pub reverse_m: f64,
    pub resume_s_m: f64,
    pub plan: Replan,
}

/// Re-plans for a vehicle at arc length `vehicle_s_m` of `path` (the dead-zone case of §4.2).
/// Obstacles entirely behind the vehicle are ignored. When the vehicle is already past the
/// point where the detour ahead leaves the lane (for example inside a dead zone's circle), the
/// result first reverses it along the lane to that point.
pub fn escape(
    path: &Path,
    vehicle_s_m: f64,
    obstacles: &[Obstacle],
    params: &AvoidParams,
) -> Result<Detour, AvoidError> {
    params.validate()?;
    if !(vehicle_s_m.is_finite() && (0.0..=path.length_m()).contains(&vehicle_s_m)) {
        tracing::warn!(vehicle_s_m, "rejected vehicle position");
        return Err(AvoidError::BadVehiclePosition {
            value: vehicle_s_m,
            length_m: path.length_m(),
        });
    }
    let knots = knots(path);
    let inflated = inflate_and_merge(obstacles, params.inflation_m())?;
    let ahead: Vec<InflatedObstacle> = inflated
        .into_iter()
        .filter(|c| last_conflict_s(path, &knots, &c.circle).is_some_and(|s| s > vehicle_s_m))
        .collect();
    let plan = plan_inflated(path, ahead, obstacles, params)?;
    let (reverse_m, resume_s_m) = match plan.detours.first() {
        Some(d) if d.original_start_s_m < vehicle_s_m => {
            (vehicle_s_m - d.original_start_s_m, d.start_s_m)
        }
        _ => (0.0, vehicle_s_m),
    };
    Ok(Detour {
        reverse_m,
        resume_s_m,
        plan,
    })
}

/// Largest arc length at which the original path is inside the circle (exact on lines, the
/// segment's end on arcs), `None` when it never is.
fn last_conflict_s(path: &Path, knots: &[(Pose, f64)], c: &Circle) -> Option<f64> {
    let mut last = None;
    for (seg, &(start, s0)) in path.segments().iter().zip(knots) {
        if distance_to_segment(seg, start, c.x_m, c.y_m) >= c.radius_m {
            continue;
        }
        last = Some(match *seg {
            Segment::Line { length_m } => {
                let (u, v) = Pose::new(c.x_m, c.y_m, 0.0).along_cross_error(&start);
                s0 + (u + (c.radius_m * c.radius_m - v * v).max(0.0).sqrt()).min(length_m)
            }
            Segment::Arc { .. } => s0 + seg.length_m(),
        });
    }
    last
}
