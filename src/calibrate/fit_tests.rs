//! Tests of degree selection, Huber IRLS and fit validation on synthetic steady points.

use super::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::f64::consts::TAU;

/// The paper's polynomial in rev/s.
const PAPER_REV: [f64; 5] = [0.041, 1.858, 0.165, 0.048, -0.002571];

/// The paper's polynomial in rad/s: c_k / (2π)^k.
fn paper_rad() -> Vec<f64> {
    PAPER_REV
        .iter()
        .enumerate()
        .map(|(k, c)| c / TAU.powi(k as i32))
        .collect()
}

fn point(w: f64, v: f64, line: usize) -> SteadyPoint {
    SteadyPoint {
        origin: "pts.csv".to_string(),
        first_line: line,
        last_line: line,
        start_s: None,
        end_s: None,
        samples: 1,
        wheel_speed_rad_s: w,
        wheel_speed_std_rad_s: None,
        track_speed_mps: v,
        track_speed_std_mps: None,
    }
}

/// `n` points evenly over [lo, hi] rad/s on `c` plus N(0, σ) noise.
fn points(c: &[f64], n: usize, lo: f64, hi: f64, sigma: f64, seed: u64) -> Vec<SteadyPoint> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, sigma.max(1e-300)).unwrap_or_else(|e| panic!("{e}"));
    (0..n)
        .map(|i| {
            let w = lo + (hi - lo) * i as f64 / (n - 1) as f64;
            let e = if sigma > 0.0 {
                noise.sample(&mut rng)
            } else {
                0.0
            };
            point(w, eval(c, w) + e, i + 2)
        })
        .collect()
}

fn cfg(degree: DegreeChoice, robust: bool) -> FitConfig {
    FitConfig {
        degree,
        robust,
        ..FitConfig::default()
    }
}

fn fitted(points: &[SteadyPoint], cfg: &FitConfig) -> TrackFit {
    match fit_track(Track::Left, points, cfg) {
        Ok(f) => f,
        Err(e) => panic!("{e}"),
    }
}

/// max |f_fit − f_true| over the calibrated range (2001 samples).
fn max_dev(fit: &TrackFit, truth: &[f64]) -> f64 {
    let [lo, hi] = fit.range_rad_s;
    (0..=2000)
        .map(|k| lo + (hi - lo) * k as f64 / 2000.0)
        .map(|w| (eval(&fit.fit.coefficients, w) - eval(truth, w)).abs())
        .fold(0.0, f64::max)
}

#[test]
fn paper_setting_reproduces_the_paper_polynomial_from_exact_points() {
    // m = 8 points at 0.1, 0.2, …, 0.8 rev/s, degree 4 (Section 3.3).
    let truth = paper_rad();
    let pts: Vec<SteadyPoint> = (1..=8)
        .map(|i| {
            let w = 0.1 * i as f64 * TAU;
            point(w, eval(&truth, w), i + 1)
        })
        .collect();
    let f = fitted(&pts, &cfg(DegreeChoice::Fixed(4), false));
    assert_eq!(f.degree, 4);
    for (k, (got, want)) in f.fit.coefficients.iter().zip(&truth).enumerate() {
        assert!(
            ((got - want) / want).abs() < 1e-9,
            "c{k}: {got:e} vs {want:e}"
        );
    }
    assert!(f.fit.rms_residual_mps < 1e-13 && f.fit.max_residual_mps < 1e-13);
    assert!((f.range_rad_s[0] - 0.1 * TAU).abs() < 1e-15);
    assert!((f.range_rad_s[1] - 0.8 * TAU).abs() < 1e-12);
    // The run-time curve agrees with the shipped one (rev/s) at every speed.
    let paper = crate::correction::Calibration::paper_2024();
    for v in [0.3, 0.8, 1.2, 1.6] {
        let a = f.curve.wheel_speed_for(v).wheel_speed_rad_s;
        let b = paper.left.wheel_speed_for(v).wheel_speed_rad_s;
        assert!((a - b).abs() < 1e-9, "{v}: {a} vs {b}");
    }
    // The robust fit of exact data is the same polynomial.
    let r = fitted(&pts, &cfg(DegreeChoice::Fixed(4), true));
    assert!(max_dev(&r, &truth) < 1e-10);
    assert!(r.weights.iter().all(|&w| w == 1.0));
}

#[test]
fn auto_picks_the_true_degree_of_noisy_low_order_curves() {
    // 8 points over 0.7..4.9 rad/s, σ = 1 mm/s (a segment mean of ~50 samples at 5–7 mm/s).
    // Over 200 seeds the one-SE rule picks the true degree 83–90 % of the time (max_degree 5);
    // the misses are fits that the noise happens to favour, and stay within 3.5 mm/s of the truth.
    let cases: [(&[f64], usize); 3] = [
        (&[0.05, 0.32], 1),
        (&[0.02, 0.30, 0.012], 2),
        (&[0.02, 0.30, 0.03, -0.004], 3),
    ];
    for (c, want) in cases {
        let mut hits = 0;
        for seed in 0..40 {
            let pts = points(c, 8, 0.7, 4.9, 0.001, seed);
            let f = fitted(&pts, &cfg(DegreeChoice::Auto, false));
            assert!(f.degree >= want && f.degree <= 5, "seed {seed}: {:?}", f.cv);
            let dev = max_dev(&f, c);
            assert!(dev < 4e-3, "true degree {want}, seed {seed}: dev {dev}");
            hits += usize::from(f.degree == want);
        }
        assert!(hits >= 30, "true degree {want} chosen {hits}/40 times");
    }
}

#[test]
fn auto_on_the_noisy_paper_curve_is_within_a_centimetre() {
    // The paper's quartic (× 0.98, the truth model's left track), 8 points, σ = 0.5 mm/s.
    let truth: Vec<f64> = paper_rad().iter().map(|c| 0.98 * c).collect();
    for seed in 0..20 {
        let pts = points(&truth, 8, 0.7, 4.9, 0.0005, seed);
        let f = fitted(&pts, &cfg(DegreeChoice::Auto, false));
        assert!((2..=5).contains(&f.degree), "seed {seed}: {:?}", f.cv);
        let dev = max_dev(&f, &truth);
        assert!(dev < 2e-3, "seed {seed}: degree {} dev {dev}", f.degree);
        assert_eq!(f.cv.len(), 5, "degrees 1..=min(5, 8 − 2)");
    }
}

#[test]
fn an_outlier_moves_the_robust_fit_far_less_than_the_plain_one() {
    let truth = paper_rad();
    let mut pts = points(&truth, 12, 0.7, 4.9, 0.0003, 7);
    pts[5].track_speed_mps += 0.03; // a 3 cm/s blunder (e.g. a slipping speed sensor)
    let plain = fitted(&pts, &cfg(DegreeChoice::Fixed(3), false));
    let robust = fitted(&pts, &cfg(DegreeChoice::Fixed(3), true));
    let (dp, dr) = (max_dev(&plain, &truth), max_dev(&robust, &truth));
    eprintln!(
        "outlier: plain max dev {:.2} mm/s, robust {:.2} mm/s, weight {:.4}, {} iterations",
        dp * 1e3,
        dr * 1e3,
        robust.weights[5],
        robust.iterations
    );
    assert!(dp > 5e-3, "plain {dp}");
    assert!(dr < 0.2 * dp, "robust {dr} vs plain {dp}");
    assert!(dr < 1.5e-3, "robust {dr}");
    assert!(robust.weights[5] < 0.1, "{:?}", robust.weights);
    let others = robust
        .weights
        .iter()
        .enumerate()
        .filter(|&(i, _)| i != 5)
        .map(|(_, &w)| w)
        .fold(1.0, f64::min);
    assert!(others > 0.5, "{:?}", robust.weights);
    // The same with the paper's m = 8, degree 4 setting.
    let mut pts8 = points(&truth, 8, 0.7, 4.9, 0.0, 0);
    pts8[3].track_speed_mps += 0.03;
    let plain = fitted(&pts8, &cfg(DegreeChoice::Fixed(4), false));
    let robust = fitted(&pts8, &cfg(DegreeChoice::Fixed(4), true));
    let (dp, dr) = (max_dev(&plain, &truth), max_dev(&robust, &truth));
    eprintln!(
        "outlier, m = 8, degree 4: plain {:.2} mm/s, robust {:.2} mm/s",
        dp * 1e3,
        dr * 1e3
    );
    assert!(dr < 0.2 * dp, "robust {dr} vs plain {dp}");
}

#[test]
fn too_few_points_for_the_degree_lists_what_was_found() {
    let pts = points(&[0.0, 0.3], 3, 1.0, 3.0, 0.0, 0);
    let msg = fit_track(Track::Right, &pts, &cfg(DegreeChoice::Fixed(4), false))
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    for part in [
        "right track: 3 steady point(s) usable",
        "degree 4 needs at least 5",
        "1.000 rad/s at pts.csv:2",
        "3.000 rad/s at pts.csv:4",
    ] {
        assert!(msg.contains(part), "{part:?} not in {msg}");
    }
    let msg = fit_track(Track::Left, &pts[..2], &cfg(DegreeChoice::Auto, false))
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(msg.contains("cross-validation needs at least 3"), "{msg}");
}

#[test]
fn a_fit_that_turns_is_rejected_with_where_it_turns() {
    // v = 0.3ω − 0.04ω²: maximum at ω = 3.75 rad/s inside [0.5, 5].
    let c = [0.0, 0.3, -0.04];
    let pts = points(&c, 8, 0.5, 5.0, 0.0, 0);
    let e = fit_track(Track::Left, &pts, &cfg(DegreeChoice::Fixed(2), false));
    let msg = e.err().map(|e| e.to_string()).unwrap_or_default();
    for part in [
        "pts.csv: left fit of degree 2 is not strictly increasing",
        "[0.5, 5] rad/s",
        "f turns at 3.75 rad/s",
    ] {
        assert!(msg.contains(part), "{part:?} not in {msg}");
    }
    // Auto finds no monotone degree either and says so.
    let e = fit_track(Track::Left, &pts, &cfg(DegreeChoice::Auto, false));
    assert!(matches!(e, Err(CalibrateError::Curve { .. })), "{e:?}");
}

#[test]
fn auto_skips_degrees_whose_fit_turns() {
    // Points on an increasing curve with a wild point at the top end: high degrees bend over.
    let mut pts = points(&[0.05, 0.32], 8, 0.7, 4.9, 0.0, 0);
    pts[7].track_speed_mps -= 0.15;
    let f = fitted(&pts, &cfg(DegreeChoice::Auto, false));
    let chosen = f.cv.iter().find(|c| c.degree == f.degree);
    assert!(chosen.is_some_and(|c| c.turn.is_none()), "{:?}", f.cv);
    assert!(f.cv.iter().any(|c| c.turn.is_some()), "{:?}", f.cv);
}

#[test]
fn degree_choice_parses() {
    assert_eq!("auto".parse::<DegreeChoice>(), Ok(DegreeChoice::Auto));
    assert_eq!(" 4 ".parse::<DegreeChoice>(), Ok(DegreeChoice::Fixed(4)));
    for bad in ["0", "13", "four", "-1"] {
        let e = bad.parse::<DegreeChoice>().err().unwrap_or_default();
        assert!(e.contains("expected auto or 1..=12"), "{e}");
    }
    let c = FitConfig {
        huber_k: 0.0,
        ..FitConfig::default()
    };
    let msg = c
        .validate()
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(msg.contains("fit.huber_k = 0 is out of range"), "{msg}");
}
