//! Calibration files (schema `benthic-calibration/1`): parsing, validation, writing, the embedded paper default and the nominal identity.

use serde::{Deserialize, Serialize};

use super::curve::{CurveBranch, TrackCurve};
use super::fit::PolyFit;
use super::{CorrectionError, InputUnit};

/// The schema tag every calibration file must carry.
pub const SCHEMA: &str = "benthic-calibration/1";

const PAPER_2024_TOML: &str = include_str!("../../calibration/paper-2024.toml");
const PAPER_2024_ORIGIN: &str = "calibration/paper-2024.toml (embedded)";

/// Nominal (identity) calibration range, rad/s: wide enough never to clamp a real command.
const NOMINAL_RANGE_RAD_S: [f64; 2] = [1e-3, 1e3];

/// Statistics of the fit behind a track curve, written by a calibration tool (all optional
/// except degree and points).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitInfo {
    pub degree: u32,
    /// Number of chassis-test points used (the paper: m = 8).
    pub points: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rms_residual_mps: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_residual_mps: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r_squared: Option<f64>,
    /// How the coefficients were estimated (absent: not recorded, e.g. the paper's fit).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub method: Option<FitMethod>,
}

/// Estimator behind a fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FitMethod {
    /// Ordinary least squares, Eq. (22).
    LeastSquares,
    /// Huber M-estimate by iteratively reweighted least squares (outlier-resistant).
    Huber,
}

/// One chassis-test log a calibration was fitted from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceLog {
    /// File name (or path) as given to the tool.
    pub file: String,
    /// SHA-256 of the file's bytes, lowercase hex.
    pub sha256: String,
}

impl FitInfo {
    pub fn from_fit(fit: &PolyFit) -> Self {
        Self {
            degree: fit.coefficients.len().saturating_sub(1) as u32,
            points: fit.points as u32,
            rms_residual_mps: Some(fit.rms_residual_mps),
            max_residual_mps: Some(fit.max_residual_mps),
            r_squared: fit.r_squared,
            method: None,
        }
    }
}

/// Provenance of a calibration.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CalibrationMeta {
    /// Where the numbers come from (paper citation, test campaign).
    pub source: String,
    /// Date of the chassis test or publication, `YYYY-MM-DD`.
    pub date: Option<String>,
    /// Version of the tool that wrote the file.
    pub tool_version: Option<String>,
    /// SHA-256 (lowercase hex) of the chassis-test log the fit was made from (single-log fits).
    pub source_log_sha256: Option<String>,
    /// Every log the fit was made from, with its SHA-256 (`[[source_logs]]`; empty: not recorded).
    pub source_logs: Vec<SourceLog>,
    pub notes: Option<String>,
    pub left_fit: Option<FitInfo>,
    pub right_fit: Option<FitInfo>,
}

/// Drive-wheel speed correction for both tracks.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    pub name: String,
    pub left: TrackCurve,
    pub right: TrackCurve,
    pub meta: CalibrationMeta,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
enum OutputUnit {
    #[serde(rename = "m/s")]
    MetrePerSecond,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CalibrationFile {
    schema: String,
    name: String,
    source: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    date: Option<String>,
    input_unit: InputUnit,
    output_unit: OutputUnit,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    tool_version: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    source_log_sha256: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    notes: Option<String>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    source_logs: Vec<SourceLog>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    left: Option<TrackFile>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    right: Option<TrackFile>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TrackFile {
    /// Overrides the file's `input_unit` for this track.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    input_unit: Option<InputUnit>,
    // Options so that a missing one is reported with its full path (serde says only the key).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    coefficients: Option<Vec<f64>>,
    /// `[lo, hi]`; a Vec because serde would silently drop extra elements of a `[f64; 2]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    range: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    fit: Option<FitInfo>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    reverse: Option<BranchFile>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct BranchFile {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    coefficients: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    range: Option<Vec<f64>>,
}

impl Calibration {
    /// Parses and validates a calibration file; `origin` (usually the path) prefixes every error.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, CorrectionError> {
        let file: CalibrationFile = toml::from_str(text).map_err(|e| CorrectionError::Parse {
            origin: origin.to_string(),
            message: describe_toml_error(text, &e),
        })?;
        if file.schema != SCHEMA {
            return Err(invalid(
                origin,
                "schema",
                &format!("{:?}", file.schema),
                &format!("{SCHEMA:?}"),
            ));
        }
        let track = |t: Option<TrackFile>,
                     side: &str|
         -> Result<(TrackCurve, Option<FitInfo>), CorrectionError> {
            let Some(t) = t else {
                return Err(CorrectionError::MissingField {
                    origin: origin.to_string(),
                    field: side.to_string(),
                    expected: format!("a [{side}] table with coefficients and range"),
                });
            };
            let unit = t.input_unit.unwrap_or(file.input_unit);
            let forward = branch(t.coefficients, t.range, unit, origin, side)?;
            let reverse = match t.reverse {
                Some(r) => {
                    let field = format!("{side}.reverse");
                    Some(branch(r.coefficients, r.range, unit, origin, &field)?)
                }
                None => None,
            };
            Ok((TrackCurve::from_branches(unit, forward, reverse), t.fit))
        };
        let (left, left_fit) = track(file.left, "left")?;
        let (right, right_fit) = track(file.right, "right")?;
        let calibration = Self {
            name: file.name,
            left,
            right,
            meta: CalibrationMeta {
                source: file.source,
                date: file.date,
                tool_version: file.tool_version,
                source_log_sha256: file.source_log_sha256,
                source_logs: file.source_logs,
                notes: file.notes,
                left_fit,
                right_fit,
            },
        };
        calibration.validate(origin)?;
        Ok(calibration)
    }

    /// Checks name and metadata (the curves are valid by construction).
    pub fn validate(&self, origin: &str) -> Result<(), CorrectionError> {
        let name_ok = (1..=64).contains(&self.name.len())
            && self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
        if !name_ok {
            return Err(invalid(
                origin,
                "name",
                &format!("{:?}", self.name),
                "1..=64 characters of A-Z a-z 0-9 . _ -",
            ));
        }
        let m = &self.meta;
        if m.source.trim().is_empty() {
            return Err(invalid(
                origin,
                "source",
                "\"\"",
                "a non-empty citation or test description",
            ));
        }
        if let Some(d) = &m.date
            && !is_iso_date(d)
        {
            return Err(invalid(
                origin,
                "date",
                &format!("{d:?}"),
                "a date \"YYYY-MM-DD\"",
            ));
        }
        if let Some(v) = &m.tool_version
            && v.trim().is_empty()
        {
            return Err(invalid(
                origin,
                "tool_version",
                "\"\"",
                "a non-empty version string",
            ));
        }
        if let Some(h) = &m.source_log_sha256
            && !is_sha256_hex(h)
        {
            return Err(invalid(
                origin,
                "source_log_sha256",
                &format!("{h:?}"),
                "64 lowercase hexadecimal digits",
            ));
        }
        for (i, log) in m.source_logs.iter().enumerate() {
            if log.file.trim().is_empty() {
                return Err(invalid(
                    origin,
                    &format!("source_logs[{i}].file"),
                    "\"\"",
                    "the log's file name",
                ));
            }
            if !is_sha256_hex(&log.sha256) {
                return Err(invalid(
                    origin,
                    &format!("source_logs[{i}].sha256"),
                    &format!("{:?}", log.sha256),
                    "64 lowercase hexadecimal digits",
                ));
            }
        }
        for (side, curve, fit) in [
            ("left", &self.left, &m.left_fit),
            ("right", &self.right, &m.right_fit),
        ] {
            if let Some(fit) = fit {
                validate_fit_info(origin, side, fit, curve.forward().coefficients().len())?;
            }
        }
        Ok(())
    }

    /// Writes the calibration as TOML that [`Self::from_toml_str`] reads back to an equal value.
    pub fn to_toml_string(&self) -> String {
        let unit = self.left.input_unit();
        let track = |c: &TrackCurve, fit: &Option<FitInfo>| TrackFile {
            input_unit: (c.input_unit() != unit).then_some(c.input_unit()),
            coefficients: Some(c.forward().coefficients().to_vec()),
            range: Some(c.forward().range().to_vec()),
            fit: fit.clone(),
            reverse: c.reverse().map(|r| BranchFile {
                coefficients: Some(r.coefficients().to_vec()),
                range: Some(r.range().to_vec()),
            }),
        };
        let file = CalibrationFile {
            schema: SCHEMA.to_string(),
            name: self.name.clone(),
            source: self.meta.source.clone(),
            date: self.meta.date.clone(),
            input_unit: unit,
            output_unit: OutputUnit::MetrePerSecond,
            tool_version: self.meta.tool_version.clone(),
            source_log_sha256: self.meta.source_log_sha256.clone(),
            notes: self.meta.notes.clone(),
            source_logs: self.meta.source_logs.clone(),
            left: Some(track(&self.left, &self.meta.left_fit)),
            right: Some(track(&self.right, &self.meta.right_fit)),
        };
        match toml::to_string(&file) {
            Ok(s) => s,
            Err(e) => {
                // Not reachable for this plain structure; a comment keeps the signature total.
                tracing::warn!(%e, "calibration could not be serialised");
                format!(
                    "# benthic: calibration {:?} could not be serialised: {e}\n",
                    self.name
                )
            }
        }
    }

    /// The shipped default: the paper's fit for both tracks, read from the embedded file.
    pub fn paper_2024() -> Self {
        match Self::from_toml_str(PAPER_2024_TOML, PAPER_2024_ORIGIN) {
            Ok(c) => c,
            Err(e) => {
                // Not reachable (a test parses the file and compares it with this fallback).
                tracing::error!(%e, "embedded calibration invalid; using the built-in copy");
                Self::paper_2024_builtin()
            }
        }
    }

    /// The same calibration as `calibration/paper-2024.toml`, built in code.
    fn paper_2024_builtin() -> Self {
        let coefficients = vec![0.041, 1.858, 0.165, 0.048, -0.002571];
        let curve = || {
            TrackCurve::from_branches(
                InputUnit::RevPerS,
                CurveBranch::trusted(coefficients.clone(), 0.1, 0.8),
                None,
            )
        };
        let fit = Some(FitInfo {
            degree: 4,
            points: 8,
            rms_residual_mps: None,
            max_residual_mps: None,
            r_squared: None,
            method: None,
        });
        Self {
            name: "paper-2024".to_string(),
            left: curve(),
            right: curve(),
            meta: CalibrationMeta {
                source: PAPER_SOURCE.to_string(),
                date: Some("2024-07-21".to_string()),
                left_fit: fit.clone(),
                right_fit: fit,
                ..CalibrationMeta::default()
            },
        }
    }

    /// Identity correction v = r·ω on both tracks ("no correction" runs and tests).
    ///
    /// `wheel_radius_m` should come from validated `VehicleParams`; a non-positive or
    /// non-finite radius is logged, and the resulting curves answer every inverse request
    /// with 0 rad/s flagged `Invalid` (see [`Self::try_nominal`] for a checked version).
    pub fn nominal(wheel_radius_m: f64) -> Self {
        match Self::try_nominal(wheel_radius_m) {
            Ok(c) => c,
            Err(e) => {
                tracing::warn!(%e, "nominal calibration with an invalid wheel radius");
                let [lo, hi] = NOMINAL_RANGE_RAD_S;
                let curve = || {
                    TrackCurve::from_branches(
                        InputUnit::RadPerS,
                        CurveBranch::trusted(vec![0.0, wheel_radius_m], lo, hi),
                        None,
                    )
                };
                Self::nominal_with(curve(), curve())
            }
        }
    }

    /// [`Self::nominal`] that rejects an invalid wheel radius.
    pub fn try_nominal(wheel_radius_m: f64) -> Result<Self, CorrectionError> {
        if !(wheel_radius_m.is_finite() && wheel_radius_m > 0.0) {
            return Err(invalid(
                "<nominal>",
                "wheel_radius_m",
                &wheel_radius_m.to_string(),
                "a finite radius > 0 m",
            ));
        }
        let curve = TrackCurve::new(
            InputUnit::RadPerS,
            vec![0.0, wheel_radius_m],
            NOMINAL_RANGE_RAD_S,
        )?;
        Ok(Self::nominal_with(curve.clone(), curve))
    }

    fn nominal_with(left: TrackCurve, right: TrackCurve) -> Self {
        Self {
            name: "nominal".to_string(),
            left,
            right,
            meta: CalibrationMeta {
                source: "identity v = r·ω (no drive-wheel speed correction)".to_string(),
                ..CalibrationMeta::default()
            },
        }
    }
}

const PAPER_SOURCE: &str = "Wu, H., Chen, Y., & Qin, H. (2024). Model Predictive Control for Enhanced Trajectory Tracking of Autonomous Deep-Sea Tracked Mining Vehicles. IECE Transactions on Intelligent Unmanned Systems, 1(1), 31-43. doi:10.62762/TIUS.2024.557673. Eq. (22), Fig. 5.";

fn invalid(origin: &str, field: &str, value: &str, expected: &str) -> CorrectionError {
    CorrectionError::InvalidField {
        origin: origin.to_string(),
        field: field.to_string(),
        value: value.to_string(),
        expected: expected.to_string(),
    }
}

fn branch(
    coefficients: Option<Vec<f64>>,
    range: Option<Vec<f64>>,
    unit: InputUnit,
    origin: &str,
    field: &str,
) -> Result<CurveBranch, CorrectionError> {
    let missing = |key: &str, expected: &str| CorrectionError::MissingField {
        origin: origin.to_string(),
        field: format!("{field}.{key}"),
        expected: expected.to_string(),
    };
    let Some(coefficients) = coefficients else {
        return Err(missing(
            "coefficients",
            "polynomial coefficients in ascending powers, e.g. [0.041, 1.858, 0.165]",
        ));
    };
    let Some(range) = range else {
        return Err(missing(
            "range",
            "the calibrated wheel-speed range [lo, hi] in the input unit",
        ));
    };
    let pair = match range.as_slice() {
        &[lo, hi] => [lo, hi],
        _ => {
            return Err(invalid(
                origin,
                &format!("{field}.range"),
                &format!("{range:?}"),
                "exactly two wheel speeds [lo, hi]",
            ));
        }
    };
    CurveBranch::new(coefficients, pair, unit, origin, field)
}

fn validate_fit_info(
    origin: &str,
    side: &str,
    fit: &FitInfo,
    n_coefficients: usize,
) -> Result<(), CorrectionError> {
    let field = |f: &str| format!("{side}.fit.{f}");
    let degree = n_coefficients.saturating_sub(1);
    if fit.degree as usize != degree {
        return Err(invalid(
            origin,
            &field("degree"),
            &fit.degree.to_string(),
            &format!("{degree} (the number of {side}.coefficients minus one)"),
        ));
    }
    if (fit.points as usize) < degree + 1 {
        return Err(invalid(
            origin,
            &field("points"),
            &fit.points.to_string(),
            &format!(">= {} (degree + 1)", degree + 1),
        ));
    }
    for (name, value) in [
        ("rms_residual_mps", fit.rms_residual_mps),
        ("max_residual_mps", fit.max_residual_mps),
    ] {
        if let Some(v) = value
            && !(v.is_finite() && v >= 0.0)
        {
            return Err(invalid(
                origin,
                &field(name),
                &v.to_string(),
                "a finite value >= 0 m/s",
            ));
        }
    }
    if let (Some(rms), Some(max)) = (fit.rms_residual_mps, fit.max_residual_mps)
        && max < rms
    {
        return Err(invalid(
            origin,
            &field("max_residual_mps"),
            &max.to_string(),
            &format!(">= rms_residual_mps = {rms}"),
        ));
    }
    if let Some(r2) = fit.r_squared
        && !(r2.is_finite() && r2 <= 1.0)
    {
        return Err(invalid(
            origin,
            &field("r_squared"),
            &r2.to_string(),
            "a finite value <= 1",
        ));
    }
    Ok(())
}

fn is_sha256_hex(h: &str) -> bool {
    h.len() == 64 && h.chars().all(|c| matches!(c, '0'..='9' | 'a'..='f'))
}

fn is_iso_date(s: &str) -> bool {
    let b = s.as_bytes();
    if b.len() != 10 || b[4] != b'-' || b[7] != b'-' {
        return false;
    }
    let num = |r: std::ops::Range<usize>| -> Option<u32> {
        let part = &s[r];
        part.bytes()
            .all(|c| c.is_ascii_digit())
            .then(|| part.parse().ok())
            .flatten()
    };
    matches!((num(0..4), num(5..7), num(8..10)), (Some(_), Some(m), Some(d)) if (1..=12).contains(&m) && (1..=31).contains(&d))
}

/// One-line description of a TOML/serde error: line and column plus serde's message (which
/// names the offending field and what was expected).
fn describe_toml_error(text: &str, e: &toml::de::Error) -> String {
    let message = e.message().trim();
    match e.span() {
        Some(span) => {
            let before = text.get(..span.start).unwrap_or(text);
            let line = before.matches('\n').count() + 1;
            let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
            format!("line {line}, column {column}: {message}")
        }
        None => message.to_string(),
    }
}

#[cfg(test)]
#[path = "calibration_tests.rs"]
mod tests;
