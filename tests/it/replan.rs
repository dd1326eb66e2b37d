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

/// The awkward maps of tests/data/awkward/ (scripts/make-awkward-grids.py): obstacles at a lane
/// end, on the turn, at the survey's edge, a ridge and NODATA where lanes end, two mounds
/// crowding a lane. Each gives a route (searched where the tri-circular arc cannot fit,
/// shortened where the route ends in an obstacle), clear of every inflated obstacle, with no
/// arc tighter than the turning radius, on the mapped ground; and closed loop over it, MPC+AKF
/// keeps its footprint clear and within 0.6 m of the re-planned route.
#[test]
fn awkward_maps_always_give_a_clear_route_that_the_vehicle_tracks() {
    use benthic::route::avoid::AvoidParams;
    use benthic::route::path::Segment;
    use benthic::route::terrain::TerrainConfig;
    let case1 = Scenario::builtin("case1").unwrap();
    let avoid = AvoidParams {
        margin_m: 1.0,
        min_turn_radius_m: 10.0,
        ..AvoidParams::default()
    };
    let slope = TerrainConfig {
        max_slope_deg: 10.0,
    };
    // (grid, searched detours, shortened)
    let expect = [
        ("lane-end", 1, false),
        ("in-turn", 1, false),
        ("survey-edge", 0, false),
        ("ridge-return-lane", 0, true),
        ("nodata-lane-end", 0, true),
        ("crowded-lane", 1, false),
    ];
    for (name, searched, shortened) in expect {
        let file = format!(
            "{}/tests/data/awkward/{name}.asc",
            env!("CARGO_MANIFEST_DIR")
        );
        let text = std::fs::read_to_string(&file).unwrap();
        let terrain = benthic::plan::terrain_from_str(&text, &file).unwrap();
        let p = benthic::plan::plan_route(&terrain, &case1.path, &slope, &avoid)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let r = &p.replan;
        let n_searched = r.detours.iter().filter(|d| d.tri_arc.is_none()).count();
        eprintln!(
            "{name}: {} obstacle(s), {} detour(s) ({n_searched} searched), route {:.2} -> {:.2} m, shortened at {:?}, clearance {:.3} m",
            p.obstacles.len(),
            r.detours.len(),
            p.original.length_m(),
            r.path.length_m(),
            r.shortened_at_m,
            r.min_clearance_m
        );
        assert_eq!(n_searched, searched, "{name}");
        assert_eq!(r.shortened_at_m.is_some(), shortened, "{name}");
        assert!(r.min_clearance_m >= -1e-6, "{name}: {}", r.min_clearance_m);
        for s in r.path.segments() {
            if let Segment::Arc { radius_m, .. } = s {
                assert!(*radius_m >= 10.0 - 1e-9, "{name}: arc of {radius_m} m");
            }
        }
        let e = terrain.extent();
        for k in 0..=(r.path.length_m() * 10.0) as usize {
            let q = r.path.pose_at(k as f64 / 10.0);
            assert!(
                q.x_m >= e.min_x_m
                    && q.x_m <= e.max_x_m
                    && q.y_m >= e.min_y_m
                    && q.y_m <= e.max_y_m,
                "{name}: off the map at {q:?}"
            );
        }
        // Closed loop: Case 2's settings over this terrain, for as many cycles as the
        // re-planned route is long at 1 m/s.
        let scenario = include_str!("../../scenarios/case2.toml")
            .replace(
                "terrain = \"case2-terrain.asc\"",
                &format!("terrain = {file:?}"),
            )
            .replace(
                "cycles = 106",
                &format!("cycles = {}", r.path.length_m().floor() as usize),
            );
        let s = Scenario::from_toml_str_with(&scenario, name, &|f: &str| {
            std::fs::read_to_string(f).map_err(|e| e.to_string())
        })
        .unwrap_or_else(|e| panic!("{name}: {e}"));
        let run = run_closed_loop(
            &s,
            ControllerChoice::MpcAkf,
            true,
            &Calibration::paper_2024(),
            &ManualClock::default(),
        )
        .unwrap_or_else(|e| panic!("{name}: {e}"));
        let clearance = run.min_clearance_m.unwrap_or(f64::INFINITY);
        eprintln!(
            "{name} MPC+AKF: max {:.3} m rms {:.3} m, footprint clearance {clearance:.3} m, final {:?}",
            run.tracking.max_m, run.tracking.rms_m, run.final_mode
        );
        assert!(clearance > 0.0, "{name}: footprint clearance {clearance}");
        assert!(
            run.tracking.max_m <= 0.6,
            "{name}: max {}",
            run.tracking.max_m
        );
    }
}
