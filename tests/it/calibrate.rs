//! `benthic calibrate` and `benthic sim --chassis-test` as a user runs them, with numbers asserted.

use benthic::correction::{Calibration, InputUnit, TrackCurve};
use benthic::inputs::Track;
use benthic::model::VehicleParams;
use benthic::node::clock::ManualClock;
use benthic::node::runner::{RunResult, run_closed_loop};
use benthic::scenario::Scenario;
use benthic::sim::chassis::true_track_speed_mps;
use benthic::supervisor::ControllerChoice;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn benthic() -> Command {
    Command::new(env!("CARGO_BIN_EXE_benthic"))
}

fn ok(out: Output) -> String {
    assert!(
        out.status.success(),
        "exit {:?}\nstdout:\n{}\nstderr:\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

/// The paper's calibration with every coefficient scaled: a track believed `factor` × faster.
pub(crate) fn scaled_paper(factor: f64) -> Calibration {
    let mut c = Calibration::paper_2024();
    let curve = |t: &TrackCurve| {
        let coefficients = t
            .forward()
            .coefficients()
            .iter()
            .map(|k| k * factor)
            .collect();
        TrackCurve::new(InputUnit::RevPerS, coefficients, t.forward().range()).unwrap()
    };
    c.left = curve(&c.left);
    c.right = curve(&c.right);
    c.name = format!("paper-x{factor}");
    c
}

/// `benthic sim --chassis-test` on `scenario`, then `benthic calibrate --json` of its log: the
/// loaded calibration and the JSON report.
fn chassis_and_calibrate(
    dir: &Path,
    scenario: &str,
    name: &str,
) -> (Calibration, serde_json::Value) {
    let log = dir.join(format!("{name}.csv"));
    let text = ok(benthic()
        .args(["sim", "--scenario", scenario, "--chassis-test", "--out"])
        .arg(&log)
        .output()
        .unwrap());
    assert!(text.contains("1482 rows"), "{text}");
    let toml_path = dir.join(format!("cal/{name}.toml"));
    let svg = dir.join(format!("{name}.svg"));
    let stdout = ok(benthic()
        .arg("calibrate")
        .arg(&log)
        .arg("--out")
        .arg(&toml_path)
        .arg("--plot")
        .arg(&svg)
        .args(["--json", "--date", "2025-03-01"])
        .output()
        .unwrap());
    let j: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let toml = std::fs::read_to_string(&toml_path).unwrap();
    let c = Calibration::from_toml_str(&toml, &toml_path.display().to_string()).unwrap();
    let svg = std::fs::read_to_string(&svg).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("residuals"));
    (c, j)
}

fn numbers(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_f64().unwrap())
        .collect()
}

/// max |f_fit − f_true| over the calibrated range, f_true = paper × the scenario's track factor.
fn max_dev_to_truth(s: &Scenario, track: Track, curve: &TrackCurve) -> f64 {
    let [lo, hi] = curve.forward().range();
    let v = VehicleParams::default();
    (0..=1000)
        .map(|k| lo + (hi - lo) * k as f64 / 1000.0)
        .map(|w| (curve.track_speed_mps(w) - true_track_speed_mps(&s.truth, &v, track, w)).abs())
        .fold(0.0, f64::max)
}

fn run(s: &Scenario, calibration: &Calibration) -> RunResult {
    run_closed_loop(
        s,
        ControllerChoice::MpcKf,
        true,
        calibration,
        &ManualClock::default(),
    )
    .unwrap()
}

fn show(scenario: &str, name: &str, r: &RunResult) {
    eprintln!(
        "{scenario} MPC+KF, calibration {name:<10}: rms {:.4} m, max {:.4} m, lat_rms {:.4} m, lon_rms {:.4} m",
        r.tracking.rms_m, r.tracking.max_m, r.tracking.lat_rms_m, r.tracking.lon_rms_m
    );
}

#[test]
fn chassis_log_calibrates_back_to_the_truth_and_case1_tracks_better() {
    let dir = tempfile::tempdir().unwrap();
    let (fitted, j) = chassis_and_calibrate(dir.path(), "case1", "fitted");
    assert_eq!(fitted.name, "fitted");
    assert_eq!(fitted.meta.date.as_deref(), Some("2025-03-01"));
    assert_eq!(fitted.meta.tool_version.as_deref(), Some("benthic 0.1.0"));
    assert_eq!(
        fitted.meta.source_log_sha256.as_ref().map(String::len),
        Some(64)
    );
    assert_eq!(fitted.meta.source_logs[0].file, "fitted.csv");

    let s = Scenario::builtin("case1").unwrap();
    for (side, track, curve) in [
        ("left", Track::Left, &fitted.left),
        ("right", Track::Right, &fitted.right),
    ] {
        let t = &j["tracks"][side];
        assert_eq!(t["input_unit"], "rad/s");
        assert_eq!(t["points"], 8);
        let coefficients = numbers(&t["coefficients"]);
        assert_eq!(coefficients, curve.forward().coefficients());
        assert_eq!(
            t["degree"].as_u64().unwrap() as usize + 1,
            coefficients.len()
        );
        assert_eq!(numbers(&t["range"]), curve.forward().range().to_vec());
        assert!(t["rms_residual_mps"].as_f64().unwrap() < 2e-3);
        let dev = max_dev_to_truth(&s, track, curve);
        let [lo, hi] = curve.forward().range();
        eprintln!(
            "{side}: degree {}, max |f_fit - f_true| = {:.3} mm/s over [{lo:.3}, {hi:.3}] rad/s",
            t["degree"],
            dev * 1e3
        );
        // Stated tolerance: 1 cm/s; measured about 1.3 mm/s (left) and 0.6 mm/s (right).
        assert!(dev < 0.01, "{side}: {dev}");
        assert!(dev < 0.002, "{side}: {dev}");
    }

    // Case 1 with the fitted calibration against stale ones (paper-2024 is 2 % / 1 % off here).
    let with = run(&s, &fitted);
    let paper = run(&s, &Calibration::paper_2024());
    let fast = run(&s, &scaled_paper(1.1));
    let slow = run(&s, &scaled_paper(0.9));
    for (n, r) in [
        ("fitted", &with),
        ("paper-2024", &paper),
        ("paper x1.1", &fast),
        ("paper x0.9", &slow),
    ] {
        show("case1", n, r);
    }
    assert!(with.tracking.max_m <= 0.6);
    // The speed error shows along the track; it is what the calibration removes.
    assert!(with.tracking.lon_rms_m < paper.tracking.lon_rms_m);
    for stale in [&fast, &slow] {
        assert!(with.tracking.rms_m < 0.9 * stale.tracking.rms_m);
        assert!(with.tracking.lon_rms_m < 0.6 * stale.tracking.lon_rms_m);
    }
    // Laterally the paper calibration is on par here (its left/right asymmetry happens to
    // counter the skid-steering under-steer of the left turn): within 5 mm.
    assert!((with.tracking.rms_m - paper.tracking.rms_m).abs() < 0.005);
}

#[test]
fn worn_tracks_make_the_paper_calibration_stale_and_a_new_chassis_test_fixes_it() {
    let dir = tempfile::tempdir().unwrap();
    let worn_path = data("case1-worn-tracks.toml");
    let worn_arg = worn_path.display().to_string();
    let (fitted, _) = chassis_and_calibrate(dir.path(), &worn_arg, "worn");
    let worn =
        Scenario::from_toml_str(&std::fs::read_to_string(&worn_path).unwrap(), &worn_arg).unwrap();
    assert_eq!(worn.truth.track_factor.left, 0.95);
    for (track, curve) in [(Track::Left, &fitted.left), (Track::Right, &fitted.right)] {
        let dev = max_dev_to_truth(&worn, track, curve);
        eprintln!(
            "worn {track:?}: max |f_fit - f_true| = {:.3} mm/s",
            dev * 1e3
        );
        assert!(dev < 0.002, "{dev}");
    }
    let with = run(&worn, &fitted);
    let paper = run(&worn, &Calibration::paper_2024());
    show("case1-worn", "fitted", &with);
    show("case1-worn", "paper-2024", &paper);
    assert!(with.tracking.rms_m < 0.95 * paper.tracking.rms_m);
    assert!(with.tracking.lon_rms_m < 0.7 * paper.tracking.lon_rms_m);
    // With a calibration fitted to the vehicle, tracking no longer depends on its track
    // factors: the worn vehicle tracks like the default one with its own fitted calibration.
    let (fitted_default, _) = chassis_and_calibrate(dir.path(), "case1", "default");
    let default = run(&Scenario::builtin("case1").unwrap(), &fitted_default);
    assert!((with.tracking.rms_m - default.tracking.rms_m).abs() < 0.003);
    assert!((with.tracking.lon_rms_m - default.tracking.lon_rms_m).abs() < 0.003);
}

#[test]
fn small_fixture_log_json_has_the_documented_shape() {
    let out = ok(benthic()
        .arg("calibrate")
        .arg(data("chassis-small.csv"))
        .args(["--degree", "2", "--json"])
        .output()
        .unwrap());
    let j: serde_json::Value = serde_json::from_str(&out).unwrap();
    let tracks = j["tracks"].as_object().unwrap();
    assert_eq!(tracks.len(), 2);
    for side in ["left", "right"] {
        let t = &tracks[side];
        for key in [
            "coefficients",
            "input_unit",
            "range",
            "rms_residual_mps",
            "degree",
            "points",
        ] {
            assert!(!t[key].is_null(), "{side}.{key} missing");
        }
        assert_eq!(t["input_unit"], "rad/s");
        assert_eq!(t["degree"], 2);
        assert_eq!(t["points"], 5);
        let c = numbers(&t["coefficients"]);
        assert_eq!(c.len(), 3);
        // Ascending in rad/s: ≈ 0.04 m/s offset, ≈ 0.29–0.30 m/s per rad/s.
        assert!(
            (0.03..0.05).contains(&c[0]) && (0.27..0.31).contains(&c[1]),
            "{c:?}"
        );
        let r = numbers(&t["range"]);
        assert!(
            (r[0] - 0.7).abs() < 0.01 && (r[1] - 4.9).abs() < 0.01,
            "{r:?}"
        );
        assert!(t["rms_residual_mps"].as_f64().unwrap() < 1e-3);
        assert_eq!(t["steady_points"].as_array().unwrap().len(), 5);
    }
    // Without --out nothing is written and the text report says so.
    let text = ok(benthic()
        .arg("calibrate")
        .arg(data("chassis-small.csv"))
        .output()
        .unwrap());
    assert!(text.contains("left track: 5 steady point(s)"), "{text}");
    assert!(text.contains("calibration not written"), "{text}");
}

#[test]
fn paper_points_table_reproduces_the_paper_polynomial() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("paper-refit.toml");
    let stdout = ok(benthic()
        .arg("calibrate")
        .arg(data("chassis-points-paper.csv"))
        .args(["--degree", "4", "--json", "--out"])
        .arg(&out)
        .output()
        .unwrap());
    let j: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let paper = [0.041, 1.858, 0.165, 0.048, -0.002571];
    for side in ["left", "right"] {
        let c = numbers(&j["tracks"][side]["coefficients"]);
        assert_eq!(c.len(), 5);
        for (k, (got, rev)) in c.iter().zip(paper).enumerate() {
            let want = rev / std::f64::consts::TAU.powi(k as i32);
            assert!(
                ((got - want) / want).abs() < 1e-8,
                "c{k}: {got:e} vs {want:e}"
            );
        }
        assert!(j["tracks"][side]["rms_residual_mps"].as_f64().unwrap() < 1e-12);
    }
    let c = Calibration::from_toml_str(&std::fs::read_to_string(&out).unwrap(), "refit").unwrap();
    let p = Calibration::paper_2024();
    for v in [0.3, 1.0, 1.6] {
        let a = c.left.wheel_speed_for(v).wheel_speed_rad_s;
        let b = p.left.wheel_speed_for(v).wheel_speed_rad_s;
        assert!((a - b).abs() < 1e-9, "{v}: {a} vs {b}");
    }
}

#[test]
fn robust_flag_resists_an_outlier_point() {
    // The paper's points with one blunder of +3 cm/s on the left track at 0.4 rev/s.
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(data("chassis-points-paper.csv")).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let i = lines
        .iter()
        .position(|l| l.starts_with("left,2.51327"))
        .unwrap();
    let mut f: Vec<String> = lines[i].split(',').map(str::to_string).collect();
    f[2] = (f[2].parse::<f64>().unwrap() + 0.03).to_string();
    lines[i] = f.join(",");
    let path = dir.path().join("outlier.csv");
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    let fit = |robust: bool| {
        let mut cmd = benthic();
        cmd.arg("calibrate")
            .arg(&path)
            .args(["--degree", "4", "--json"]);
        if robust {
            cmd.arg("--robust");
        }
        let j: serde_json::Value = serde_json::from_str(&ok(cmd.output().unwrap())).unwrap();
        numbers(&j["tracks"]["left"]["coefficients"])
    };
    let paper = Calibration::paper_2024();
    let dev = |c: &[f64]| {
        (0..=100)
            .map(|k| 0.1 * std::f64::consts::TAU * (1.0 + 7.0 * k as f64 / 100.0))
            .map(|w| {
                let v = c.iter().rev().fold(0.0, |a, ck| a * w + ck);
                (v - paper.left.track_speed_mps(w)).abs()
            })
            .fold(0.0, f64::max)
    };
    let (plain, robust) = (dev(&fit(false)), dev(&fit(true)));
    eprintln!(
        "outlier: plain max dev {:.2} mm/s, robust {:.2} mm/s",
        plain * 1e3,
        robust * 1e3
    );
    assert!(plain > 0.01, "{plain}");
    assert!(robust < 0.1 * plain, "{robust} vs {plain}");
}

/// Runs `calibrate LOG --out DIR/x.toml` expecting failure; returns stderr and checks that
/// nothing (not even a temporary file) was written.
fn fails(log: &Path, extra: &[&str]) -> String {
    let dir = tempfile::tempdir().unwrap();
    let out = benthic()
        .arg("calibrate")
        .arg(log)
        .arg("--out")
        .arg(dir.path().join("x.toml"))
        .arg("--plot")
        .arg(dir.path().join("x.svg"))
        .args(extra)
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(out.stdout.is_empty());
    let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert!(left.is_empty(), "files written: {left:?}");
    String::from_utf8(out.stderr).unwrap()
}

#[test]
fn bad_logs_fail_with_file_and_line_and_write_nothing() {
    let cases: [(&str, &[&str], &[&str]); 5] = [
        (
            "chassis-bad-missing-column.csv",
            &[],
            &["chassis-bad-missing-column.csv: line 1: missing column \"track_speed_mps\""],
        ),
        (
            "chassis-bad-track.csv",
            &[],
            &[
                "chassis-bad-track.csv: line 5: track = \"centre\" is not a track; expected left or right",
            ],
        ),
        (
            "chassis-bad-nan.csv",
            &[],
            &["chassis-bad-nan.csv: line 4: wheel_speed_rad_s = NaN is not finite"],
        ),
        (
            "chassis-bad-time.csv",
            &[],
            &["chassis-bad-time.csv: line 7: time_s = 0.15 is earlier than time_s = 0.2 on line 6"],
        ),
        (
            "chassis-small.csv",
            &["--degree", "5"],
            &[
                "left track: 5 steady point(s) usable",
                "degree 5 needs at least 6",
                "chassis-small.csv:136-202",
            ],
        ),
    ];
    for (file, extra, wants) in cases {
        let msg = fails(&data(file), extra);
        for want in wants {
            assert!(msg.contains(want), "{file}: {want:?} not in {msg}");
        }
    }
    let msg = fails(Path::new("no/such/log.csv"), &[]);
    assert!(
        msg.contains("cannot read chassis-test log no/such/log.csv: No such file"),
        "{msg}"
    );
    let msg = fails(&data("chassis-small.csv"), &["--date", "2025-13-01"]);
    assert!(msg.contains("date = \"2025-13-01\" is invalid"), "{msg}");
}
