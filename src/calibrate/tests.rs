//! Pipeline tests: a simulated chassis test calibrated back to the truth model's curves.

use super::*;
use crate::model::VehicleParams;
use crate::sim::TruthConfig;
use crate::sim::chassis::{ChassisTestConfig, chassis_test, to_csv, true_track_speed_mps};

fn log(truth: &TruthConfig, cfg: &ChassisTestConfig, seed: u64) -> String {
    match chassis_test(cfg, VehicleParams::default(), truth, seed) {
        Ok(rows) => to_csv(&rows),
        Err(e) => panic!("{e}"),
    }
}

fn run(texts: &[(&str, &str)], cfg: &CalibrateConfig) -> Result<CalibrationRun, CalibrateError> {
    let logs: Vec<LogText<'_>> = texts
        .iter()
        .map(|&(origin, text)| LogText {
            origin,
            text,
            kind: InputKind::Auto,
        })
        .collect();
    calibrate(&logs, cfg)
}

fn max_dev_to_truth(t: &TrackCalibration, truth: &TruthConfig) -> f64 {
    let [lo, hi] = t.fit.range_rad_s;
    let v = VehicleParams::default();
    (0..=1000)
        .map(|k| lo + (hi - lo) * k as f64 / 1000.0)
        .map(|w| {
            (t.fit.curve.track_speed_mps(w) - true_track_speed_mps(truth, &v, t.track, w)).abs()
        })
        .fold(0.0, f64::max)
}

#[test]
fn simulated_chassis_test_is_calibrated_back_to_the_truth_curves() {
    let truth = TruthConfig::default(); // paper curve × (0.98 left, 1.01 right)
    let text = log(&truth, &ChassisTestConfig::default(), 3);
    let r = match run(&[("chassis.csv", &text)], &CalibrateConfig::default()) {
        Ok(r) => r,
        Err(e) => panic!("{e}"),
    };
    for t in r.tracks() {
        // 8 set speeds found; the 5 s rest before them is a standstill segment (the one after
        // them is too short once the wheels have run down).
        assert_eq!(t.points.len(), 8, "{:?}", t.points);
        assert_eq!(t.excluded.len(), 1, "{:?}", t.excluded);
        assert!(t.excluded.iter().all(|(_, w)| *w == Exclusion::Standstill));
        // Each hold is 8 s at 10 Hz; the transient, settling and the band take some of it.
        for p in &t.points {
            assert!(p.samples >= 50 && p.samples <= 80, "{p:?}");
            let sd = p.track_speed_std_mps.unwrap_or(0.0);
            assert!(sd > 0.003 && sd < 0.007, "{p:?}");
        }
        let dev = max_dev_to_truth(t, &truth);
        eprintln!(
            "{}: degree {}, rms {:.3} mm/s, max |f - f_true| {:.3} mm/s",
            track_name(t.track),
            t.fit.degree,
            t.fit.fit.rms_residual_mps * 1e3,
            dev * 1e3
        );
        assert!(dev < 0.01, "max |f - f_true| = {dev}");
        assert!(dev < 0.003, "max |f - f_true| = {dev}");
        assert!((0.6..0.8).contains(&t.fit.range_rad_s[0]));
        assert!((4.8..5.0).contains(&t.fit.range_rad_s[1]));
    }
    assert_eq!(r.logs[0].rows, 2 * 741);
    // Left is 0.98/1.01 of right at every speed.
    let w = 3.0;
    let ratio = r.left.fit.curve.track_speed_mps(w) / r.right.fit.curve.track_speed_mps(w);
    assert!((ratio - 0.98 / 1.01).abs() < 2e-3, "{ratio}");

    let meta = OutputMeta {
        name: "chassis-2025".to_string(),
        date: "2025-03-01".to_string(),
        tool_version: "benthic 0.1.0".to_string(),
        source_logs: vec![SourceLog {
            file: "chassis.csv".to_string(),
            sha256: "ab".repeat(32),
        }],
    };
    let c = match to_calibration(&r, &meta) {
        Ok(c) => c,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(
        c.meta.source_log_sha256.as_deref(),
        Some("ab".repeat(32).as_str())
    );
    let text = c.to_toml_string();
    assert!(text.contains("input_unit = \"rad/s\""), "{text}");
    assert!(text.contains("method = \"least_squares\""), "{text}");
    let back = Calibration::from_toml_str(&text, "out.toml");
    assert!(back.is_ok_and(|b| b == c));

    // The reports carry the documented keys.
    let j = report::report_json(&r);
    for side in ["left", "right"] {
        let t = &j["tracks"][side];
        assert_eq!(t["input_unit"], "rad/s");
        assert_eq!(t["points"], 8);
        assert!(t["coefficients"].as_array().is_some_and(|a| a.len() >= 2));
        assert!(t["range"].as_array().is_some_and(|a| a.len() == 2));
        assert!(t["rms_residual_mps"].as_f64().is_some_and(|x| x < 0.002));
        assert!(t["degree"].as_u64().is_some_and(|d| (1..=6).contains(&d)));
        // Slip of Eq. 21 along the fit matches the truth's 1 − r·ω/f_true(ω): the paper's
        // tracks run 8–10 % faster than r·ω over 0.25–0.75 rev/s, more near 0.1 rev/s where
        // its f(0) = 0.041 m/s weighs in.
        let track = if side == "left" {
            r.left.track
        } else {
            r.right.track
        };
        let curve = t["slip_curve"].as_array().cloned().unwrap_or_default();
        assert_eq!(curve.len(), 9);
        for s in &curve {
            let i = s["slip"].as_f64().unwrap_or(f64::NAN);
            let w = s["wheel_speed_rad_s"].as_f64().unwrap_or(f64::NAN);
            let v_true = true_track_speed_mps(&truth, &VehicleParams::default(), track, w);
            let i_true = 1.0 - 0.3 * w / v_true;
            assert!((i - i_true).abs() < 5e-3, "{s} vs {i_true}");
            assert!((0.05..0.17).contains(&i), "{s}");
        }
    }
    let text = report::report_text(&r);
    for part in [
        "left track: 8 steady point(s), 1 excluded",
        "slip i(w)",
        "coefficients = [",
    ] {
        assert!(text.contains(part), "{part:?} missing:\n{text}");
    }
    let svg = plot::render_svg(&r).unwrap_or_default();
    assert!(
        svg.starts_with("<svg") && svg.matches("<circle").count() >= 32,
        "{}",
        svg.len()
    );
}

#[test]
fn two_logs_are_pooled_and_points_tables_are_accepted() {
    let truth = TruthConfig::default();
    let mut half = ChassisTestConfig {
        levels: 4,
        max_wheel_rad_s: 2.5,
        ..ChassisTestConfig::default()
    };
    let a = log(&truth, &half, 1);
    half.min_wheel_rad_s = 3.0;
    half.max_wheel_rad_s = 4.9;
    let b = log(&truth, &half, 2);
    let cfg = CalibrateConfig::default();
    let r = match run(&[("a.csv", &a), ("b.csv", &b)], &cfg) {
        Ok(r) => r,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(r.left.points.len(), 8);
    assert_eq!(r.left.points[0].origin, "a.csv");
    assert_eq!(r.left.points[7].origin, "b.csv");
    assert!(max_dev_to_truth(&r.left, &truth) < 0.003);

    // A reduced table: the points of that run, without time.
    let mut table = String::from("track,wheel_speed_rad_s,track_speed_mps,track_speed_std_mps\n");
    for t in r.tracks() {
        for p in &t.points {
            table.push_str(&format!(
                "{},{},{},{}\n",
                track_name(t.track),
                p.wheel_speed_rad_s,
                p.track_speed_mps,
                p.track_speed_std_mps.unwrap_or(0.0)
            ));
        }
    }
    let rt = match run(&[("points.csv", &table)], &cfg) {
        Ok(r) => r,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(rt.logs[0].kind, InputKind::Points);
    assert_eq!(rt.left.fit.fit.coefficients, r.left.fit.fit.coefficients);
}

#[test]
fn too_few_steady_segments_for_the_degree_is_an_error_naming_the_log() {
    let truth = TruthConfig::default();
    let mut c = ChassisTestConfig {
        levels: 3,
        ..ChassisTestConfig::default()
    };
    let text = log(&truth, &c, 1);
    let mut cfg = CalibrateConfig::default();
    cfg.fit.degree = DegreeChoice::Fixed(4);
    let msg = run(&[("short.csv", &text)], &cfg)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    for part in [
        "left track: 3 steady point(s)",
        "degree 4 needs at least 5",
        "short.csv:",
    ] {
        assert!(msg.contains(part), "{part:?} not in {msg}");
    }
    // Holds shorter than settle + min duration: no steady segment at all.
    c.levels = 8;
    c.hold_s = 2.5;
    let text = log(&truth, &c, 1);
    let msg = run(&[("fast.csv", &text)], &CalibrateConfig::default())
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        msg.contains("0 steady point(s)") && msg.contains("none found"),
        "{msg}"
    );
}
