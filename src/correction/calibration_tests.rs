//! Tests of calibration files: the embedded paper default, round trips and rejected files.

use super::*;
use crate::correction::{CorrectionFlag, TurnKind};
use std::f64::consts::TAU;

const ORIGIN: &str = "tests/bad.toml";

fn base(left: &str, right: &str) -> String {
    format!(
        "schema = \"benthic-calibration/1\"\nname = \"t\"\nsource = \"test\"\ninput_unit = \"rev/s\"\noutput_unit = \"m/s\"\n{left}\n{right}\n"
    )
}

const LEFT: &str =
    "[left]\ncoefficients = [0.041, 1.858, 0.165, 0.048, -0.002571]\nrange = [0.1, 0.8]\n";
const RIGHT: &str =
    "[right]\ncoefficients = [0.041, 1.858, 0.165, 0.048, -0.002571]\nrange = [0.1, 0.8]\n";

fn error_of(text: &str) -> String {
    match Calibration::from_toml_str(text, ORIGIN) {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(e) => e.to_string(),
    }
}

fn assert_mentions(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "{p:?} missing from: {msg}");
    }
}

#[test]
fn paper_default_matches_hand_computed_values() {
    let c = Calibration::paper_2024();
    assert_eq!(c.name, "paper-2024");
    // 0.001·(−2.571x⁴ + 48x³ + 165x² + 1858x + 41) worked out by hand at x = ¼, ½, ¾ rev/s.
    let hand = [
        (0.25, 0.516_552_457_031_25),
        (0.5, 1.017_089_312_5),
        (0.75, 1.546_749_019_531_25),
    ];
    for track in [&c.left, &c.right] {
        assert_eq!(track.input_unit(), InputUnit::RevPerS);
        for (x, v) in hand {
            let got = track.track_speed_mps(x * TAU);
            assert!((got - v).abs() < 1e-12, "f({x}) = {got}, hand {v}");
            let back = track.wheel_speed_for(v);
            assert_eq!(back.flag, CorrectionFlag::InRange);
            assert!((back.wheel_speed_rad_s - x * TAU).abs() < 1e-9);
        }
        let (lo, hi) = track.calibrated_speed_range_mps();
        assert!((lo - 0.228_497_742_9).abs() < 1e-12, "{lo}");
        assert!((hi - 1.656_522_918_4).abs() < 1e-12, "{hi}");
        assert!(
            hi > 1.5,
            "the calibrated range must reach the 1.5 m/s top speed"
        );
    }
}

#[test]
fn paper_default_runs_8_to_10_percent_above_kinematic_speed() {
    // the paper's Eq. 21–22 (src/correction)'s "8–10 %": the ratio f(x)/(2πr·x) for r = 0.3 m over 0.25–0.75 rev/s.
    // Its exact minimum is 1.0785 (at 0.446 rev/s), its maximum 1.0962 (at 0.25 rev/s).
    let c = Calibration::paper_2024();
    let r = 0.3;
    let (mut min, mut max) = (f64::INFINITY, 0.0_f64);
    for i in 0..=1000 {
        let x = 0.25 + 0.5 * i as f64 / 1000.0;
        let ratio = c.left.track_speed_mps(x * TAU) / (TAU * r * x);
        min = min.min(ratio);
        max = max.max(ratio);
    }
    assert!((min - 1.0785).abs() < 1e-4, "min {min}");
    assert!((max - 1.0962).abs() < 1e-4, "max {max}");
    assert!(min > 1.078 && max < 1.10);
    // At the three hand-checked speeds.
    for (x, want) in [(0.25, 1.0962), (0.5, 1.0792), (0.75, 1.0941)] {
        let ratio = c.left.track_speed_mps(x * TAU) / (TAU * r * x);
        assert!((ratio - want).abs() < 1e-4, "{x}: {ratio}");
    }
}

#[test]
fn embedded_file_equals_builtin_copy() {
    let parsed = match Calibration::from_toml_str(PAPER_2024_TOML, PAPER_2024_ORIGIN) {
        Ok(c) => c,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(parsed, Calibration::paper_2024_builtin());
    assert_eq!(
        parsed.meta.left_fit.as_ref().map(|f| (f.degree, f.points)),
        Some((4, 8))
    );
}

#[test]
fn paper_quartic_keeps_rising_far_beyond_its_range() {
    // The file's comment says f' > 0 up to ≈ 16.6 rev/s.
    let d = crate::correction::poly::derivative(&[0.041, 1.858, 0.165, 0.048, -0.002571]);
    let roots = crate::correction::poly::real_roots_in(&d, 0.0, 100.0);
    assert_eq!(roots.len(), 1);
    assert!((roots[0] - 16.6).abs() < 0.05, "{}", roots[0]);
}

fn rich_calibration() -> Calibration {
    let toml = format!(
        "{}\ntool_version = \"benthic 0.1.0\"\nsource_log_sha256 = \"{}\"\nnotes = \"bench\"\ndate = \"2025-01-31\"\n",
        base(
            "[left]\ncoefficients = [0.01, 0.31, 0.002]\nrange = [0.05, 6.0]\ninput_unit = \"rad/s\"\n[left.fit]\ndegree = 2\npoints = 12\nrms_residual_mps = 0.004\nmax_residual_mps = 0.009\nr_squared = 0.9991\n[left.reverse]\ncoefficients = [0.0, 0.28]\nrange = [0.1, 5.0]\n",
            RIGHT
        ),
        "ab".repeat(32)
    );
    // Scalars after tables belong to the last table in TOML: move them up front.
    let (tables, scalars) = toml.split_at(toml.find("\ntool_version").unwrap_or(0));
    let text = format!("{scalars}\n{tables}");
    match Calibration::from_toml_str(&text, ORIGIN) {
        Ok(c) => c,
        Err(e) => panic!("{e}\n{text}"),
    }
}

#[test]
fn toml_round_trips() {
    let rich = rich_calibration();
    assert_eq!(rich.left.input_unit(), InputUnit::RadPerS);
    assert_eq!(rich.right.input_unit(), InputUnit::RevPerS);
    assert!(rich.left.reverse().is_some());
    assert!((rich.left.track_speed_mps(-1.0) + 0.28).abs() < 1e-15);
    for c in [Calibration::paper_2024(), Calibration::nominal(0.3), rich] {
        let text = c.to_toml_string();
        match Calibration::from_toml_str(&text, "<round trip>") {
            Ok(back) => assert_eq!(back, c, "\n{text}"),
            Err(e) => panic!("{e}\n{text}"),
        }
    }
}

#[test]
fn nominal_is_the_identity() {
    let c = Calibration::nominal(0.3);
    for w in [-4.0, -0.001, 0.0, 0.0004, 1.0, 5.0] {
        assert!((c.left.track_speed_mps(w) - 0.3 * w).abs() < 1e-15);
        let back = c.right.wheel_speed_for(0.3 * w);
        assert!((back.wheel_speed_rad_s - w).abs() < 1e-12, "{w}: {back:?}");
    }
    assert_eq!(c.left.wheel_speed_for(1.5).flag, CorrectionFlag::InRange);
    // An invalid radius never commands motion.
    let bad = Calibration::nominal(-0.3);
    assert_eq!(bad.left.wheel_speed_for(1.0).flag, CorrectionFlag::Invalid);
    assert_eq!(bad.left.wheel_speed_for(1.0).wheel_speed_rad_s, 0.0);
    assert_eq!(
        Calibration::nominal(f64::NAN)
            .right
            .wheel_speed_for(-1.0)
            .flag,
        CorrectionFlag::Invalid
    );
    let e = Calibration::try_nominal(0.0)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert_mentions(&e, &["wheel_radius_m = 0", "> 0 m"]);
}

#[test]
fn unknown_fields_are_rejected_with_line_and_expectation() {
    let msg = error_of(&format!("colour = \"red\"\n{}", base(LEFT, RIGHT)));
    assert_mentions(
        &msg,
        &[
            ORIGIN,
            "line 1",
            "unknown field `colour`",
            "expected one of",
            "`input_unit`",
        ],
    );
    let left = LEFT.replace("range", "gain = 2.0\nrange");
    let msg = error_of(&base(&left, RIGHT));
    assert_mentions(&msg, &[ORIGIN, "unknown field `gain`", "`coefficients`"]);
}

#[test]
fn bad_ranges_and_coefficients_are_rejected_with_field_and_expectation() {
    let msg = error_of(&base(&LEFT.replace("[0.1, 0.8]", "[0.8, 0.8]"), RIGHT));
    assert_mentions(
        &msg,
        &[ORIGIN, "left.range = [0.8, 0.8]", "hi > lo = 0.8 rev/s"],
    );
    let msg = error_of(&base(LEFT, &RIGHT.replace("[0.1, 0.8]", "[-0.1, 0.8]")));
    assert_mentions(&msg, &[ORIGIN, "right.range[0] = -0.1", "> 0 rev/s"]);
    let msg = error_of(&base(&LEFT.replace("0.165", "nan"), RIGHT));
    assert_mentions(
        &msg,
        &[ORIGIN, "left.coefficients[2] = NaN", "a finite number"],
    );
    let msg = error_of(&base(&LEFT.replace("0.041", "-0.5"), RIGHT));
    assert_mentions(
        &msg,
        &[ORIGIN, "left: f(range[0] = 0.1 rev/s) = -0.31", "> 0 m/s"],
    );
    let msg = error_of(&base(LEFT, &RIGHT.replace("[0.1, 0.8]", "[0.1, 0.8, 0.9]")));
    assert_mentions(
        &msg,
        &[
            ORIGIN,
            "right.range = [0.1, 0.8, 0.9]",
            "exactly two wheel speeds [lo, hi]",
        ],
    );
}

#[test]
fn missing_track_is_named() {
    let e = Calibration::from_toml_str(&base(LEFT, ""), ORIGIN).err();
    assert_eq!(
        e,
        Some(CorrectionError::MissingField {
            origin: ORIGIN.to_string(),
            field: "right".to_string(),
            expected: "a [right] table with coefficients and range".to_string(),
        })
    );
    let msg = error_of(&base("[left]\nrange = [0.1, 0.8]\n", RIGHT));
    assert_mentions(
        &msg,
        &[ORIGIN, "left.coefficients is missing", "ascending powers"],
    );
    let msg = error_of(&base(
        LEFT,
        &format!("{RIGHT}[right.reverse]\ncoefficients = [0.0, 1.0]\n"),
    ));
    assert_mentions(
        &msg,
        &[ORIGIN, "right.reverse.range is missing", "[lo, hi]"],
    );
}

#[test]
fn non_monotone_file_says_where_it_turns() {
    // f = 0.1 + 2x − 2x²: maximum at 0.5 rev/s, f(0.5) = 0.6 m/s.
    let left = "[left]\ncoefficients = [0.1, 2.0, -2.0]\nrange = [0.1, 0.8]\n";
    let e = Calibration::from_toml_str(&base(left, RIGHT), ORIGIN).err();
    let Some(CorrectionError::NotMonotone { field, turn, .. }) = &e else {
        panic!("wrong result {e:?}")
    };
    assert_eq!(field, "left");
    assert_eq!(turn.kind, TurnKind::Maximum);
    assert!((turn.at - 0.5).abs() < 1e-12 && (turn.speed_mps - 0.6).abs() < 1e-12);
    let msg = e.map(|e| e.to_string()).unwrap_or_default();
    assert_mentions(
        &msg,
        &[
            ORIGIN,
            "left",
            "[0.1, 0.8] rev/s",
            "turns at 0.5 rev/s",
            "maximum",
            "f' > 0",
        ],
    );
}

#[test]
fn metadata_is_validated() {
    let cases = [
        (
            "schema = \"benthic-calibration/1\"",
            "schema = \"benthic-calibration/2\"",
            "schema = \"benthic-calibration/2\"",
        ),
        (
            "name = \"t\"",
            "name = \"a b\"",
            "name = \"a b\" is invalid; expected 1..=64 characters",
        ),
        (
            "output_unit = \"m/s\"",
            "output_unit = \"km/h\"",
            "unknown variant `km/h`, expected `m/s`",
        ),
        (
            "input_unit = \"rev/s\"",
            "input_unit = \"rpm\"",
            "unknown variant `rpm`, expected `rad/s` or `rev/s`",
        ),
        (
            "source = \"test\"",
            "source = \" \"",
            "source = \"\" is invalid",
        ),
        (
            "source = \"test\"",
            "source = \"test\"\ndate = \"2024-13-01\"",
            "date = \"2024-13-01\" is invalid; expected a date \"YYYY-MM-DD\"",
        ),
        (
            "source = \"test\"",
            "source = \"test\"\nsource_log_sha256 = \"abc\"",
            "64 lowercase hexadecimal digits",
        ),
    ];
    for (from, to, want) in cases {
        let msg = error_of(&base(LEFT, RIGHT).replace(from, to));
        assert_mentions(&msg, &[ORIGIN, want]);
    }
    let fit = |body: &str| format!("{LEFT}[left.fit]\n{body}\n");
    let msg = error_of(&base(&fit("degree = 3\npoints = 8"), RIGHT));
    assert_mentions(
        &msg,
        &[
            "left.fit.degree = 3",
            "expected 4 (the number of left.coefficients minus one)",
        ],
    );
    let msg = error_of(&base(&fit("degree = 4\npoints = 4"), RIGHT));
    assert_mentions(&msg, &["left.fit.points = 4", ">= 5"]);
    let msg = error_of(&base(
        &fit("degree = 4\npoints = 8\nrms_residual_mps = 0.01\nmax_residual_mps = 0.005"),
        RIGHT,
    ));
    assert_mentions(
        &msg,
        &[
            "left.fit.max_residual_mps = 0.005",
            ">= rms_residual_mps = 0.01",
        ],
    );
    let msg = error_of(&base(
        &fit("degree = 4\npoints = 8\nr_squared = 1.5"),
        RIGHT,
    ));
    assert_mentions(&msg, &["left.fit.r_squared = 1.5", "<= 1"]);
}

#[test]
fn fit_info_from_fit_and_curve_from_fit() {
    let xs: Vec<f64> = (0..8).map(|i| 0.1 + 0.1 * i as f64).collect();
    let ys: Vec<f64> = xs
        .iter()
        .map(|&x| crate::correction::poly::eval(&[0.041, 1.858, 0.165, 0.048, -0.002571], x))
        .collect();
    let fit = match crate::correction::fit_polynomial(&xs, &ys, 4, InputUnit::RevPerS, None) {
        Ok(f) => f,
        Err(e) => panic!("{e}"),
    };
    let info = FitInfo::from_fit(&fit);
    assert_eq!((info.degree, info.points), (4, 8));
    let curve = match TrackCurve::from_fit(&fit, [0.1, 0.8]) {
        Ok(c) => c,
        Err(e) => panic!("{e}"),
    };
    let paper = Calibration::paper_2024();
    for v in [0.3, 0.9, 1.4] {
        let a = curve.wheel_speed_for(v).wheel_speed_rad_s;
        let b = paper.left.wheel_speed_for(v).wheel_speed_rad_s;
        assert!((a - b).abs() < 1e-9);
    }
}

#[test]
fn source_logs_and_fit_method_round_trip_and_are_validated() {
    let mut c = Calibration::paper_2024();
    c.meta.source_logs = vec![
        SourceLog {
            file: "a.csv".to_string(),
            sha256: "0f".repeat(32),
        },
        SourceLog {
            file: "b.csv".to_string(),
            sha256: "a1".repeat(32),
        },
    ];
    if let Some(f) = c.meta.left_fit.as_mut() {
        f.method = Some(FitMethod::Huber);
    }
    let text = c.to_toml_string();
    assert!(text.contains("[[source_logs]]"), "{text}");
    assert!(text.contains("method = \"huber\""), "{text}");
    match Calibration::from_toml_str(&text, "<round trip>") {
        Ok(back) => assert_eq!(back, c, "\n{text}"),
        Err(e) => panic!("{e}\n{text}"),
    }
    let bad = text.replace(&"a1".repeat(32), "A1");
    assert_mentions(
        &error_of(&bad),
        &[
            "source_logs[1].sha256 = \"A1\"",
            "64 lowercase hexadecimal digits",
        ],
    );
    let bad = text.replace("method = \"huber\"", "method = \"l1\"");
    assert_mentions(&error_of(&bad), &["line", "unknown variant `l1`"]);
}
