//! Re-planning where the tri-circular arc cannot: a curvature-bounded search around the inflated
//! obstacle circles. It is used for obstacles on turns, detours longer than their lane, and
//! obstacles crowding one another. The route is cut where it enters an obstacle's circle. A
//! Hybrid A* (forward arcs of the turning radius and straight steps, on a grid of position and
//! heading) searches from a departure pose before the cut. It ends with a Dubins path onto the
//! route beyond the obstacles. Only a map with no such path is refused, naming the blocking
//! circles and the narrowest gap between them. A blocked stretch that runs to the route's end
//! shortens the route, and says so.

pub mod dubins;

use super::avoid::{AvoidError, AvoidParams, PlannedDetour, Replan, sampled_clearance};
use super::obstacle::{Circle, InflatedObstacle};
use super::path::{Path, Segment};
use crate::model::Pose;
use std::cmp::Ordering;
use std::collections::{BinaryHeap, HashMap};

/// Settings of the search (fixed: they follow from the turning radius and the clearance step).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchLimits {
    /// Position cell of the visited-state grid.
    pub cell_m: f64,
    /// Heading cells of the visited-state grid.
    pub heading_bins: usize,
    /// Arc length of one expansion (straight or at the turning radius).
    pub step_m: f64,
    /// States expanded per blocked stretch before it is declared blocked.
    pub max_expansions: usize,
}

impl SearchLimits {
    pub fn for_radius(rho_m: f64) -> Self {
        // A step of 22.5° at the turning radius leaves its cell whichever way it turns; a
        // finer grid (ρ/10, 72 headings) ran out of states in front of a merged 12 m circle.
        Self {
            cell_m: (rho_m / 5.0).clamp(0.25, 4.0),
            heading_bins: 32,
            step_m: (rho_m * std::f64::consts::PI / 8.0).clamp(0.5, 10.0),
            max_expansions: 100_000,
        }
    }
}

/// Tolerance on clearance (the search keeps every sample outside every circle).
const CLEAR_TOL_M: f64 = 1e-6;
/// Cost factor of a step at the turning radius against a straight one: prefer straight lanes.
const TURN_COST: f64 = 1.15;
/// Most a closing Dubins path may turn in all (its arcs' angles summed): beyond it the closing
/// loops around itself to meet a goal from behind (seen: 455° within 10 m of a route's end), and
/// the search looks further instead.
const MAX_CLOSING_TURN_RAD: f64 = 1.5 * std::f64::consts::PI;
/// Rejoin candidates per blocked stretch.
const MAX_GOALS: usize = 16;
/// Weight of the heuristic (a weighted A*: found faster, at most this factor longer).
const GREED: f64 = 1.5;

/// A stretch of the route [from_s_m, to_s_m] inside one or more circles.
#[derive(Debug, Clone, PartialEq)]
struct Blocked {
    from_s_m: f64,
    to_s_m: f64,
    circles: Vec<usize>,
}

/// The stretches of `path` inside any circle, sampled every `step_m`; stretches closer than
/// `join_m` are one (no room between them to rejoin and leave again).
fn blocked_stretches(path: &Path, circles: &[Circle], step_m: f64, join_m: f64) -> Vec<Blocked> {
    let len = path.length_m();
    let n = (len / step_m).ceil().max(1.0) as usize;
    let mut out: Vec<Blocked> = Vec::new();
    for k in 0..=n {
        let s = len * k as f64 / n as f64;
        let p = path.pose_at(s);
        let inside: Vec<usize> = circles
            .iter()
            .enumerate()
            .filter(|(_, c)| (p.x_m - c.x_m).hypot(p.y_m - c.y_m) < c.radius_m - CLEAR_TOL_M)
            .map(|(i, _)| i)
            .collect();
        if inside.is_empty() {
            continue;
        }
        match out.last_mut() {
            Some(b) if s - b.to_s_m <= join_m => {
                b.to_s_m = s;
                for i in inside {
                    if !b.circles.contains(&i) {
                        b.circles.push(i);
                    }
                }
            }
            _ => out.push(Blocked {
                from_s_m: s,
                to_s_m: s,
                circles: inside,
            }),
        }
    }
    out
}

/// Whether every sample of `segments` from `start` (spacing ≤ `step_m`, both ends) is outside
/// every circle and inside `region`.
fn clear(
    start: Pose,
    segments: &[Segment],
    circles: &[Circle],
    region: &Region,
    step_m: f64,
) -> bool {
    let mut p0 = start;
    for seg in segments {
        let len = seg.length_m();
        let n = (len / step_m).ceil().max(1.0) as usize;
        for k in 0..=n {
            let p = seg.advance_from(p0, len * k as f64 / n as f64);
            if !region.contains(&p) {
                return false;
            }
            if circles
                .iter()
                .any(|c| (p.x_m - c.x_m).hypot(p.y_m - c.y_m) < c.radius_m - CLEAR_TOL_M)
            {
                return false;
            }
        }
        p0 = seg.advance_from(p0, len);
    }
    true
}

/// The axis-aligned box the search may use.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Region {
    pub min_x_m: f64,
    pub min_y_m: f64,
    pub max_x_m: f64,
    pub max_y_m: f64,
}

impl Region {
    fn contains(&self, p: &Pose) -> bool {
        (self.min_x_m..=self.max_x_m).contains(&p.x_m)
            && (self.min_y_m..=self.max_y_m).contains(&p.y_m)
    }

    /// The smallest box holding both.
    pub fn union(self, o: Region) -> Self {
        Self {
            min_x_m: self.min_x_m.min(o.min_x_m),
            min_y_m: self.min_y_m.min(o.min_y_m),
            max_x_m: self.max_x_m.max(o.max_x_m),
            max_y_m: self.max_y_m.max(o.max_y_m),
        }
    }

    /// The box around `path` (sampled every `step_m`).
    pub fn of_path(path: &Path, step_m: f64) -> Self {
        let n = (path.length_m() / step_m).ceil().max(1.0) as usize;
        Self::around(
            (0..=n).map(|k| {
                let p = path.pose_at(path.length_m() * k as f64 / n as f64);
                (p.x_m, p.y_m)
            }),
            0.0,
        )
    }

    fn around(points: impl Iterator<Item = (f64, f64)>, pad_m: f64) -> Self {
        let mut r = Self {
            min_x_m: f64::INFINITY,
            min_y_m: f64::INFINITY,
            max_x_m: f64::NEG_INFINITY,
            max_y_m: f64::NEG_INFINITY,
        };
        for (x, y) in points {
            r.min_x_m = r.min_x_m.min(x - pad_m);
            r.min_y_m = r.min_y_m.min(y - pad_m);
            r.max_x_m = r.max_x_m.max(x + pad_m);
            r.max_y_m = r.max_y_m.max(y + pad_m);
        }
        r
    }

    fn intersect(self, o: Option<Region>) -> Self {
        match o {
            None => self,
            Some(o) => Self {
                min_x_m: self.min_x_m.max(o.min_x_m),
                min_y_m: self.min_y_m.max(o.min_y_m),
                max_x_m: self.max_x_m.min(o.max_x_m),
                max_y_m: self.max_y_m.min(o.max_y_m),
            },
        }
    }
}

struct Node {
    pose: Pose,
    g: f64,
    parent: usize,
    step: Option<Segment>,
}

#[derive(PartialEq)]
struct Open(f64, usize);

impl Eq for Open {}

impl PartialOrd for Open {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

impl Ord for Open {
    // A max-heap on the negated cost: the cheapest first.
    fn cmp(&self, o: &Self) -> Ordering {
        o.0.total_cmp(&self.0).then(o.1.cmp(&self.1))
    }
}

/// A curvature-bounded path from `start` to the first of `goals` (route arc length, pose) it
/// can reach clear of `circles` inside `region`: the steps taken and the closing Dubins path,
/// and which goal. `None` when the search runs out of states.
fn search(
    start: Pose,
    goals: &[(f64, Pose)],
    circles: &[Circle],
    region: &Region,
    rho_m: f64,
    limits: &SearchLimits,
    sample_m: f64,
) -> Option<(Vec<Segment>, usize)> {
    if goals.is_empty() {
        return None;
    }
    let h = |p: &Pose| {
        goals
            .iter()
            .map(|(_, g)| g.distance_to(p))
            .fold(f64::INFINITY, f64::min)
    };
    let key = |p: &Pose| {
        let b = limits.heading_bins as f64;
        (
            (p.x_m / limits.cell_m).floor() as i64,
            (p.y_m / limits.cell_m).floor() as i64,
            ((crate::model::wrap_angle(p.heading_rad) + std::f64::consts::PI)
                / std::f64::consts::TAU
                * b)
                .floor() as i64
                % limits.heading_bins as i64,
        )
    };
    let turn_deg = (limits.step_m / rho_m).to_degrees();
    let steps = [
        Segment::Line {
            length_m: limits.step_m,
        },
        Segment::Arc {
            radius_m: rho_m,
            angle_deg: turn_deg,
        },
        Segment::Arc {
            radius_m: rho_m,
            angle_deg: -turn_deg,
        },
    ];
    let mut nodes = vec![Node {
        pose: start,
        g: 0.0,
        parent: usize::MAX,
        step: None,
    }];
    let mut best: HashMap<(i64, i64, i64), f64> = HashMap::new();
    let mut open = BinaryHeap::new();
    open.push(Open(GREED * h(&start), 0));
    let mut expanded = 0usize;
    while let Some(Open(_, i)) = open.pop() {
        expanded += 1;
        if expanded > limits.max_expansions {
            return None;
        }
        let (pose, g) = (nodes[i].pose, nodes[i].g);
        // Close with a Dubins path onto the earliest goal that has a clear one; tried from every
        // state near enough for one to exist without a long loop.
        if i == 0 || (expanded % 4 == 1 && h(&pose) <= 8.0 * rho_m) {
            for (gi, (_, goal)) in goals.iter().enumerate() {
                if let Some(d) = dubins::paths(pose, *goal, rho_m)
                    .into_iter()
                    .take(2)
                    .filter(|d| turning_rad(&d.segments) <= MAX_CLOSING_TURN_RAD)
                    .find(|d| clear(pose, &d.segments, circles, region, sample_m))
                {
                    let mut segs = d.segments;
                    let mut at = i;
                    let mut taken = Vec::new();
                    while at != usize::MAX {
                        if let Some(s) = nodes[at].step {
                            taken.push(s);
                        }
                        at = nodes[at].parent;
                    }
                    taken.reverse();
                    taken.append(&mut segs);
                    return Some((taken, gi));
                }
            }
        }
        for step in steps {
            let next = step.advance_from(pose, step.length_m());
            let cost = g + step.length_m()
                * if matches!(step, Segment::Arc { .. }) {
                    TURN_COST
                } else {
                    1.0
                };
            let k = key(&next);
            if best.get(&k).is_some_and(|&b| b <= cost) {
                continue;
            }
            if !clear(pose, &[step], circles, region, sample_m) {
                continue;
            }
            best.insert(k, cost);
            nodes.push(Node {
                pose: next,
                g: cost,
                parent: i,
                step: Some(step),
            });
            open.push(Open(cost + GREED * h(&next), nodes.len() - 1));
        }
    }
    None
}

/// Total turning of `segments` (rad, every arc counted positive).
pub fn turning_rad(segments: &[Segment]) -> f64 {
    segments
        .iter()
        .map(|s| match *s {
            Segment::Arc { angle_deg, .. } => angle_deg.abs().to_radians(),
            Segment::Line { .. } => 0.0,
        })
        .sum()
}

/// The segments of `path` between arc lengths `from` and `to` (parts of segments cut to
/// length; nothing shorter than a nanometre).
pub fn slice(path: &Path, from: f64, to: f64) -> Vec<Segment> {
    let mut out = Vec::new();
    let mut s0 = 0.0;
    for seg in path.segments() {
        let len = seg.length_m();
        let (a, b) = ((from - s0).max(0.0), (to - s0).min(len));
        if b - a > 1e-9 {
            out.push(match *seg {
                Segment::Line { .. } => Segment::Line { length_m: b - a },
                Segment::Arc {
                    radius_m,
                    angle_deg,
                } => Segment::Arc {
                    radius_m,
                    angle_deg: angle_deg * (b - a) / len,
                },
            });
        }
        s0 += len;
    }
    out
}

/// Merges neighbours of the same kind (lines; arcs of one radius turning the same way), so a
/// searched path is a few segments, not one per search step.
fn merge(segments: Vec<Segment>) -> Vec<Segment> {
    let mut out: Vec<Segment> = Vec::with_capacity(segments.len());
    for s in segments {
        match (out.last_mut(), s) {
            (Some(Segment::Line { length_m }), Segment::Line { length_m: l }) => *length_m += l,
            (
                Some(Segment::Arc {
                    radius_m,
                    angle_deg,
                }),
                Segment::Arc {
                    radius_m: r,
                    angle_deg: a,
                },
            ) if (*radius_m - r).abs() < 1e-12
                && angle_deg.signum() == a.signum()
                && (*angle_deg + a).abs() <= 360.0 =>
            {
                *angle_deg += a;
            }
            _ => out.push(s),
        }
    }
    out
}

/// The smallest gap between any two of `circles` (edge to edge; negative when they overlap),
/// and the pair.
fn narrowest_gap(circles: &[Circle]) -> Option<(f64, usize, usize)> {
    let mut best: Option<(f64, usize, usize)> = None;
    for i in 0..circles.len() {
        for j in i + 1..circles.len() {
            let (a, b) = (circles[i], circles[j]);
            let gap = (a.x_m - b.x_m).hypot(a.y_m - b.y_m) - a.radius_m - b.radius_m;
            if best.is_none_or(|w| gap < w.0) {
                best = Some((gap, i, j));
            }
        }
    }
    best
}

/// The region a re-planned path may use: `bounds` (a terrain's extent) widened to hold the
/// original route (where the route goes is allowed, terrain or not).
fn allowed(bounds: Region, original: &Path, step_m: f64) -> Region {
    bounds.union(Region::of_path(original, step_m))
}

/// Whether `path` stays inside `bounds` widened to hold `original` (see [`allowed`]).
pub fn inside(path: &Path, bounds: &Region, original: &Path, step_m: f64) -> bool {
    let r = allowed(*bounds, original, step_m);
    let n = (path.length_m() / step_m).ceil().max(1.0) as usize;
    (0..=n).all(|k| r.contains(&path.pose_at(path.length_m() * k as f64 / n as f64)))
}

/// Re-plans `path` around the inflated `circles` by search (see the module docs), inside
/// `bounds` when given (a survey's terrain extent, widened to hold the route itself).
pub fn plan(
    path: &Path,
    circles: &[InflatedObstacle],
    params: &AvoidParams,
    bounds: Option<Region>,
) -> Result<Replan, AvoidError> {
    params.validate()?;
    let bounds = bounds.map(|b| allowed(b, path, params.sample_step_m));
    let rho = params.min_turn_radius_m;
    let limits = SearchLimits::for_radius(rho);
    let plain: Vec<Circle> = circles.iter().map(|c| c.circle).collect();
    let len = path.length_m();
    let stretches = blocked_stretches(path, &plain, params.sample_step_m, 4.0 * rho);
    let mut segments: Vec<Segment> = Vec::new();
    let mut detours = Vec::new();
    // Where on the original route the new path has got to.
    let mut done_s = 0.0;
    let mut cut: Option<f64> = None;
    for (n, b) in stretches.iter().enumerate() {
        let members: Vec<usize> = b
            .circles
            .iter()
            .flat_map(|&i| circles[i].members.iter().copied())
            .collect();
        if b.from_s_m <= done_s + CLEAR_TOL_M {
            // The route starts inside an obstacle (or the last detour rejoined in one).
            return Err(blocked_error(
                &plain, &b.circles, &members, b.from_s_m, b.to_s_m,
            ));
        }
        let r_max = b
            .circles
            .iter()
            .map(|&i| plain[i].radius_m)
            .fold(0.0, f64::max);
        let depart_s = (b.from_s_m - 2.0 * rho).max(done_s);
        let next_from = stretches.get(n + 1).map_or(len, |x| x.from_s_m);
        let start = path.pose_at(depart_s);
        let mut found = None;
        // Rejoin candidates every metre beyond the stretch; farther ones and a wider box when
        // the near ones cannot be reached.
        for reach in [2.0 * rho + 2.0 * r_max, 6.0 * rho + 4.0 * r_max] {
            let last = (b.to_s_m + reach).min(next_from - 0.5 * rho);
            // At most MAX_GOALS, earliest first: the search closes on the first it can reach.
            let spacing = ((last - b.to_s_m) / MAX_GOALS as f64).max(1.0);
            let goals: Vec<(f64, Pose)> = (0..MAX_GOALS)
                .map(|k| b.to_s_m + 0.5 * rho + k as f64 * spacing)
                .take_while(|&s| s <= last)
                .map(|s| (s, path.pose_at(s)))
                .collect();
            let pad = 3.0 * rho + r_max;
            let pts = goals
                .iter()
                .map(|(_, p)| (p.x_m, p.y_m))
                .chain(std::iter::once((start.x_m, start.y_m)))
                .chain(b.circles.iter().map(|&i| (plain[i].x_m, plain[i].y_m)));
            let region = Region::around(pts, pad).intersect(bounds);
            found = search(
                start,
                &goals,
                &plain,
                &region,
                rho,
                &limits,
                params.sample_step_m,
            )
            .map(|(segs, gi)| (segs, goals[gi].0));
            if found.is_some() {
                break;
            }
        }
        let Some((searched, rejoin_s)) = found else {
            if next_from >= len && len - b.to_s_m < 2.5 * rho {
                // Blocked to the route's end, or so near it that no path comes back onto the
                // route before its end (coming back takes up to 2ρ along the lane, and the
                // first rejoin is ρ/2 past the obstacle): the route ends before the obstacle.
                let end = (b.from_s_m - 0.5 * rho).max(done_s);
                segments.extend(slice(path, done_s, end));
                cut = Some(end);
                tracing::warn!(
                    from_s_m = end,
                    route_length_m = len,
                    obstacles = ?members,
                    "route shortened: it ends inside an obstacle"
                );
                done_s = len;
                break;
            }
            return Err(blocked_error(
                &plain, &b.circles, &members, b.from_s_m, b.to_s_m,
            ));
        };
        segments.extend(slice(path, done_s, depart_s));
        let start_s_m: f64 = segments.iter().map(Segment::length_m).sum();
        let searched = merge(searched);
        segments.extend(searched.iter().copied());
        let end_s_m: f64 = segments.iter().map(Segment::length_m).sum();
        let first = b.circles[0];
        detours.push(PlannedDetour {
            segment_index: path.segment_ends_m().partition_point(|&e| e <= depart_s),
            tri_arc: None,
            obstacle: circles[first].clone(),
            original_start_s_m: depart_s,
            original_end_s_m: rejoin_s,
            start_s_m,
            end_s_m,
            start_pose: start,
        });
        done_s = rejoin_s;
    }
    if done_s < len {
        segments.extend(slice(path, done_s, len));
    }
    let new_path = Path::new(path.start(), merge(segments))?;
    let worst = sampled_clearance(&new_path, &plain, params.sample_step_m);
    if let Some((cl, ci, s)) = worst
        && cl < -CLEAR_TOL_M * 10.0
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
        shortened_at_m: cut,
    })
}

fn blocked_error(
    plain: &[Circle],
    stretch: &[usize],
    members: &[usize],
    from_s_m: f64,
    to_s_m: f64,
) -> AvoidError {
    let blocking: Vec<Circle> = stretch.iter().map(|&i| plain[i]).collect();
    let gap = narrowest_gap(&blocking);
    AvoidError::Blocked {
        members: members.to_vec(),
        circles: blocking
            .iter()
            .map(|c| (c.x_m, c.y_m, c.radius_m))
            .collect(),
        from_s_m,
        to_s_m,
        narrowest_gap_m: gap.map(|g| g.0),
    }
}

#[cfg(test)]
mod tests;
