use super::*;
use crate::model::wrap_angle;
use std::f64::consts::PI;

/// Every joint: the next segment starts where and how the previous one ended, checked from
/// positions just either side of the joint (the Path chains poses, so this guards the turn
/// geometry rather than the chaining).
fn assert_continuous(p: &Path) {
    let mut s = 0.0;
    for seg in &p.segments()[..p.segments().len() - 1] {
        s += seg.length_m();
        let (a, b) = (p.pose_at(s - 1e-6), p.pose_at(s + 1e-6));
        assert!(a.distance_to(&b) < 2.1e-6, "gap at s = {s}");
        assert!(
            wrap_angle(a.heading_rad - b.heading_rad).abs() < 1e-6,
            "kink at s = {s}"
        );
    }
}

fn lanes_of(p: &Path) -> Vec<(Pose, f64)> {
    let mut s = 0.0;
    let mut out = Vec::new();
    for seg in p.segments() {
        if let Segment::Line { length_m } = *seg {
            out.push((p.pose_at(s), length_m));
        }
        s += seg.length_m();
    }
    out
}

#[test]
fn semicircle_turns_when_spacing_is_twice_the_radius() {
    let cfg = LawnmowerConfig {
        width_m: 34.0,
        height_m: 20.0,
        lane_spacing_m: 20.0,
        turn_radius_m: 10.0,
        ..LawnmowerConfig::default()
    };
    let p = lawnmower(&cfg, 5.0).unwrap();
    // Exactly Case 1's route.
    assert_eq!(
        p.segments(),
        &[
            Segment::Line { length_m: 34.0 },
            Segment::Arc {
                radius_m: 10.0,
                angle_deg: 180.0
            },
            Segment::Line { length_m: 34.0 }
        ]
    );
    assert!((p.length_m() - (68.0 + 10.0 * PI)).abs() < 1e-12);
}

#[test]
fn lane_count_length_and_continuity_for_all_turn_kinds() {
    for (spacing, radius, turn_len) in [
        (10.0, 5.0, 5.0 * PI),
        (16.0, 5.0, 5.0 * PI + 6.0),
        (4.5, 5.0, f64::NAN), // bulb
    ] {
        let cfg = LawnmowerConfig {
            origin_x_m: 100.0,
            origin_y_m: -20.0,
            width_m: 250.0,
            height_m: 4.0 * spacing + 0.5,
            lane_spacing_m: spacing,
            heading_deg: 30.0,
            turn_radius_m: radius,
        };
        let p = lawnmower(&cfg, 5.0).unwrap();
        assert_eq!(cfg.lane_count(), 5);
        let lanes = lanes_of(&p);
        let lanes: Vec<_> = lanes.into_iter().filter(|l| l.1 == 250.0).collect();
        assert_eq!(lanes.len(), 5);
        let h0 = 30f64.to_radians();
        for (k, (start, _)) in lanes.iter().enumerate() {
            // Lane k lies k·spacing to the left of the first, alternating direction.
            let (along, across) = start.along_cross_error(&Pose::new(100.0, -20.0, h0));
            assert!(
                (across - k as f64 * spacing).abs() < 1e-9,
                "lane {k} offset {across}"
            );
            let expect_along = if k % 2 == 0 { 0.0 } else { 250.0 };
            assert!(
                (along - expect_along).abs() < 1e-9,
                "lane {k} start {along}"
            );
            let dir = if k % 2 == 0 { h0 } else { h0 + PI };
            assert!(wrap_angle(start.heading_rad - dir).abs() < 1e-9);
        }
        let turn = if turn_len.is_nan() {
            u_turn(spacing, radius, true)
                .iter()
                .map(Segment::length_m)
                .sum()
        } else {
            turn_len
        };
        assert!((p.length_m() - (5.0 * 250.0 + 4.0 * turn)).abs() < 1e-9);
        assert_continuous(&p);
        // Turns keep their radius: |curvature| is 0 or 1/r everywhere.
        let n = (p.length_m() / 0.5) as usize;
        for q in 0..n {
            let k = p.curvature_at(q as f64 * 0.5).abs();
            assert!(k == 0.0 || (k - 1.0 / radius).abs() < 1e-12);
        }
    }
}

#[test]
fn bulb_turn_lands_on_the_next_lane() {
    let segs = u_turn(4.5, 5.0, true);
    let p = Path::new(Pose::default(), segs).unwrap();
    let e = p.end();
    assert!(e.x_m.abs() < 1e-9 && (e.y_m - 4.5).abs() < 1e-9, "{e:?}");
    assert!(wrap_angle(e.heading_rad - PI).abs() < 1e-9);
    let right = Path::new(Pose::default(), u_turn(4.5, 5.0, false))
        .unwrap()
        .end();
    assert!(right.x_m.abs() < 1e-9 && (right.y_m + 4.5).abs() < 1e-9);
}

#[test]
fn bad_lawnmower_config_names_the_field() {
    let cfg = LawnmowerConfig {
        turn_radius_m: 3.0,
        ..LawnmowerConfig::default()
    };
    let e = lawnmower(&cfg, 5.0).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("lawnmower.turn_radius_m = 3 is out of range; allowed 5..="),
        "{e}"
    );
    let cfg = LawnmowerConfig {
        lane_spacing_m: f64::NAN,
        ..LawnmowerConfig::default()
    };
    assert!(
        lawnmower(&cfg, 5.0)
            .unwrap_err()
            .to_string()
            .contains("lane_spacing_m")
    );
    let cfg = LawnmowerConfig {
        height_m: 1e6,
        lane_spacing_m: 1.0,
        ..LawnmowerConfig::default()
    };
    assert!(
        lawnmower(&cfg, 5.0)
            .unwrap_err()
            .to_string()
            .contains("lanes")
    );
}

const CASE1_TOML: &str = r#"
start = { x_m = 0.0, y_m = 0.0, heading_deg = 0.0 }
[[segment]]
type = "line"
length_m = 34.0
[[segment]]
type = "arc"
radius_m = 10.0
angle_deg = 180.0
[[segment]]
type = "line"
length_m = 34
"#;

#[test]
fn route_files_parse_and_round_trip() {
    let p = route_from_toml_str(CASE1_TOML, "case1.toml").unwrap();
    assert_eq!(p.segments().len(), 3);
    assert!((p.length_m() - (68.0 + 10.0 * PI)).abs() < 1e-12);
    let cfg = LawnmowerConfig {
        origin_x_m: 3.25,
        origin_y_m: -7.5,
        heading_deg: 37.0,
        lane_spacing_m: 7.3,
        turn_radius_m: 5.0,
        ..LawnmowerConfig::default()
    };
    for path in [p, lawnmower(&cfg, 5.0).unwrap()] {
        let t = route_from_toml_str(&route_to_toml_string(&path), "rt.toml").unwrap();
        assert_eq!(t.segments(), path.segments());
        assert!(t.start().distance_to(&path.start()) == 0.0);
        assert!((t.start().heading_rad - path.start().heading_rad).abs() < 1e-15);
        let c = route_from_csv_str(&route_to_csv_string(&path), "rt.csv", path.start()).unwrap();
        assert_eq!(c, path);
    }
    let csv = "# case 1\ntype,length_m,radius_m,angle_deg\nline,34,,\narc,,10,180\nline,34,,\n";
    let c = route_from_csv_str(csv, "case1.csv", Pose::default()).unwrap();
    assert_eq!(
        c.segments(),
        route_from_toml_str(CASE1_TOML, "x").unwrap().segments()
    );
}

fn syntax_at(e: LawnmowerError) -> (String, usize, usize, String) {
    match e {
        LawnmowerError::Syntax {
            origin,
            line,
            column,
            message,
        } => (origin, line, column, message),
        other => panic!("expected a syntax error, got {other:?}"),
    }
}

#[test]
fn bad_route_files_name_origin_line_and_column() {
    let (o, l, c, m) = syntax_at(
        route_from_toml_str(&CASE1_TOML.replace("\"arc\"", "\"spiral\""), "r.toml").unwrap_err(),
    );
    // Segment-level errors point at the segment's `[[segment]]` header.
    assert_eq!((o.as_str(), l, c), ("r.toml", 6, 1));
    assert!(m.starts_with("segment 1:") && m.contains("spiral"), "{m}");
    let (_, l, _, m) = syntax_at(
        route_from_toml_str(&CASE1_TOML.replace("radius_m", "radius"), "r.toml").unwrap_err(),
    );
    assert_eq!(l, 6);
    assert!(m.contains("unknown field `radius`"), "{m}");
    let (_, l, c, _) = syntax_at(
        route_from_toml_str(
            &CASE1_TOML.replace("length_m = 34.0", "length_m = x"),
            "r.toml",
        )
        .unwrap_err(),
    );
    assert_eq!((l, c), (5, 12));
    let e = route_from_toml_str(
        &CASE1_TOML.replace("length_m = 34\n", "length_m = -1\n"),
        "r.toml",
    )
    .unwrap_err();
    assert!(matches!(
        e,
        LawnmowerError::Route {
            source: RouteError::BadSegment {
                index: 2,
                field: "length_m",
                ..
            },
            ..
        }
    ));
    assert!(e.to_string().starts_with("r.toml: route segment 2"), "{e}");

    let csv = "type,length_m,radius_m,angle_deg\nline,34,,\narc,,10,1x80\n";
    let (_, l, c, m) = syntax_at(route_from_csv_str(csv, "r.csv", Pose::default()).unwrap_err());
    assert_eq!((l, c), (3, 9));
    assert!(m.contains("1x80"));
    let (_, l, c, _) = syntax_at(
        route_from_csv_str(
            "type,length_m,radius_m,angle_deg\nline,34,2,\n",
            "r.csv",
            Pose::default(),
        )
        .unwrap_err(),
    );
    assert_eq!((l, c), (2, 9));
    let (_, l, c, _) = syntax_at(
        route_from_csv_str(
            "type,length_m,radius_m,angle_deg\nline,34,,,\n",
            "r.csv",
            Pose::default(),
        )
        .unwrap_err(),
    );
    assert_eq!((l, c), (2, 11));
    let (_, l, c, m) = syntax_at(
        route_from_csv_str(
            "type,length_m,radius_m,angle_deg\nturn,34,,\n",
            "r.csv",
            Pose::default(),
        )
        .unwrap_err(),
    );
    assert_eq!((l, c), (2, 1));
    assert!(m.contains("turn"));
    let (_, l, c, _) = syntax_at(
        route_from_csv_str(
            "type,length_m,radius_m,angle_deg\narc,3,10,180\n",
            "r.csv",
            Pose::default(),
        )
        .unwrap_err(),
    );
    assert_eq!((l, c), (2, 5));
    let (_, l, _, _) =
        syntax_at(route_from_csv_str("kind,len\n", "r.csv", Pose::default()).unwrap_err());
    assert_eq!(l, 1);
}
