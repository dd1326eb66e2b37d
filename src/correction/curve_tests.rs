//! Tests of the track curve: round trips, blend, clamp, flags, the inverse's precision and
//! iteration count, validation of the polynomial and range, guards against bad curves.
use super::*;
use proptest::prelude::*;
use std::f64::consts::TAU;

const PAPER: [f64; 5] = [0.041, 1.858, 0.165, 0.048, -0.002571];

fn paper() -> TrackCurve {
    match TrackCurve::new(InputUnit::RevPerS, PAPER.to_vec(), [0.1, 0.8]) {
        Ok(c) => c,
        Err(e) => panic!("{e}"),
    }
}

/// The paper's curve with a 10 % slower reverse branch.
fn paper_with_reverse() -> TrackCurve {
    let rev: Vec<f64> = PAPER.iter().map(|c| 0.9 * c).collect();
    match paper().with_reverse(rev, [0.15, 0.7]) {
        Ok(c) => c,
        Err(e) => panic!("{e}"),
    }
}

fn round_trip_error(c: &TrackCurve, v: f64) -> f64 {
    (c.track_speed_mps(c.wheel_speed_for(v).wheel_speed_rad_s) - v).abs()
}

#[test]
fn dense_sweep_round_trips_forward_and_reverse() {
    for c in [paper(), paper_with_reverse()] {
        let (lo_f, hi_f) = c.calibrated_speed_range_mps();
        let (lo_r, hi_r) = c.reverse_calibrated_speed_range_mps();
        let n = 20_000;
        let mut worst = 0.0_f64;
        for i in 0..=n {
            let v = -hi_r + (hi_f + hi_r) * i as f64 / n as f64;
            worst = worst.max(round_trip_error(&c, v));
            let flag = c.wheel_speed_for(v).flag;
            let in_range = (v >= lo_f && v <= hi_f) || (v <= -lo_r && v >= -hi_r);
            let want = if in_range {
                CorrectionFlag::InRange
            } else {
                CorrectionFlag::BelowRange
            };
            assert_eq!(flag, want, "v = {v}");
        }
        assert!(worst < 1e-9, "worst round-trip error {worst:e}");
    }
}

#[test]
fn blend_is_continuous_at_f_lo_and_zero_at_zero() {
    let c = paper();
    let (v_lo, _) = c.calibrated_speed_range_mps();
    let lo_rad_s = 0.1 * TAU;
    assert_eq!(
        c.wheel_speed_for(0.0),
        Corrected {
            wheel_speed_rad_s: 0.0,
            flag: CorrectionFlag::BelowRange
        }
    );
    assert_eq!(c.track_speed_mps(0.0), 0.0);
    // The fit itself would give 0.041 m/s at standstill.
    assert!((crate::correction::poly::eval(&PAPER, 0.0) - 0.041).abs() < 1e-15);
    let at = c.wheel_speed_for(v_lo);
    assert_eq!(at.flag, CorrectionFlag::InRange);
    assert!((at.wheel_speed_rad_s - lo_rad_s).abs() < 1e-12);
    let below = c.wheel_speed_for(v_lo - 1e-9);
    let above = c.wheel_speed_for(v_lo + 1e-9);
    assert_eq!(below.flag, CorrectionFlag::BelowRange);
    assert!((below.wheel_speed_rad_s - lo_rad_s).abs() < 1e-8);
    assert!((above.wheel_speed_rad_s - lo_rad_s).abs() < 1e-8);
    assert!(below.wheel_speed_rad_s < above.wheel_speed_rad_s);
    // Forward model is continuous at lo from both sides.
    let gap = (c.track_speed_mps(lo_rad_s - 1e-12) - c.track_speed_mps(lo_rad_s)).abs();
    assert!(gap < 1e-11);
    // Half of f(lo) is half of lo.
    assert!((c.wheel_speed_for(-v_lo / 2.0).wheel_speed_rad_s + lo_rad_s / 2.0).abs() < 1e-12);
}

#[test]
fn above_range_is_clamped_and_flagged() {
    let c = paper_with_reverse();
    let hi = c.wheel_speed_for(2.0);
    assert_eq!(hi.flag, CorrectionFlag::Clamped);
    assert!((hi.wheel_speed_rad_s - 0.8 * TAU).abs() < 1e-15);
    let back = c.wheel_speed_for(-2.0);
    assert_eq!(back.flag, CorrectionFlag::Clamped);
    assert!((back.wheel_speed_rad_s + 0.7 * TAU).abs() < 1e-15);
    assert_eq!(c.calibrated_wheel_range_rad_s(), (0.1 * TAU, 0.8 * TAU));
}

#[test]
fn non_finite_requests_are_invalid_and_stop() {
    let c = paper();
    for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        assert_eq!(
            c.wheel_speed_for(v),
            Corrected {
                wheel_speed_rad_s: 0.0,
                flag: CorrectionFlag::Invalid
            }
        );
    }
    assert!(c.track_speed_mps(f64::NAN).is_nan());
}

/// A branch built by `trusted` from bad data (f(lo) ≤ 0, or f(hi) ≤ f(lo), or a
/// non-finite f(hi)) commands no motion at any speed, forward or reverse; a sound one next
/// to it does. Each guard is tested at its boundary (f(lo) = 0, f(hi) = f(lo)).
#[test]
fn trusted_curves_from_bad_data_command_no_motion() {
    let invalid = Corrected {
        wheel_speed_rad_s: 0.0,
        flag: CorrectionFlag::Invalid,
    };
    let bad = [
        (vec![-1.0, 1.0], "f(lo) = -0.5 < 0 < f(hi)"),
        (vec![-0.5, 1.0], "f(lo) = 0 exactly"),
        (vec![1.0, 0.0], "f(hi) = f(lo) (flat)"),
        (vec![2.0, -0.5], "f(hi) < f(lo) (falling), both > 0"),
        (vec![1.0, f64::MAX, f64::MAX], "f(hi) = inf"),
    ];
    for (coefficients, what) in bad {
        let b = CurveBranch::trusted(coefficients, 0.5, 2.0);
        let c = TrackCurve::from_branches(InputUnit::RadPerS, b.clone(), Some(b));
        for v in [0.0, 0.1, 0.5, 0.75, 1.0, 5.0, -0.75] {
            assert_eq!(c.wheel_speed_for(v), invalid, "{what}: v = {v}");
        }
    }
    let good = CurveBranch::trusted(vec![0.0, 1.0], 0.5, 2.0);
    let c = TrackCurve::from_branches(InputUnit::RadPerS, good, None);
    assert_eq!(
        c.wheel_speed_for(0.75),
        Corrected {
            wheel_speed_rad_s: 0.75,
            flag: CorrectionFlag::InRange
        }
    );
}

/// x with f(x) = v on [lo, hi] by plain bisection to the last bit (the independent
/// reference for `solve`).
fn bisect(b: &CurveBranch, v: f64) -> f64 {
    let [mut lo, mut hi] = b.range();
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if eval(b.coefficients(), mid) < v {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    if (eval(b.coefficients(), lo) - v).abs() <= (eval(b.coefficients(), hi) - v).abs() {
        lo
    } else {
        hi
    }
}

/// Over a sweep of the branch's speed range: (worst |x − bisection| in units of the last
/// place, worst iterations, total iterations).
fn solve_quality(b: &CurveBranch) -> (f64, u32, u32) {
    let (v_lo, v_hi) = b.speed_range_mps();
    let (mut ulps, mut its, mut total) = (0.0f64, 0u32, 0u32);
    for i in 1..2000 {
        let v = v_lo + (v_hi - v_lo) * f64::from(i) / 2000.0;
        let (x, n) = b.solve(v);
        let r = bisect(b, v);
        ulps = ulps.max((x - r).abs() / (f64::EPSILON * r.abs()));
        its = its.max(n);
        total += n;
    }
    (ulps, its, total)
}

/// The inverse is exact and cheap. Over a sweep of 1999 speeds (deterministic, so pinned at
/// the measurement: precision to ~¼ ulp above it, total iterations not above it):
/// - the paper's curve, forward / reverse: Newton, ≤ 4 iterations, 7954 / 7924 in total,
///   within 1.10 / 1.00 ulp of an independent bisection;
/// - curves flat at one end, where Newton's steps leave the bracket and bisection takes over:
///   x³ flat at 0 ≤ 57 iterations, 31037 in total, 3.94 ulp; x⁶ ≤ 60, 45196, 2.89 ulp.
///
/// A broken Newton step shows as ~50 iterations, a broken bisection as 100 or a wrong root, a
/// worse start or stopping rule as more iterations in total.
#[test]
fn inverse_is_exact_to_the_last_bits_in_few_iterations() {
    let reverse = paper_with_reverse();
    let cases = [
        (paper().forward().clone(), "paper", 1.25, 4, 7954),
        (reverse.reverse().unwrap().clone(), "reverse", 1.25, 4, 7924),
        (
            CurveBranch::trusted(vec![0.1, 0.0, 0.0, 1.0], 1e-9, 2.0),
            "x³ flat at 0",
            4.2,
            57,
            31037,
        ),
        (
            CurveBranch::trusted(vec![0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], 0.01, 2.0),
            "x⁶",
            3.2,
            60,
            45196,
        ),
    ];
    for (b, what, max_ulps, max_its, max_total) in cases {
        let (ulps, its, total) = solve_quality(&b);
        assert!(
            ulps <= max_ulps && its <= max_its && total <= max_total,
            "{what}: {ulps} ulp, {its} iterations, {total} in total; expected ≤ {max_ulps}, {max_its}, {max_total}"
        );
    }
    // the ends of the range are returned as they are
    let p = paper();
    let (v_lo, v_hi) = p.forward().speed_range_mps();
    assert_eq!(p.forward().solve(v_lo), (0.1, 0));
    assert_eq!(p.forward().solve(v_hi), (0.8, 0));
}

#[test]
fn forward_model_extrapolates_and_mirrors() {
    let c = paper_with_reverse();
    // Above hi the polynomial is evaluated: f(1.0 rev/s) = 0.001·(−2.571+48+165+1858+41).
    assert!((c.track_speed_mps(TAU) - 2.109429).abs() < 1e-12);
    // Reverse uses the reverse branch (0.9 f), without it the mirror −f(−x).
    assert!((c.track_speed_mps(-0.5 * TAU) + 0.9 * 1.0170893125).abs() < 1e-12);
    assert!((paper().track_speed_mps(-0.5 * TAU) + 1.0170893125).abs() < 1e-12);
}

#[test]
fn non_monotone_polynomial_is_rejected_with_its_turning_point() {
    // f = 0.2 + 2x − x²: maximum at x = 1 inside [0.1, 1.5].
    let err = TrackCurve::new(InputUnit::RadPerS, vec![0.2, 2.0, -1.0], [0.1, 1.5]);
    let Err(e) = err else {
        panic!("accepted a non-monotone curve")
    };
    match &e {
        CorrectionError::NotMonotone { turn, lo, hi, .. } => {
            assert!((turn.at - 1.0).abs() < 1e-12);
            assert!((turn.speed_mps - 1.2).abs() < 1e-12);
            assert_eq!((*lo, *hi), (0.1, 1.5));
        }
        other => panic!("wrong error {other}"),
    }
    let msg = e.to_string();
    assert!(
        msg.contains("turns at 1 rad/s") && msg.contains("maximum"),
        "{msg}"
    );
    // The same polynomial on [0.1, 0.9] is fine.
    assert!(TrackCurve::new(InputUnit::RadPerS, vec![0.2, 2.0, -1.0], [0.1, 0.9]).is_ok());
}

#[test]
fn curve_construction_rejects_bad_ranges() {
    let u = InputUnit::RevPerS;
    let bad = |c: Vec<f64>, r: [f64; 2]| TrackCurve::new(u, c, r).err().map(|e| e.to_string());
    let msg = bad(PAPER.to_vec(), [0.8, 0.1]).unwrap_or_default();
    assert!(
        msg.contains("forward.range = [0.8, 0.1]") && msg.contains("hi > lo"),
        "{msg}"
    );
    let msg = bad(PAPER.to_vec(), [0.0, 0.8]).unwrap_or_default();
    assert!(
        msg.contains("forward.range[0] = 0") && msg.contains("> 0 rev/s"),
        "{msg}"
    );
    let msg = bad(vec![-0.5, 1.0], [0.1, 0.8]).unwrap_or_default();
    assert!(
        msg.contains("f(range[0] = 0.1 rev/s)") && msg.contains("> 0 m/s"),
        "{msg}"
    );
    let msg = bad(vec![1.0], [0.1, 0.8]).unwrap_or_default();
    assert!(msg.contains("2..=13 coefficients"), "{msg}");
}

proptest! {
    #[test]
    fn prop_round_trip(u in 0.0f64..=1.0, with_reverse in any::<bool>()) {
        let c = if with_reverse { paper_with_reverse() } else { paper() };
        let (_, hi_f) = c.calibrated_speed_range_mps();
        let (_, hi_r) = c.reverse_calibrated_speed_range_mps();
        // u spans the whole calibrated speed range, reverse maximum to forward maximum.
        let v = -hi_r + u * (hi_f + hi_r);
        prop_assert!(round_trip_error(&c, v) < 1e-9, "v = {}", v);
    }

    #[test]
    fn prop_inverse_is_monotone(a in -2.0f64..2.0, b in -2.0f64..2.0, with_reverse in any::<bool>()) {
        let c = if with_reverse { paper_with_reverse() } else { paper() };
        let (v1, v2) = if a <= b { (a, b) } else { (b, a) };
        let w1 = c.wheel_speed_for(v1).wheel_speed_rad_s;
        let w2 = c.wheel_speed_for(v2).wheel_speed_rad_s;
        prop_assert!(w1 <= w2, "v {v1} -> {w1}, v {v2} -> {w2}");
    }
}
