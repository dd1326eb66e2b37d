//! Paper Case 2 and the dead zone in closed loop, and `benthic plan` as a user runs it.

use benthic::correction::Calibration;
use benthic::node::clock::ManualClock;
use benthic::node::runner::run_closed_loop;
use benthic::scenario::Scenario;
use benthic::supervisor::ControllerChoice;
use std::process::Command;

#[test]
fn case2_detour_keeps_every_footprint_clear_and_akf_inside_the_corridor() {
    let s = Scenario::builtin("case2").unwrap();
    assert_eq!(s.obstacles.len(), 1);
    for c in ControllerChoice::PAPER {
        for correction in [true, false] {
            let r = run_closed_loop(
                &s,
                c,
                correction,
                &Calibration::paper_2024(),
                &ManualClock::default(),
            )
            .unwrap();
            let clearance = r.min_clearance_m.unwrap();
            eprintln!(
                "{} corr={correction}: max {:.3} m, clearance {clearance:.3} m",
                c.as_str(),
                r.tracking.max_m
            );
            assert!(
                clearance > 0.0,
                "{}: footprint entered the obstacle ({clearance})",
                c.as_str()
            );
            if c == ControllerChoice::MpcAkf && correction {
                assert!(r.tracking.max_m <= 0.6, "MPC+AKF max {}", r.tracking.max_m);
            }
            // The vehicle really went around: some reference sample lies well off the lane.
            assert!(
                r.records
                    .iter()
                    .any(|x| x.reference.y_m < -5.0 || x.reference.y_m > 6.0)
            );
        }
    }
}

#[test]
fn dead_zone_is_avoided_as_one_obstacle() {
    let s = Scenario::builtin("dead-zone").unwrap();
    assert_eq!(s.obstacles.len(), 1, "the U-shaped ridge is one obstacle");
    let r = run_closed_loop(
        &s,
        ControllerChoice::MpcAkf,
        true,
        &Calibration::paper_2024(),
        &ManualClock::default(),
    )
    .unwrap();
    assert!(r.min_clearance_m.unwrap() > 0.0);
    assert!(r.tracking.max_m <= 0.6, "max {}", r.tracking.max_m);
}

#[test]
fn plan_cli_writes_route_geojson_and_svg() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_benthic"))
        .args(["plan", "--terrain", "tests/data/case2-terrain.asc", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("1 obstacle(s), 1 detour(s)"), "{text}");
    let gj: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("route.geojson")).unwrap())
            .unwrap();
    assert_eq!(gj["type"], "FeatureCollection");
    let coords = gj["features"][0]["geometry"]["coordinates"]
        .as_array()
        .unwrap();
    assert!(coords.len() > 100);
    let min_y = coords
        .iter()
        .map(|c| c[1].as_f64().unwrap())
        .fold(f64::MAX, f64::min);
    assert!(
        min_y < -6.0,
        "the detour passes south of the mound: {min_y}"
    );
    let svg = std::fs::read_to_string(dir.path().join("plan.svg")).unwrap();
    assert!(svg.starts_with("<svg"));
    let csv = std::fs::read_to_string(dir.path().join("route.csv")).unwrap();
    assert!(csv.starts_with("s_m,x_m,y_m,heading_rad,curvature_1_per_m"));
}

#[test]
fn bad_terrain_file_names_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.asc");
    std::fs::write(
        &p,
        "ncols 3\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\nNODATA_value -9999\n1 2 3\n4 x 6\n",
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_benthic"))
        .args(["plan", "--terrain"])
        .arg(&p)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    // The 'x' is line 8, column 3 of the file: `path:line:column:` as compilers print it
    // (stderr also carries a timestamp, so loose digit checks would always pass).
    assert!(err.contains("bad.asc:8:3:"), "{err}");
}
