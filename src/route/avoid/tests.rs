use super::*;
use crate::model::wrap_angle;
use crate::route::terrain::{Terrain, TerrainConfig};
use proptest::prelude::*;
use std::f64::consts::PI;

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

/// Lane-frame point → world.
fn to_world(lane: Pose, u: f64, v: f64) -> (f64, f64) {
    let (s, c) = lane.heading_rad.sin_cos();
    (lane.x_m + u * c - v * s, lane.y_m + u * s + v * c)
}

#[test]
fn centred_obstacle_with_rho_equal_r_gives_sqrt3_and_60_degrees() {
    for &r in &[1.0, 2.9, 6.5] {
        let t = TriArc::design(0.0, 0.0, r, 0.5, Side::Left).unwrap();
        assert!((t.rho_m - r).abs() < 1e-15);
        assert!((t.half_span_m - 3f64.sqrt() * r).abs() < 1e-12);
        assert!((t.theta_rad.to_degrees() - 60.0).abs() < 1e-12);
        assert!((t.peak_offset_m - r).abs() < 1e-15);
        let segs = t.segments();
        let angles: Vec<f64> = segs
            .iter()
            .map(|s| match *s {
                Segment::Arc { angle_deg, .. } => angle_deg,
                Segment::Line { .. } => f64::NAN,
            })
            .collect();
        assert!((angles[0] - 60.0).abs() < 1e-12 && (angles[1] + 120.0).abs() < 1e-12);
        assert!((t.length_m() - 4.0 * r * PI / 3.0).abs() < 1e-12);
        // Mirror image on the right.
        let m = TriArc::design(0.0, 0.0, r, 0.5, Side::Right).unwrap();
        assert_eq!(m.half_span_m, t.half_span_m);
        assert_eq!(m.centres()[1], (0.0, -t.centres()[1].1));
    }
    assert_eq!(TriArc::preferred_side(0.0), Side::Left);
    assert_eq!(TriArc::preferred_side(0.3), Side::Right);
    assert!(TriArc::design(0.0, 5.0, 4.0, 1.0, Side::Right).is_none());
}

/// Checks the geometry of a single-detour plan of a one-line path; returns the tri-arc.
fn check_detour(lane: Pose, length_m: f64, r: &Replan, obstacle: Circle) -> TriArc {
    assert_eq!(r.detours.len(), 1);
    let d = &r.detours[0];
    let t = d.tri_arc.expect("tri-arc");
    let segs = r.path.segments();
    assert_eq!(segs.len(), 5, "{segs:?}");
    assert!(matches!(segs[0], Segment::Line { .. }) && matches!(segs[4], Segment::Line { .. }));
    let mut s = vec![0.0];
    for seg in segs {
        s.push(s.last().unwrap() + seg.length_m());
    }
    assert!((s[1] - d.start_s_m).abs() < 1e-12 && (s[4] - d.end_s_m).abs() < 1e-9);
    let centres = t.centres().map(|(u, v)| to_world(lane, u, v));
    let dirs = [1.0, -1.0, 1.0].map(|k| if t.side == Side::Left { k } else { -k });
    let tangent = |k: usize, p: Pose| {
        let (cx, cy) = centres[k];
        (p.y_m - cy).atan2(p.x_m - cx) + dirs[k] * PI / 2.0
    };
    // Joints: lane→arc1, arc1→arc2, arc2→arc3, arc3→lane. Each side's own geometry agrees.
    for (j, &sj) in s.iter().enumerate().take(5).skip(1) {
        let p = r.path.pose_at(sj);
        let before = if j == 1 {
            lane.heading_rad
        } else {
            tangent(j - 2, p)
        };
        let after = if j == 4 {
            lane.heading_rad
        } else {
            tangent(j - 1, p)
        };
        assert!(
            wrap_angle(before - after).abs() < 1e-9,
            "joint {j}: {before} vs {after}"
        );
        assert!(
            wrap_angle(p.heading_rad - after).abs() < 1e-9,
            "joint {j} path heading"
        );
        if j > 1 && j < 4 {
            for k in [j - 2, j - 1] {
                let (cx, cy) = centres[k];
                assert!(((p.x_m - cx).hypot(p.y_m - cy) - t.rho_m).abs() < 1e-9);
            }
        }
    }
    // Start and rejoin lie on the lane, heading along it; the route's end is unchanged.
    for (j, along) in [(1, t.start_along_m()), (4, t.end_along_m())] {
        let (u, v) = r.path.pose_at(s[j]).along_cross_error(&lane);
        assert!(
            v.abs() < 1e-9 && (u - along).abs() < 1e-9,
            "joint {j}: ({u}, {v})"
        );
    }
    let (u_end, v_end) = r.path.end().along_cross_error(&lane);
    assert!((u_end - length_m).abs() < 1e-9 && v_end.abs() < 1e-9);
    // Constant |curvature| 1/ρ on every arc, each arc on its own circle.
    for k in 0..3 {
        for q in 1..20 {
            let sq = s[k + 1] + (s[k + 2] - s[k + 1]) * q as f64 / 20.0;
            assert!((r.path.curvature_at(sq).abs() - 1.0 / t.rho_m).abs() < 1e-12);
            let p = r.path.pose_at(sq);
            let (cx, cy) = centres[k];
            assert!(((p.x_m - cx).hypot(p.y_m - cy) - t.rho_m).abs() < 1e-9);
        }
    }
    // Sampled clearance every 0.05 m: never inside R_i; the peak offset is h.
    let mut peak: f64 = 0.0;
    let n = (r.path.length_m() / 0.05).ceil() as usize;
    for q in 0..=n {
        let p = r.path.pose_at(r.path.length_m() * q as f64 / n as f64);
        let dist = (p.x_m - obstacle.x_m).hypot(p.y_m - obstacle.y_m);
        assert!(
            dist >= obstacle.radius_m - 1e-9,
            "clearance {dist} < {}",
            obstacle.radius_m
        );
        peak = peak.max(p.along_cross_error(&lane).1.abs());
    }
    assert!((peak - t.peak_offset_m).abs() < 1e-3 && peak <= t.peak_offset_m + 1e-9);
    assert!(r.min_clearance_m >= -1e-9 && r.min_clearance_m < 1e-3);
    t
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn detours_are_smooth_constant_curvature_on_lane_and_clear(
        x_o in 60.0f64..140.0,
        frac in -0.995f64..0.995,
        radius in 0.1f64..6.0,
        rho_min in 0.5f64..15.0,
        heading in -PI..PI,
        sx in -100.0f64..100.0,
        sy in -100.0f64..100.0,
    ) {
        let params = AvoidParams { min_turn_radius_m: rho_min, ..AvoidParams::default() };
        let r_i = radius + params.inflation_m();
        let y_o = frac * r_i;
        let lane = Pose::new(sx, sy, heading);
        let path = Path::new(lane, vec![Segment::Line { length_m: 200.0 }]).unwrap();
        let (ox, oy) = to_world(lane, x_o, y_o);
        let r = plan(&path, &[Obstacle::circle(ox, oy, radius)], &params).unwrap();
        let t = check_detour(lane, 200.0, &r, Circle { x_m: ox, y_m: oy, radius_m: r_i });
        prop_assert_eq!(t.side, TriArc::preferred_side(y_o));
        prop_assert!(t.rho_m >= rho_min && t.rho_m >= r_i - 1e-12);
        prop_assert!((t.peak_offset_m - (r_i - y_o.abs())).abs() < 1e-9);
    }
}

#[test]
fn clear_lane_is_left_unchanged() {
    let p = case1();
    let params = AvoidParams::default();
    // 3.0 + 2.9 = 5.9 < 6.0: the lane at y = 0 clears an obstacle at y = 6.
    let r = plan(&p, &[Obstacle::circle(17.0, -6.0, 3.0)], &params).unwrap();
    assert_eq!(r.path, p);
    assert!(r.detours.is_empty());
    assert!((r.min_clearance_m - 0.1).abs() < 1e-9);
}

#[test]
fn several_obstacles_on_both_lanes_are_avoided_in_arc_length_order() {
    let lane1 = Path::new(
        Pose::default(),
        vec![
            Segment::Line { length_m: 120.0 },
            Segment::Arc {
                radius_m: 15.0,
                angle_deg: 180.0,
            },
            Segment::Line { length_m: 120.0 },
        ],
    )
    .unwrap();
    let obs = [
        Obstacle::circle(80.0, -0.5, 1.5),
        Obstacle::circle(25.0, 1.0, 2.0),
        Obstacle::circle(60.0, 29.0, 1.0),
    ];
    let params = AvoidParams::default();
    let r = plan(&lane1, &obs, &params).unwrap();
    assert_eq!(r.detours.len(), 3);
    let members: Vec<usize> = r.detours.iter().map(|d| d.obstacle.members[0]).collect();
    assert_eq!(members, vec![1, 0, 2]);
    assert_eq!(
        r.detours
            .iter()
            .map(|d| d.tri_arc.expect("tri-arc").side)
            .collect::<Vec<_>>(),
        vec![Side::Right, Side::Left, Side::Right]
    );
    assert!(r.detours.windows(2).all(|w| w[0].end_s_m < w[1].start_s_m));
    assert_eq!(r.path.segments().len(), 3 + 3 * 4);
    assert!(r.path.end().distance_to(&lane1.end()) < 1e-9);
    // The second lane runs west: the obstacle at y = 29 is on its left, so it passes right (north).
    let d = &r.detours[2];
    assert_eq!(d.segment_index, 2);
    assert!(
        (d.tri_arc.expect("tri-arc").y_o_m - 1.0).abs() < 1e-9
            && (d.tri_arc.expect("tri-arc").x_o_m - 60.0).abs() < 1e-9
    );
    assert!(r.min_clearance_m >= -1e-9);
    for (k, o) in obs.iter().enumerate() {
        let c = Circle {
            radius_m: o.radius_m + params.inflation_m(),
            ..o.as_circle()
        };
        let (cl, _, _) = sampled_clearance(&r.path, &[c], 0.05).unwrap();
        assert!(cl >= -1e-9, "obstacle {k}: {cl}");
    }
}

#[test]
fn refusals_are_typed() {
    let p = case1();
    let params = AvoidParams::default();
    // On the turn: no tri-circular arc there, so the search planner finds the route.
    let r = plan(&p, &[Obstacle::circle(44.0, 12.0, 1.0)], &params).expect("searched");
    assert_eq!(r.detours.len(), 1);
    assert!(r.detours[0].tri_arc.is_none());
    assert!(r.min_clearance_m >= -1e-6, "{}", r.min_clearance_m);
    // 0.1 m ahead of the start: a forward-only vehicle cannot turn away (a dead zone).
    match plan(&p, &[Obstacle::circle(4.0, 0.0, 1.0)], &params).unwrap_err() {
        AvoidError::Blocked {
            members,
            circles,
            from_s_m,
            narrowest_gap_m,
            ..
        } => {
            assert_eq!(members, vec![0]);
            assert_eq!(circles.len(), 1);
            assert!((circles[0].2 - 3.9).abs() < 1e-12, "{circles:?}");
            assert!(from_s_m < 0.2, "{from_s_m}");
            assert_eq!(narrowest_gap_m, None);
        }
        e => panic!("{e:?}"),
    }
    let bad = AvoidParams {
        sample_step_m: 0.5,
        ..params
    };
    let e = plan(&p, &[], &bad).unwrap_err();
    assert!(e.to_string().contains("avoid.sample_step_m = 0.5"), "{e}");
    let e = escape(&p, f64::NAN, &[], &params).unwrap_err();
    assert!(matches!(e, AvoidError::BadVehiclePosition { .. }));
}

#[test]
fn detours_that_would_overlap_merge_their_obstacles() {
    let p = Path::new(Pose::default(), vec![Segment::Line { length_m: 200.0 }]).unwrap();
    let params = AvoidParams::default();
    // Inflated circles (r 3.9) 9 m apart do not overlap, but each detour spans ±7.9 m.
    let obs = [
        Obstacle::circle(90.0, 0.0, 1.0),
        Obstacle::circle(99.0, 0.0, 1.0),
    ];
    let r = plan(&p, &obs, &params).unwrap();
    assert_eq!(r.detours.len(), 1);
    let d = &r.detours[0];
    assert_eq!(d.obstacle.members, vec![0, 1]);
    assert!((d.obstacle.circle.radius_m - 8.4).abs() < 1e-9);
    assert!((d.obstacle.circle.x_m - 94.5).abs() < 1e-9);
    assert!(r.min_clearance_m >= -1e-9);
}

#[test]
fn a_neighbour_beside_the_lane_pushes_the_detour_to_the_other_side() {
    let p = Path::new(Pose::default(), vec![Segment::Line { length_m: 200.0 }]).unwrap();
    // A long, shallow detour (ρ = 12 m) so a neighbour off the lane can sit in its way.
    let params = AvoidParams {
        min_turn_radius_m: 12.0,
        ..AvoidParams::default()
    };
    // y_o = +1 prefers the right side, but a second obstacle sits there: 4 m off the lane (its
    // R_i is 3.9 m, so it does not touch the lane) and 8.6 m from the first (no overlap).
    let obs = [
        Obstacle::circle(100.0, 1.0, 1.0),
        Obstacle::circle(107.0, -4.0, 1.0),
    ];
    let preferred = TriArc::design(100.0, 1.0, 3.9, 12.0, Side::Right).unwrap();
    assert_eq!(TriArc::preferred_side(1.0), Side::Right);
    assert!((preferred.peak_offset_m - 2.9).abs() < 1e-12);
    let r = plan(&p, &obs, &params).unwrap();
    assert_eq!(r.detours.len(), 1);
    assert_eq!(r.detours[0].tri_arc.expect("tri-arc").side, Side::Left);
    assert_eq!(r.detours[0].obstacle.members, vec![0]);
    assert!((r.detours[0].tri_arc.expect("tri-arc").peak_offset_m - 4.9).abs() < 1e-12);
    assert!(r.min_clearance_m >= -1e-9);
    // Blocked on both sides: the obstacles merge and the detour goes around all of them.
    let obs3 = [
        obs[0].clone(),
        obs[1].clone(),
        Obstacle::circle(107.5, 6.0, 1.0),
    ];
    let r = plan(&p, &obs3, &params).unwrap();
    assert_eq!(r.detours.len(), 1);
    assert_eq!(r.detours[0].obstacle.members, vec![0, 1, 2]);
    assert!(r.min_clearance_m >= -1e-9);
    for o in &obs3 {
        let c = Circle {
            radius_m: o.radius_m + 2.9,
            ..o.as_circle()
        };
        assert!(r.detours[0].obstacle.circle.contains_circle(&c, 1e-9));
    }
}

/// A grid with a U-shaped ridge (walls y = ±5 from x = 50 to 60, closing wall at x = 60) that
/// opens west towards a lane along y = 0.
fn u_ridge() -> Terrain {
    let (nc, nr, cs) = (200, 120, 0.5);
    let dist_to_u = |x: f64, y: f64| {
        let seg = |(ax, ay): (f64, f64), (bx, by): (f64, f64)| {
            let (dx, dy) = (bx - ax, by - ay);
            let t = (((x - ax) * dx + (y - ay) * dy) / (dx * dx + dy * dy)).clamp(0.0, 1.0);
            (x - ax - t * dx).hypot(y - ay - t * dy)
        };
        seg((50.0, 5.0), (60.0, 5.0))
            .min(seg((60.0, 5.0), (60.0, -5.0)))
            .min(seg((60.0, -5.0), (50.0, -5.0)))
    };
    let mut z = Vec::new();
    for row in 0..nr {
        for col in 0..nc {
            let x = (col as f64 + 0.5) * cs;
            let y = -30.0 + ((nr - 1 - row) as f64 + 0.5) * cs;
            z.push(-4000.0 + 0.01 * x + (1.0 - dist_to_u(x, y)).max(0.0));
        }
    }
    Terrain::new(nc, nr, cs, 0.0, -30.0, z).unwrap()
}

#[test]
fn u_shaped_ridge_is_one_dead_zone_and_the_vehicle_reverses_out_of_it() {
    let g = u_ridge();
    let obs = g.obstacles(&TerrainConfig::default()).unwrap();
    assert_eq!(obs.len(), 1, "{obs:?}");
    let o = &obs[0];
    // The circle covers the ridge and the pocket it surrounds.
    assert!(
        (o.centre_x_m - 55.25).abs() < 0.6 && o.centre_y_m.abs() < 0.3,
        "{o:?}"
    );
    assert!(o.radius_m > 7.5 && o.radius_m < 8.8, "{}", o.radius_m);
    for x in [51.0, 55.0, 58.5] {
        for y in [-3.5, 0.0, 3.5] {
            assert!(
                o.as_circle().contains_point(x, y, 0.0),
                "pocket point ({x},{y})"
            );
        }
    }
    let lane = Path::new(Pose::default(), vec![Segment::Line { length_m: 100.0 }]).unwrap();
    let params = AvoidParams::default();
    let dz = dead_zone(&lane, o, params.inflation_m()).unwrap();
    assert_eq!(dz.segment_index, 0);
    assert!(dz.block_along_m > 58.5 && dz.block_along_m < 60.0, "{dz:?}");
    assert!(dz.left_wall_along_m < 50.0 && dz.right_wall_along_m < 50.0);
    // A round mound of similar size is not a dead zone.
    let mound = crate::route::obstacle::Obstacle {
        cells: o.cells.iter().filter(|c| c.x_m > 58.0).cloned().collect(),
        ..o.clone()
    };
    assert!(dead_zone(&lane, &mound, params.inflation_m()).is_none());

    // Planned from outside: a plain detour around the whole zone, sampled clear.
    let r_i = o.radius_m + params.inflation_m();
    let ahead = escape(&lane, 10.0, &obs, &params).unwrap();
    assert_eq!(ahead.reverse_m, 0.0);
    assert_eq!(ahead.resume_s_m, 10.0);
    let t = check_detour(
        Pose::default(),
        100.0,
        &ahead.plan,
        Circle {
            radius_m: r_i,
            ..o.as_circle()
        },
    );
    // Vehicle already inside the pocket at s = 55: back out to the detour start first.
    let inside = escape(&lane, 55.0, &obs, &params).unwrap();
    eprintln!(
        "u-ridge: centre ({:.4}, {:.4}) R {:.4} cells {}; dz {:?}; side {:?} rho {:.4} start {:.4} end {:.4} peak {:.4}; reverse {:.4} resume {:.4}; min clearance {:.2e}",
        o.centre_x_m,
        o.centre_y_m,
        o.radius_m,
        o.cells.len(),
        dz,
        t.side,
        t.rho_m,
        t.start_along_m(),
        t.end_along_m(),
        t.peak_offset_m,
        inside.reverse_m,
        inside.resume_s_m,
        inside.plan.min_clearance_m
    );
    assert!(o.as_circle().contains_point(55.0, 0.0, 0.0));
    assert!((inside.reverse_m - (55.0 - t.start_along_m())).abs() < 1e-9);
    assert!((inside.resume_s_m - t.start_along_m()).abs() < 1e-9);
    assert_eq!(inside.plan.path, ahead.plan.path);
    let resume = inside.plan.path.pose_at(inside.resume_s_m);
    assert!(resume.distance_to(&Pose::new(55.0 - inside.reverse_m, 0.0, 0.0)) < 1e-9);
    // Past the zone nothing is left to avoid.
    let past = escape(&lane, 90.0, &obs, &params).unwrap();
    assert!(past.plan.detours.is_empty() && past.reverse_m == 0.0);
}

#[test]
fn case2_fixture_detour_on_case1_path() {
    let text = include_str!("../../../tests/data/case2-terrain.asc");
    let g = Terrain::from_asc_str(text, "case2-terrain.asc").unwrap();
    let obs = g.obstacles(&TerrainConfig::default()).unwrap();
    assert_eq!(obs.len(), 1);
    let params = AvoidParams::default();
    let r = plan(&case1(), &obs, &params).unwrap();
    let o = &obs[0];
    let r_i = o.radius_m + params.inflation_m();
    let t = check_detour_prefix(
        &r,
        Circle {
            radius_m: r_i,
            ..o.as_circle()
        },
    );
    eprintln!(
        "case2: obstacle centre ({:.4}, {:.4}) R {:.4} cells {}; R_i {:.4}; side {:?} rho {:.4} theta {:.4} deg dx {:.4} start {:.4} end {:.4} peak {:.4}; path length {:.4} (was {:.4}); min clearance {:.2e}",
        o.centre_x_m,
        o.centre_y_m,
        o.radius_m,
        o.cells.len(),
        r_i,
        t.side,
        t.rho_m,
        t.theta_rad.to_degrees(),
        t.half_span_m,
        t.start_along_m(),
        t.end_along_m(),
        t.peak_offset_m,
        r.path.length_m(),
        case1().length_m(),
        r.min_clearance_m
    );
    // The mound is symmetric about (17, 0.5); its impassable cells reach 3.905 m (corners).
    assert!((o.centre_x_m - 17.0).abs() < 1e-6 && (o.centre_y_m - 0.5).abs() < 1e-6);
    assert!((o.radius_m - 3.9051).abs() < 1e-4, "{}", o.radius_m);
    // Obstacle left of the lane (y_o = +0.5) → pass right; ρ = R_i = 6.805 > ρ_min = 5.
    assert_eq!(t.side, Side::Right);
    assert!((t.rho_m - r_i).abs() < 1e-12);
    assert!((t.peak_offset_m - (r_i - 0.5)).abs() < 1e-9);
    assert!((t.theta_rad.to_degrees() - 57.538).abs() < 1e-3);
    assert!((t.start_along_m() - 5.5164).abs() < 1e-3 && (t.end_along_m() - 28.4836).abs() < 1e-3);
    assert!((r.path.length_m() - 103.7843).abs() < 1e-3);
    assert!(r.path.end().distance_to(&case1().end()) < 1e-9);
}

/// Geometry checks for a plan whose first segment is the detoured lane starting at the origin.
fn check_detour_prefix(r: &Replan, obstacle: Circle) -> TriArc {
    assert_eq!(r.detours.len(), 1);
    let t = r.detours[0].tri_arc.expect("tri-arc");
    let n = (r.path.length_m() / 0.05).ceil() as usize;
    for q in 0..=n {
        let p = r.path.pose_at(r.path.length_m() * q as f64 / n as f64);
        assert!((p.x_m - obstacle.x_m).hypot(p.y_m - obstacle.y_m) >= obstacle.radius_m - 1e-9);
    }
    let s1 = r.detours[0].start_s_m;
    let s4 = r.detours[0].end_s_m;
    let (a, b) = (r.path.pose_at(s1), r.path.pose_at(s4));
    assert!(a.y_m.abs() < 1e-9 && b.y_m.abs() < 1e-9);
    assert!(wrap_angle(b.heading_rad).abs() < 1e-9);
    t
}
