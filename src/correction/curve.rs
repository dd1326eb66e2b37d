//! Run-time track curve: forward map v = f(ω) and its inverse ω = f⁻¹(v) with blend, clamp, reverse and flags.
//!
//! A branch is a polynomial that is strictly increasing over its calibrated wheel-speed range
//! [lo, hi] (lo > 0) with f(lo) > 0. Below lo it is replaced by the straight line from (0, 0) to
//! (lo, f(lo)), so a track stands still exactly when its wheel does (the paper's fit has
//! f(0) = 0.041 m/s, which would otherwise creep). Negative wheel speeds use the reverse branch,
//! or the forward one mirrored (v = −f(−ω)) when there is none.

use serde::{Deserialize, Serialize};

use super::fit::{MAX_FIT_DEGREE, PolyFit};
use super::poly::{check_increasing, derivative, eval};
use super::{CorrectionError, InputUnit};

/// How a requested track speed was turned into a wheel speed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CorrectionFlag {
    /// |v| within the calibrated speed range: ω = f⁻¹(v).
    InRange,
    /// 0 ≤ |v| < f(lo): linear blend to (0, 0) (v = 0 gives exactly ω = 0).
    BelowRange,
    /// |v| > f(hi): the wheel speed is clamped to the calibrated maximum.
    Clamped,
    /// v was not finite (NaN or ±∞): ω = 0, the safe command.
    Invalid,
}

/// A corrected wheel-speed command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Corrected {
    pub wheel_speed_rad_s: f64,
    pub flag: CorrectionFlag,
}

/// One direction of a track curve: polynomial (ascending, in the curve's input unit) and range.
#[derive(Debug, Clone, PartialEq)]
pub struct CurveBranch {
    coefficients: Vec<f64>,
    derivative: Vec<f64>,
    lo: f64,
    hi: f64,
    speed_lo_mps: f64,
    speed_hi_mps: f64,
}

impl CurveBranch {
    /// Validates and builds a branch; `origin` and `field` name it in errors.
    pub(crate) fn new(
        coefficients: Vec<f64>,
        range: [f64; 2],
        unit: InputUnit,
        origin: &str,
        field: &str,
    ) -> Result<Self, CorrectionError> {
        let invalid = |f: String, value: String, expected: String| CorrectionError::InvalidField {
            origin: origin.to_string(),
            field: f,
            value,
            expected,
        };
        let n = coefficients.len();
        if !(2..=MAX_FIT_DEGREE + 1).contains(&n) {
            return Err(invalid(
                format!("{field}.coefficients"),
                format!("{n} values"),
                format!(
                    "2..={} coefficients in ascending powers (degree 1..={MAX_FIT_DEGREE})",
                    MAX_FIT_DEGREE + 1
                ),
            ));
        }
        if let Some(k) = coefficients.iter().position(|c| !c.is_finite()) {
            return Err(invalid(
                format!("{field}.coefficients[{k}]"),
                coefficients[k].to_string(),
                "a finite number".to_string(),
            ));
        }
        let [lo, hi] = range;
        if !(lo.is_finite() && lo > 0.0) {
            return Err(invalid(
                format!("{field}.range[0]"),
                lo.to_string(),
                format!(
                    "a finite lower wheel speed > 0 {unit} (below it the curve blends linearly to (0, 0))"
                ),
            ));
        }
        if !(hi.is_finite() && hi > lo) {
            return Err(invalid(
                format!("{field}.range"),
                format!("[{lo}, {hi}]"),
                format!("[lo, hi] with finite hi > lo = {lo} {unit}"),
            ));
        }
        if let Err(turn) = check_increasing(&coefficients, lo, hi, unit) {
            return Err(CorrectionError::NotMonotone {
                origin: origin.to_string(),
                field: field.to_string(),
                lo,
                hi,
                unit,
                turn,
            });
        }
        let speed_lo_mps = eval(&coefficients, lo);
        if speed_lo_mps.is_nan() || speed_lo_mps <= 0.0 || speed_lo_mps.is_infinite() {
            return Err(invalid(
                format!("{field}: f(range[0] = {lo} {unit})"),
                format!("{speed_lo_mps} m/s"),
                "> 0 m/s (a track must move forward at its lowest calibrated wheel speed)"
                    .to_string(),
            ));
        }
        Ok(Self::trusted(coefficients, lo, hi))
    }

    /// Builds without validation; only for curves whose validity is known (tests cover them).
    pub(crate) fn trusted(coefficients: Vec<f64>, lo: f64, hi: f64) -> Self {
        let speed_lo_mps = eval(&coefficients, lo);
        let speed_hi_mps = eval(&coefficients, hi);
        Self {
            derivative: derivative(&coefficients),
            coefficients,
            lo,
            hi,
            speed_lo_mps,
            speed_hi_mps,
        }
    }

    /// Ascending coefficients in the curve's input unit.
    pub fn coefficients(&self) -> &[f64] {
        &self.coefficients
    }

    /// Calibrated wheel-speed range [lo, hi] in the curve's input unit.
    pub fn range(&self) -> [f64; 2] {
        [self.lo, self.hi]
    }

    /// (f(lo), f(hi)) in m/s.
    pub fn speed_range_mps(&self) -> (f64, f64) {
        (self.speed_lo_mps, self.speed_hi_mps)
    }

    /// Speed for a non-negative wheel speed x (input unit).
    fn speed(&self, x: f64) -> f64 {
        if x < self.lo {
            self.speed_lo_mps * x / self.lo
        } else {
            eval(&self.coefficients, x)
        }
    }

    /// Wheel speed (input unit) for a finite speed v ≥ 0.
    fn inverse(&self, v: f64) -> (f64, CorrectionFlag) {
        let (v_lo, v_hi) = (self.speed_lo_mps, self.speed_hi_mps);
        // Guards curves built by `trusted` from bad data: never command motion from garbage.
        if !(v_lo > 0.0 && v_hi > v_lo && v_hi.is_finite()) {
            return (0.0, CorrectionFlag::Invalid);
        }
        if v < v_lo {
            (self.lo * v / v_lo, CorrectionFlag::BelowRange)
        } else if v > v_hi {
            (self.hi, CorrectionFlag::Clamped)
        } else {
            (self.solve(v), CorrectionFlag::InRange)
        }
    }

    /// f(x) = v on [lo, hi] for f(lo) ≤ v ≤ f(hi): Newton, falling back to bisection whenever
    /// a step leaves the bracket, so it converges for any increasing f.
    fn solve(&self, v: f64) -> f64 {
        if v == self.speed_lo_mps {
            return self.lo;
        }
        if v == self.speed_hi_mps {
            return self.hi;
        }
        let (mut a, mut b) = (self.lo, self.hi);
        let mut x = a + (b - a) * (v - self.speed_lo_mps) / (self.speed_hi_mps - self.speed_lo_mps);
        for _ in 0..100 {
            let g = eval(&self.coefficients, x) - v;
            if g == 0.0 {
                return x;
            }
            if g < 0.0 {
                a = x;
            } else {
                b = x;
            }
            let slope = eval(&self.derivative, x);
            let newton = x - g / slope;
            let next = if slope > 0.0 && newton > a && newton < b {
                newton
            } else {
                0.5 * (a + b)
            };
            if (next - x).abs() <= 2.0 * f64::EPSILON * x.abs() || b - a <= 2.0 * f64::EPSILON * b {
                return next;
            }
            x = next;
        }
        x
    }
}

/// Calibration of one track: v_real = f(ω), forward branch plus optional reverse branch.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackCurve {
    input_unit: InputUnit,
    forward: CurveBranch,
    reverse: Option<CurveBranch>,
}

impl TrackCurve {
    /// Validated curve from ascending coefficients and range [lo, hi], both in `input_unit`.
    pub fn new(
        input_unit: InputUnit,
        coefficients: Vec<f64>,
        range: [f64; 2],
    ) -> Result<Self, CorrectionError> {
        Ok(Self {
            input_unit,
            forward: CurveBranch::new(coefficients, range, input_unit, "<curve>", "forward")?,
            reverse: None,
        })
    }

    /// Curve from a fit, calibrated over `range` (input unit of the fit).
    pub fn from_fit(fit: &PolyFit, range: [f64; 2]) -> Result<Self, CorrectionError> {
        Self::new(fit.input_unit, fit.coefficients.clone(), range)
    }

    /// Adds a reverse calibration: for ω < 0, v = −f_rev(−ω) (f_rev in the same input unit).
    pub fn with_reverse(
        self,
        coefficients: Vec<f64>,
        range: [f64; 2],
    ) -> Result<Self, CorrectionError> {
        let reverse = CurveBranch::new(coefficients, range, self.input_unit, "<curve>", "reverse")?;
        Ok(Self {
            reverse: Some(reverse),
            ..self
        })
    }

    pub(crate) fn from_branches(
        input_unit: InputUnit,
        forward: CurveBranch,
        reverse: Option<CurveBranch>,
    ) -> Self {
        Self {
            input_unit,
            forward,
            reverse,
        }
    }

    pub fn input_unit(&self) -> InputUnit {
        self.input_unit
    }

    pub fn forward(&self) -> &CurveBranch {
        &self.forward
    }

    pub fn reverse(&self) -> Option<&CurveBranch> {
        self.reverse.as_ref()
    }

    fn reverse_branch(&self) -> &CurveBranch {
        self.reverse.as_ref().unwrap_or(&self.forward)
    }

    /// Forward model: real track speed for a wheel speed (truth model, replay, estimator).
    ///
    /// Within [lo, hi]: f. Between 0 and lo: the line from (0, 0) to (lo, f(lo)). Above hi: the
    /// polynomial itself, extrapolated — the truth model may drive wheels past the calibrated
    /// range, and for the shipped quartic f keeps rising (f' > 0 up to ≈ 16.6 rev/s); for other
    /// fits extrapolation is only as good as the polynomial. Negative ω: the reverse branch, or
    /// −f(−ω). NaN gives NaN.
    pub fn track_speed_mps(&self, wheel_rad_s: f64) -> f64 {
        let x = self.input_unit.from_rad_s(wheel_rad_s);
        if x >= 0.0 {
            self.forward.speed(x)
        } else {
            -self.reverse_branch().speed(-x)
        }
    }

    /// Inverse model: the wheel speed that makes the track run at `speed_mps` (Eq. 22 inverted).
    ///
    /// Within the calibrated speed range f⁻¹ by safeguarded Newton; below f(lo) the linear blend
    /// (flag `BelowRange`, also for 0); above f(hi) the wheel speed is clamped to hi (flag
    /// `Clamped`). Reverse speeds mirror this on the reverse branch. A non-finite request gives
    /// 0 rad/s flagged `Invalid`; the caller counts flags (this is called every control period,
    /// so it logs only at debug level).
    pub fn wheel_speed_for(&self, speed_mps: f64) -> Corrected {
        if !speed_mps.is_finite() {
            tracing::debug!(speed_mps, "non-finite track speed request; commanding 0");
            return Corrected {
                wheel_speed_rad_s: 0.0,
                flag: CorrectionFlag::Invalid,
            };
        }
        let (x, flag) = if speed_mps >= 0.0 {
            self.forward.inverse(speed_mps)
        } else {
            let (x, flag) = self.reverse_branch().inverse(-speed_mps);
            (-x, flag)
        };
        Corrected {
            wheel_speed_rad_s: self.input_unit.to_rad_s(x),
            flag,
        }
    }

    /// Forward calibrated speed range (f(lo), f(hi)), m/s.
    pub fn calibrated_speed_range_mps(&self) -> (f64, f64) {
        self.forward.speed_range_mps()
    }

    /// Reverse calibrated speed range as magnitudes (f_rev(lo), f_rev(hi)), m/s.
    pub fn reverse_calibrated_speed_range_mps(&self) -> (f64, f64) {
        self.reverse_branch().speed_range_mps()
    }

    /// Forward calibrated wheel-speed range [lo, hi] in rad/s (for the MPC's input bounds).
    pub fn calibrated_wheel_range_rad_s(&self) -> (f64, f64) {
        let [lo, hi] = self.forward.range();
        (self.input_unit.to_rad_s(lo), self.input_unit.to_rad_s(hi))
    }
}

#[cfg(test)]
mod tests {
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
}
