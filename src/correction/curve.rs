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
            (self.solve(v).0, CorrectionFlag::InRange)
        }
    }

    /// f(x) = v on [lo, hi] for f(lo) ≤ v ≤ f(hi): Newton, falling back to bisection whenever
    /// a step leaves the bracket, so it converges for any increasing f. Returns x and the
    /// iterations taken (0 at the ends of the range; tests bound them).
    fn solve(&self, v: f64) -> (f64, u32) {
        if v == self.speed_lo_mps {
            return (self.lo, 0);
        }
        if v == self.speed_hi_mps {
            return (self.hi, 0);
        }
        let (mut a, mut b) = (self.lo, self.hi);
        let mut x = a + (b - a) * (v - self.speed_lo_mps) / (self.speed_hi_mps - self.speed_lo_mps);
        for it in 1..=100 {
            let g = eval(&self.coefficients, x) - v;
            if g == 0.0 {
                return (x, it);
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
                return (next, it);
            }
            x = next;
        }
        (x, 100)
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
#[path = "curve_tests.rs"]
mod tests;
