use super::*;
use crate::route::avoid::plan as tri_plan;
use crate::route::obstacle::Obstacle;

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

fn inflated(o: &[Obstacle], params: &AvoidParams) -> Vec<InflatedObstacle> {
    crate::route::obstacle::inflate_and_merge(o, params.inflation_m()).unwrap()
}

/// Every arc at least the turning radius; the clearance to every inflated circle ≥ 0; no
/// detour loops around itself.
fn check(r: &Replan, params: &AvoidParams) {
    for d in &r.detours {
        let parts = slice(&r.path, d.start_s_m, d.end_s_m);
        let turn = turning_rad(&parts).to_degrees();
        assert!(turn <= 400.0, "a detour turning {turn:.0} deg in all");
    }
    for s in r.path.segments() {
        if let Segment::Arc { radius_m, .. } = s {
            assert!(
                *radius_m >= params.min_turn_radius_m - 1e-9,
                "arc of {radius_m} m"
            );
        }
    }
    let circles: Vec<Circle> = r.obstacles.iter().map(|c| c.circle).collect();
    let (cl, i, s) = sampled_clearance(&r.path, &circles, 0.02).unwrap();
    assert!(cl >= -1e-5, "clearance {cl} to circle {i} at s = {s}");
}

#[test]
fn an_obstacle_on_the_turn_is_passed_and_the_route_rejoined() {
    let p = case1();
    let params = AvoidParams::default();
    let o = [Obstacle::circle(44.0, 10.0, 1.5)];
    assert!(matches!(
        tri_plan(&p, &o, &AvoidParams { ..params }).map(|r| r.detours[0].tri_arc.is_none()),
        Ok(true)
    ));
    let r = plan(&p, &inflated(&o, &params), &params, None).unwrap();
    check(&r, &params);
    assert_eq!(r.detours.len(), 1);
    let d = &r.detours[0];
    // The prefix before the departure is the original route; the end is the route's end.
    for s in [0.0, 5.0, d.original_start_s_m] {
        assert!(r.path.pose_at(s).distance_to(&p.pose_at(s)) < 1e-9);
    }
    assert!(
        r.path.end().distance_to(&p.end()) < 1e-6,
        "{:?}",
        r.path.end()
    );
    assert!(d.original_end_s_m > d.original_start_s_m);
    assert_eq!(r.shortened_at_m, None);
    assert!(
        r.path.segments().len() < 20,
        "{} segments",
        r.path.segments().len()
    );
}

#[test]
fn a_ridge_too_long_for_its_lane_is_passed_through_the_turn() {
    // The U-ridge of the issue: inflated radius 9.9 m in the middle of the 34 m return lane, a
    // tri-circular arc 34.3 m long.
    let p = case1();
    let params = AvoidParams::default();
    let o = [Obstacle::circle(17.0, 20.0, 7.0)];
    let tri = crate::route::avoid::plan_inflated(&p, inflated(&o, &params), &o, &params);
    let r = tri.expect("searched");
    check(&r, &params);
    eprintln!(
        "{:?} shortened at {:?}",
        r.path.segments(),
        r.shortened_at_m
    );
    assert!(r.detours[0].tri_arc.is_none());
    let d = &r.detours[0];
    assert!(
        d.original_start_s_m < 34.0 + 31.4,
        "departs in the turn or before: {}",
        d.original_start_s_m
    );
}

#[test]
fn a_route_ending_inside_an_obstacle_is_shortened_and_says_where() {
    let p = Path::new(Pose::default(), vec![Segment::Line { length_m: 40.0 }]).unwrap();
    let params = AvoidParams::default();
    let o = [Obstacle::circle(40.0, 0.0, 2.0)];
    let r = plan(&p, &inflated(&o, &params), &params, None).unwrap();
    check(&r, &params);
    let at = r.shortened_at_m.expect("shortened");
    // The circle (r 4.9) starts at 35.1 m; the route ends half a turning radius before it.
    assert!((at - (35.1 - 2.5)).abs() < 0.2, "{at}");
    assert!((r.path.length_m() - at).abs() < 1e-9);
    assert!(r.detours.is_empty());
}

#[test]
fn a_map_blocked_within_its_bounds_is_refused_naming_the_circles_and_the_gap() {
    let p = Path::new(Pose::default(), vec![Segment::Line { length_m: 60.0 }]).unwrap();
    let params = AvoidParams::default();
    // Two overlapping circles across the lane, the survey 16 m wide.
    let o = [
        Obstacle::circle(30.0, 3.0, 3.0),
        Obstacle::circle(30.0, -3.0, 3.0),
    ];
    let bounds = Region {
        min_x_m: -5.0,
        min_y_m: -8.0,
        max_x_m: 70.0,
        max_y_m: 8.0,
    };
    let e = plan(&p, &inflated(&o, &params), &params, Some(bounds)).unwrap_err();
    match &e {
        AvoidError::Blocked {
            circles,
            narrowest_gap_m,
            from_s_m,
            to_s_m,
            ..
        } => {
            assert!(!circles.is_empty());
            assert!(from_s_m < to_s_m);
            if circles.len() > 1 {
                assert!(
                    narrowest_gap_m.is_some_and(|g| g < 0.0),
                    "{narrowest_gap_m:?}"
                );
            }
        }
        other => panic!("{other:?}"),
    }
    let text = e.to_string();
    assert!(
        text.contains("blocked") && text.contains("narrowest gap"),
        "{text}"
    );
    // Without the bounds the same map is passable: around the outside.
    let r = plan(&p, &inflated(&o, &params), &params, None).unwrap();
    check(&r, &params);
}

#[test]
fn obstacles_crowding_a_lane_on_both_sides_are_threaded_or_passed() {
    // A slalom the tri-circular arcs cannot do one by one (their detours collide).
    let p = Path::new(Pose::default(), vec![Segment::Line { length_m: 120.0 }]).unwrap();
    let params = AvoidParams::default();
    let o = [
        Obstacle::circle(30.0, 1.0, 2.0),
        Obstacle::circle(40.0, -1.5, 2.0),
        Obstacle::circle(52.0, 2.0, 2.5),
    ];
    let r = plan(&p, &inflated(&o, &params), &params, None).unwrap();
    check(&r, &params);
    assert!(r.path.end().distance_to(&p.end()) < 1e-6);
}

#[test]
fn slice_and_merge_keep_the_geometry() {
    let p = case1();
    let parts = slice(&p, 10.0, 60.0);
    let total: f64 = parts.iter().map(Segment::length_m).sum();
    assert!((total - 50.0).abs() < 1e-9);
    let end = dubins::integrate(p.pose_at(10.0), &parts);
    assert!(end.distance_to(&p.pose_at(60.0)) < 1e-9);
    let merged = merge(vec![
        Segment::Line { length_m: 1.0 },
        Segment::Line { length_m: 2.0 },
        Segment::Arc {
            radius_m: 5.0,
            angle_deg: 10.0,
        },
        Segment::Arc {
            radius_m: 5.0,
            angle_deg: 5.0,
        },
        Segment::Arc {
            radius_m: 5.0,
            angle_deg: -5.0,
        },
    ]);
    assert_eq!(merged.len(), 3);
    assert_eq!(merged[0], Segment::Line { length_m: 3.0 });
}
