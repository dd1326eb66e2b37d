//! Obstacles as circles: minimum enclosing circles (Welzl), inflation by the vehicle's half width
//! plus a margin, and merging of overlapping inflated obstacles into one enclosing circle.

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use thiserror::Error;

/// Errors from building or merging obstacles.
#[derive(Debug, Error, PartialEq)]
pub enum ObstacleError {
    #[error("obstacle {index}: {field} = {value} is out of range; allowed {allowed}")]
    BadObstacle {
        index: usize,
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
    #[error("inflation_m = {value} is out of range; allowed 0..=1e3 m")]
    BadInflation { value: f64 },
}

/// A circle in the local metric frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Circle {
    pub x_m: f64,
    pub y_m: f64,
    pub radius_m: f64,
}

impl Circle {
    /// True when the point lies inside or on the circle (within `tol_m`).
    pub fn contains_point(&self, x_m: f64, y_m: f64, tol_m: f64) -> bool {
        (x_m - self.x_m).hypot(y_m - self.y_m) <= self.radius_m + tol_m
    }

    /// True when `other` lies entirely inside this circle (within `tol_m`).
    pub fn contains_circle(&self, other: &Circle, tol_m: f64) -> bool {
        (other.x_m - self.x_m).hypot(other.y_m - self.y_m) + other.radius_m <= self.radius_m + tol_m
    }
}

/// One grid cell of an impassable component (row 0 is the northern row of the grid).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridCell {
    pub row: usize,
    pub col: usize,
    /// Centre of the cell.
    pub x_m: f64,
    pub y_m: f64,
}

/// An impassable region: the minimum enclosing circle of its cells' areas (paper Fig. 6: centre O
/// and radius R), before inflation. `cells` is empty for obstacles given directly as circles.
#[derive(Debug, Clone, PartialEq)]
pub struct Obstacle {
    pub centre_x_m: f64,
    pub centre_y_m: f64,
    pub radius_m: f64,
    pub cells: Vec<GridCell>,
}

impl Obstacle {
    /// An obstacle known only as a circle (no cells).
    pub fn circle(centre_x_m: f64, centre_y_m: f64, radius_m: f64) -> Self {
        Self {
            centre_x_m,
            centre_y_m,
            radius_m,
            cells: Vec::new(),
        }
    }

    pub fn as_circle(&self) -> Circle {
        Circle {
            x_m: self.centre_x_m,
            y_m: self.centre_y_m,
            radius_m: self.radius_m,
        }
    }
}

/// An obstacle grown by R_i = R + W/2 + margin (the region the vehicle's centre must not enter),
/// possibly the merge of several overlapping ones. `members` are indices into the input obstacles.
#[derive(Debug, Clone, PartialEq)]
pub struct InflatedObstacle {
    pub circle: Circle,
    pub members: Vec<usize>,
}

/// Relative containment tolerance of the enclosing-circle searches (coordinates are metres, so
/// this is far below a grid cell but above the rounding of circumcircle formulas).
const MEC_TOL: f64 = 1e-9;

fn tol_for(r: f64) -> f64 {
    MEC_TOL * (1.0 + r.abs())
}

fn circle_from_two(a: (f64, f64), b: (f64, f64)) -> Circle {
    Circle {
        x_m: (a.0 + b.0) / 2.0,
        y_m: (a.1 + b.1) / 2.0,
        radius_m: (a.0 - b.0).hypot(a.1 - b.1) / 2.0,
    }
}

/// Circumcircle of three points; for (nearly) collinear points the widest pair's circle, which is
/// then the smallest circle through the extreme two and containing the third.
fn circle_from_three(a: (f64, f64), b: (f64, f64), c: (f64, f64)) -> Circle {
    let (bx, by) = (b.0 - a.0, b.1 - a.1);
    let (cx, cy) = (c.0 - a.0, c.1 - a.1);
    let d = 2.0 * (bx * cy - by * cx);
    let scale = (bx * bx + by * by).max(cx * cx + cy * cy);
    if d.abs() <= 1e-12 * scale {
        let pairs = [
            circle_from_two(a, b),
            circle_from_two(a, c),
            circle_from_two(b, c),
        ];
        return pairs
            .into_iter()
            .fold(pairs[0], |m, p| if p.radius_m > m.radius_m { p } else { m });
    }
    let b2 = bx * bx + by * by;
    let c2 = cx * cx + cy * cy;
    let ux = (cy * b2 - by * c2) / d;
    let uy = (bx * c2 - cx * b2) / d;
    Circle {
        x_m: a.0 + ux,
        y_m: a.1 + uy,
        radius_m: ux.hypot(uy),
    }
}

/// Minimum enclosing circle of a point set (Welzl's algorithm in its iterative form over a
/// shuffled copy; the shuffle is seeded so results are reproducible). `None` for no points or any
/// non-finite coordinate.
pub fn min_enclosing_circle(points: &[(f64, f64)]) -> Option<Circle> {
    if points.is_empty() || points.iter().any(|p| !(p.0.is_finite() && p.1.is_finite())) {
        return None;
    }
    let mut pts = points.to_vec();
    let mut rng = ChaCha8Rng::seed_from_u64(0x05ea_bedc_1c1e);
    pts.shuffle(&mut rng);
    let inside = |c: &Circle, p: (f64, f64)| c.contains_point(p.0, p.1, tol_for(c.radius_m));
    let mut c = Circle {
        x_m: pts[0].0,
        y_m: pts[0].1,
        radius_m: 0.0,
    };
    for i in 1..pts.len() {
        if inside(&c, pts[i]) {
            continue;
        }
        c = Circle {
            x_m: pts[i].0,
            y_m: pts[i].1,
            radius_m: 0.0,
        };
        for j in 0..i {
            if inside(&c, pts[j]) {
                continue;
            }
            c = circle_from_two(pts[i], pts[j]);
            for k in 0..j {
                if !inside(&c, pts[k]) {
                    c = circle_from_three(pts[i], pts[j], pts[k]);
                }
            }
        }
    }
    // Rounding in the circumcircle formulas can leave a point a hair outside: grow to cover.
    let worst = pts
        .iter()
        .map(|p| (p.0 - c.x_m).hypot(p.1 - c.y_m))
        .fold(0.0, f64::max);
    c.radius_m = c.radius_m.max(worst);
    Some(c)
}

/// Number of boundary samples per circle when enclosing three or more circles.
const CIRCLE_SAMPLES: usize = 720;

/// An enclosing circle of circles: exact for one or two circles; for more, the minimum enclosing
/// circle of boundary samples fixes the centre and the radius is then set to the exact farthest
/// extent max(|c − cᵢ| + rᵢ), so containment is exact and the excess over the optimum is below
/// max rᵢ·(1 − cos(π/720)) ≈ 1e-5·rᵢ. `None` for no circles or non-finite input.
pub fn enclosing_circle_of_circles(circles: &[Circle]) -> Option<Circle> {
    if circles.is_empty()
        || circles
            .iter()
            .any(|c| !(c.x_m.is_finite() && c.y_m.is_finite() && c.radius_m.is_finite()))
    {
        return None;
    }
    let centre = match circles {
        [one] => return Some(*one),
        [a, b] => return Some(enclose_two(a, b)),
        _ => {
            let mut pts = Vec::with_capacity(circles.len() * CIRCLE_SAMPLES);
            for c in circles {
                for k in 0..CIRCLE_SAMPLES {
                    let t = std::f64::consts::TAU * k as f64 / CIRCLE_SAMPLES as f64;
                    pts.push((c.x_m + c.radius_m * t.cos(), c.y_m + c.radius_m * t.sin()));
                }
            }
            min_enclosing_circle(&pts)?
        }
    };
    let radius_m = circles
        .iter()
        .map(|c| (c.x_m - centre.x_m).hypot(c.y_m - centre.y_m) + c.radius_m)
        .fold(0.0, f64::max);
    Some(Circle { radius_m, ..centre })
}

fn enclose_two(a: &Circle, b: &Circle) -> Circle {
    let d = (b.x_m - a.x_m).hypot(b.y_m - a.y_m);
    if d + b.radius_m <= a.radius_m {
        return *a;
    }
    if d + a.radius_m <= b.radius_m {
        return *b;
    }
    let radius_m = (d + a.radius_m + b.radius_m) / 2.0;
    // Centre on the line of centres, radius_m − a.radius_m away from a's centre.
    let t = (radius_m - a.radius_m) / d;
    Circle {
        x_m: a.x_m + t * (b.x_m - a.x_m),
        y_m: a.y_m + t * (b.y_m - a.y_m),
        radius_m,
    }
}

/// Inflates every obstacle by `inflation_m` (= W/2 + margin) and merges overlapping or touching
/// inflated circles into one enclosing circle, repeating until no two overlap (a merged circle
/// can reach a third one). Members stay sorted; the output is sorted by its first member.
pub fn inflate_and_merge(
    obstacles: &[Obstacle],
    inflation_m: f64,
) -> Result<Vec<InflatedObstacle>, ObstacleError> {
    if !(inflation_m.is_finite() && (0.0..=1e3).contains(&inflation_m)) {
        tracing::warn!(inflation_m, "rejected obstacle inflation");
        return Err(ObstacleError::BadInflation { value: inflation_m });
    }
    let mut groups = Vec::with_capacity(obstacles.len());
    for (index, o) in obstacles.iter().enumerate() {
        validate_obstacle(index, o)?;
        groups.push(InflatedObstacle {
            circle: Circle {
                radius_m: o.radius_m + inflation_m,
                ..o.as_circle()
            },
            members: vec![index],
        });
    }
    merge_overlapping(groups, obstacles, inflation_m)
}

fn validate_obstacle(index: usize, o: &Obstacle) -> Result<(), ObstacleError> {
    let bad = |field, value, allowed| {
        tracing::warn!(index, field, value, "rejected obstacle");
        Err(ObstacleError::BadObstacle {
            index,
            field,
            value,
            allowed,
        })
    };
    if !(o.centre_x_m.is_finite() && o.centre_x_m.abs() <= 1e7) {
        return bad("centre_x_m", o.centre_x_m, "finite, |x| <= 1e7 m");
    }
    if !(o.centre_y_m.is_finite() && o.centre_y_m.abs() <= 1e7) {
        return bad("centre_y_m", o.centre_y_m, "finite, |y| <= 1e7 m");
    }
    if !(o.radius_m.is_finite() && (0.0..=1e5).contains(&o.radius_m)) {
        return bad("radius_m", o.radius_m, "0..=1e5 m");
    }
    Ok(())
}

/// Merges groups until no two inflated circles overlap. A merge encloses the members' own
/// inflated circles (not the previous merged circle), so repeated merges do not ratchet up.
pub fn merge_overlapping(
    mut groups: Vec<InflatedObstacle>,
    obstacles: &[Obstacle],
    inflation_m: f64,
) -> Result<Vec<InflatedObstacle>, ObstacleError> {
    loop {
        let mut pair = None;
        'search: for i in 0..groups.len() {
            for j in i + 1..groups.len() {
                let (a, b) = (&groups[i].circle, &groups[j].circle);
                if (a.x_m - b.x_m).hypot(a.y_m - b.y_m) <= a.radius_m + b.radius_m {
                    pair = Some((i, j));
                    break 'search;
                }
            }
        }
        let Some((i, j)) = pair else {
            groups.sort_by_key(|g| g.members.first().copied());
            return Ok(groups);
        };
        let b = groups.swap_remove(j);
        let a = groups.swap_remove(i);
        groups.push(merge_two(a, b, obstacles, inflation_m)?);
    }
}

/// One enclosing circle for the union of two groups, built from the members' inflated circles
/// (or the groups' circles when a member index does not name an input obstacle).
pub fn merge_two(
    a: InflatedObstacle,
    b: InflatedObstacle,
    obstacles: &[Obstacle],
    inflation_m: f64,
) -> Result<InflatedObstacle, ObstacleError> {
    let mut members: Vec<usize> = a.members.iter().chain(&b.members).copied().collect();
    members.sort_unstable();
    members.dedup();
    let from_members: Option<Vec<Circle>> = members
        .iter()
        .map(|&m| {
            obstacles.get(m).map(|o| Circle {
                radius_m: o.radius_m + inflation_m,
                ..o.as_circle()
            })
        })
        .collect();
    let parts = from_members.unwrap_or_else(|| vec![a.circle, b.circle]);
    let circle = enclosing_circle_of_circles(&parts).ok_or(ObstacleError::BadObstacle {
        index: members.first().copied().unwrap_or(0),
        field: "centre",
        value: f64::NAN,
        allowed: "finite",
    })?;
    Ok(InflatedObstacle { circle, members })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The smallest of all pair and triple circles that contains every point.
    fn brute_force(points: &[(f64, f64)]) -> Circle {
        let mut best: Option<Circle> = None;
        let mut consider = |c: Circle| {
            if points
                .iter()
                .all(|p| c.contains_point(p.0, p.1, 1e-9 * (1.0 + c.radius_m)))
                && best.is_none_or(|b| c.radius_m < b.radius_m)
            {
                best = Some(c);
            }
        };
        if points.len() == 1 {
            consider(Circle {
                x_m: points[0].0,
                y_m: points[0].1,
                radius_m: 0.0,
            });
        }
        for i in 0..points.len() {
            for j in i + 1..points.len() {
                consider(circle_from_two(points[i], points[j]));
                for k in j + 1..points.len() {
                    consider(circle_from_three(points[i], points[j], points[k]));
                }
            }
        }
        best.unwrap_or(Circle {
            x_m: 0.0,
            y_m: 0.0,
            radius_m: f64::INFINITY,
        })
    }

    proptest! {
        #[test]
        fn welzl_contains_all_and_matches_brute_force(
            pts in prop::collection::vec((-20.0f64..20.0, -20.0f64..20.0), 1..12)
        ) {
            let c = min_enclosing_circle(&pts).unwrap();
            for p in &pts {
                prop_assert!(c.contains_point(p.0, p.1, 1e-12));
            }
            let b = brute_force(&pts);
            prop_assert!((c.radius_m - b.radius_m).abs() < 1e-7, "welzl {c:?} brute {b:?}");
            prop_assert!((c.x_m - b.x_m).hypot(c.y_m - b.y_m) < 1e-5);
        }

        #[test]
        fn welzl_on_lattice_points_matches_brute_force(
            pts in prop::collection::vec((0i32..6, 0i32..6), 1..10)
        ) {
            // Lattice points are full of collinear triples, the degenerate case of Welzl.
            let pts: Vec<(f64, f64)> = pts.iter().map(|&(a, b)| (a as f64 * 0.5, b as f64 * 0.5)).collect();
            let c = min_enclosing_circle(&pts).unwrap();
            let b = brute_force(&pts);
            prop_assert!((c.radius_m - b.radius_m).abs() < 1e-7);
            for p in &pts {
                prop_assert!(c.contains_point(p.0, p.1, 1e-12));
            }
        }

        #[test]
        fn circle_of_circles_contains_members_and_is_near_minimal(
            cs in prop::collection::vec((-20.0f64..20.0, -20.0f64..20.0, 0.0f64..6.0), 1..6)
        ) {
            let circles: Vec<Circle> = cs.iter().map(|&(x, y, r)| Circle { x_m: x, y_m: y, radius_m: r }).collect();
            let e = enclosing_circle_of_circles(&circles).unwrap();
            for c in &circles {
                prop_assert!(e.contains_circle(c, 1e-9));
            }
            // Lower bound on the optimum: the MEC of a dense sampling of the boundaries.
            let mut pts = Vec::new();
            for c in &circles {
                for k in 0..4096 {
                    let t = std::f64::consts::TAU * k as f64 / 4096.0;
                    pts.push((c.x_m + c.radius_m * t.cos(), c.y_m + c.radius_m * t.sin()));
                }
            }
            let lower = min_enclosing_circle(&pts).unwrap().radius_m;
            // Containment is only checked to 1e-9, so `e` may be that much small (seen: two
            // circles 30 m apart, one of radius 0).
            prop_assert!(e.radius_m >= lower - 2e-9, "{} vs {}", e.radius_m, lower);
            prop_assert!(e.radius_m - lower <= 1e-4 * (1.0 + e.radius_m), "{} vs {}", e.radius_m, lower);
        }
    }

    #[test]
    fn two_circles_enclosed_exactly() {
        let a = Circle {
            x_m: 0.0,
            y_m: 0.0,
            radius_m: 1.0,
        };
        let b = Circle {
            x_m: 10.0,
            y_m: 0.0,
            radius_m: 3.0,
        };
        let e = enclosing_circle_of_circles(&[a, b]).unwrap();
        assert!((e.radius_m - 7.0).abs() < 1e-12);
        assert!((e.x_m - 6.0).abs() < 1e-12 && e.y_m.abs() < 1e-12);
        let inner = Circle {
            x_m: 0.5,
            y_m: 0.0,
            radius_m: 0.2,
        };
        assert_eq!(enclosing_circle_of_circles(&[a, inner]).unwrap(), a);
    }

    #[test]
    fn square_cell_corners_give_half_diagonal() {
        let pts = [(0.0, 0.0), (0.5, 0.0), (0.0, 0.5), (0.5, 0.5)];
        let c = min_enclosing_circle(&pts).unwrap();
        assert!((c.radius_m - 0.5 * std::f64::consts::SQRT_2 / 2.0).abs() < 1e-12);
        assert!((c.x_m - 0.25).abs() < 1e-12 && (c.y_m - 0.25).abs() < 1e-12);
        assert!(min_enclosing_circle(&[]).is_none());
        assert!(min_enclosing_circle(&[(f64::NAN, 0.0)]).is_none());
    }

    #[test]
    fn chain_of_overlaps_merges_transitively() {
        // A overlaps B once inflated; C overlaps only the merged A∪B circle; D stays apart.
        let obs = vec![
            Obstacle::circle(0.0, 0.0, 1.0),
            Obstacle::circle(4.0, 0.0, 1.0),
            Obstacle::circle(2.0, 5.0, 0.5),
            Obstacle::circle(40.0, 0.0, 1.0),
        ];
        let merged = inflate_and_merge(&obs, 1.0).unwrap();
        assert_eq!(merged.len(), 2);
        assert_eq!(merged[0].members, vec![0, 1, 2]);
        assert_eq!(merged[1].members, vec![3]);
        for &m in &merged[0].members {
            let inflated = Circle {
                radius_m: obs[m].radius_m + 1.0,
                ..obs[m].as_circle()
            };
            assert!(merged[0].circle.contains_circle(&inflated, 1e-9));
        }
        assert!((merged[1].circle.radius_m - 2.0).abs() < 1e-12);
        // No two outputs overlap.
        let (a, b) = (merged[0].circle, merged[1].circle);
        assert!((a.x_m - b.x_m).hypot(a.y_m - b.y_m) > a.radius_m + b.radius_m);
    }

    #[test]
    fn bad_obstacles_are_rejected_with_field() {
        let e = inflate_and_merge(&[Obstacle::circle(f64::NAN, 0.0, 1.0)], 1.0).unwrap_err();
        assert!(e.to_string().contains("centre_x_m"), "{e}");
        let e = inflate_and_merge(&[Obstacle::circle(0.0, 0.0, -1.0)], 1.0).unwrap_err();
        assert!(e.to_string().contains("radius_m"), "{e}");
        let e = inflate_and_merge(&[], f64::INFINITY).unwrap_err();
        assert_eq!(
            e,
            ObstacleError::BadInflation {
                value: f64::INFINITY
            }
        );
    }
}
