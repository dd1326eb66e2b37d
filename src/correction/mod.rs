//! Drive-wheel speed correction (paper Eq. 21–22): error type, units, slip, and the re-exports of fit, curve and calibration.
//!
//! The chassis test maps drive-wheel speed to real track speed, v_real = f(ω). At run time the
//! supervisor asks the inverse, ω_cmd = f⁻¹(v_desired), per track ([`TrackCurve::wheel_speed_for`]),
//! and the simulator's truth model uses the forward map ([`TrackCurve::track_speed_mps`]).

mod calibration;
mod curve;
mod fit;
mod poly;

use std::f64::consts::TAU;
use std::fmt;

use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use calibration::{Calibration, CalibrationMeta, FitInfo, FitMethod, SCHEMA, SourceLog};
pub use curve::{Corrected, CorrectionFlag, CurveBranch, TrackCurve};
pub use fit::{MAX_FIT_DEGREE, PolyFit, fit_polynomial};
pub use poly::{Turn, TurnKind};

/// Unit of the wheel speed that a calibration polynomial takes as its argument.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum InputUnit {
    #[serde(rename = "rad/s")]
    RadPerS,
    #[serde(rename = "rev/s")]
    RevPerS,
}

impl InputUnit {
    /// How many rad/s one unit is.
    pub fn rad_s_per_unit(self) -> f64 {
        match self {
            InputUnit::RadPerS => 1.0,
            InputUnit::RevPerS => TAU,
        }
    }

    /// Converts a wheel speed in rad/s into this unit.
    pub fn from_rad_s(self, wheel_rad_s: f64) -> f64 {
        match self {
            InputUnit::RadPerS => wheel_rad_s,
            InputUnit::RevPerS => wheel_rad_s / TAU,
        }
    }

    /// Converts a wheel speed in this unit into rad/s.
    pub fn to_rad_s(self, wheel_speed: f64) -> f64 {
        wheel_speed * self.rad_s_per_unit()
    }

    /// The spelling used in calibration files and messages.
    pub fn symbol(self) -> &'static str {
        match self {
            InputUnit::RadPerS => "rad/s",
            InputUnit::RevPerS => "rev/s",
        }
    }
}

impl fmt::Display for InputUnit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.symbol())
    }
}

/// Errors of the correction module: fitting, curve validation and calibration files.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CorrectionError {
    #[error("polynomial fit of degree {degree} needs at least {needed} points, got {points}")]
    TooFewPoints {
        points: usize,
        degree: usize,
        needed: usize,
    },
    #[error("polynomial fit degree {degree} is out of range; allowed 0..={max}")]
    DegreeOutOfRange { degree: usize, max: usize },
    #[error("fit input {what} has {got} values but there are {expected} wheel speeds")]
    LengthMismatch {
        what: &'static str,
        got: usize,
        expected: usize,
    },
    #[error("fit input {what}[{index}] = {value} is not finite")]
    NonFiniteInput {
        what: &'static str,
        index: usize,
        value: f64,
    },
    #[error("fit weight[{index}] = {value} is out of range; allowed finite and >= 0")]
    InvalidWeight { index: usize, value: f64 },
    #[error(
        "polynomial fit of degree {degree} is singular: {distinct} distinct wheel speeds with positive weight, at least {needed} needed"
    )]
    Singular {
        distinct: usize,
        degree: usize,
        needed: usize,
    },
    #[error(
        "polynomial fit of degree {degree} is numerically singular: scaled design condition number {condition:.3e} exceeds {limit:.1e} (wheel speeds nearly coincide)"
    )]
    IllConditioned {
        degree: usize,
        condition: f64,
        limit: f64,
    },
    #[error("{origin}: cannot parse calibration: {message}")]
    Parse { origin: String, message: String },
    #[error("{origin}: {field} is missing; expected {expected}")]
    MissingField {
        origin: String,
        field: String,
        expected: String,
    },
    #[error("{origin}: {field} = {value} is invalid; expected {expected}")]
    InvalidField {
        origin: String,
        field: String,
        value: String,
        expected: String,
    },
    #[error(
        "{origin}: {field} is not strictly increasing over the calibrated range [{lo}, {hi}] {unit}: {turn}; expected f' > 0 throughout the range (narrow the range or refit)"
    )]
    NotMonotone {
        origin: String,
        field: String,
        lo: f64,
        hi: f64,
        unit: InputUnit,
        turn: Turn,
    },
}

/// Below this real track speed the slip ratio of Eq. (21) is not defined (division by ≈ 0).
pub const SLIP_MIN_SPEED_MPS: f64 = 1e-3;

/// Eq. (21): slip i = (v_real − v_ref)/v_real with the theoretical speed v_ref = r·ω.
///
/// `None` when |v_real| < [`SLIP_MIN_SPEED_MPS`] or any input is not finite. The sign follows
/// the paper: a track moving faster than r·ω (as the paper's chassis test says it does, by
/// 8–10 %) has i > 0; forward and reverse give the same sign because the ratio cancels it.
pub fn slip_ratio(v_real_mps: f64, wheel_rad_s: f64, wheel_radius_m: f64) -> Option<f64> {
    if !(v_real_mps.is_finite() && wheel_rad_s.is_finite() && wheel_radius_m.is_finite()) {
        return None;
    }
    if v_real_mps.abs() < SLIP_MIN_SPEED_MPS {
        return None;
    }
    let v_ref_mps = wheel_radius_m * wheel_rad_s;
    Some((v_real_mps - v_ref_mps) / v_real_mps)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unit_conversion_round_trips() {
        assert_eq!(InputUnit::RadPerS.from_rad_s(2.5), 2.5);
        assert!((InputUnit::RevPerS.from_rad_s(TAU) - 1.0).abs() < 1e-15);
        assert!((InputUnit::RevPerS.to_rad_s(0.5) - std::f64::consts::PI).abs() < 1e-15);
        assert_eq!(InputUnit::RevPerS.to_string(), "rev/s");
    }

    #[test]
    fn slip_matches_eq21() {
        // v_real = 1.1, r·ω = 0.3·3 = 0.9: i = 0.2/1.1.
        let i = slip_ratio(1.1, 3.0, 0.3);
        assert!(matches!(i, Some(s) if (s - 0.2 / 1.1).abs() < 1e-15));
        // Reverse: same ratio, the signs cancel.
        let i = slip_ratio(-1.1, -3.0, 0.3);
        assert!(matches!(i, Some(s) if (s - 0.2 / 1.1).abs() < 1e-15));
        // Pure slip (wheel spinning, track still) has no defined ratio.
        assert_eq!(slip_ratio(0.0, 3.0, 0.3), None);
        assert_eq!(slip_ratio(5e-4, 3.0, 0.3), None);
        assert_eq!(slip_ratio(f64::NAN, 3.0, 0.3), None);
        assert_eq!(slip_ratio(1.0, f64::INFINITY, 0.3), None);
    }
}
