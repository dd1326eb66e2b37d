//! `benthic calibrate`: chassis-test logs → steady-state points → per-track correction polynomials (Eq. 21–22); errors, configuration and the pure pipeline.
//!
//! Pipeline: [`csv_log`] parses each log (`&str` plus an origin for errors), [`steady`] finds the
//! held set speeds and averages each to one (ω, v) point, [`fit`] fits f per track (degree by
//! leave-one-out cross-validation, optional Huber IRLS) and validates monotonicity, then
//! [`to_calibration`] builds a [`Calibration`] in the schema of `calibration/paper-2024.toml`.
//! [`report`] and [`plot`] render the result; [`cli`] is the only part that touches files.

pub mod cli;
pub mod csv_log;
pub mod fit;
pub mod plot;
pub mod report;
pub mod steady;

use serde::Deserialize;
use thiserror::Error;

use crate::correction::{
    Calibration, CalibrationMeta, CorrectionError, FitInfo, FitMethod, SourceLog,
};
use crate::inputs::Track;

pub use cli::{CliOptions, CliOutput, iso_date_from_unix_s, run_cli};
pub use csv_log::{InputKind, ParsedLog, Sample, parse_log};
pub use fit::{CvScore, DegreeChoice, FitConfig, TrackFit, fit_track, huber_fit};
pub use steady::{Exclusion, SteadyConfig, SteadyPoint, detect_steady};

/// Errors of `benthic calibrate`. Input errors name the file (origin) and line.
#[derive(Debug, Error)]
pub enum CalibrateError {
    #[error("no chassis-test log given")]
    NoLogs,
    #[error("{origin}: line {line}: missing column {column:?}; expected {expected}")]
    MissingColumn {
        origin: String,
        line: usize,
        column: &'static str,
        expected: &'static str,
    },
    #[error("{origin}: line {line}: track = {value:?} is not a track; expected left or right")]
    UnknownTrack {
        origin: String,
        line: usize,
        value: String,
    },
    #[error("{origin}: line {line}: {column} = {value:?} is not a number")]
    BadNumber {
        origin: String,
        line: usize,
        column: &'static str,
        value: String,
    },
    #[error("{origin}: line {line}: {column} = {value} is not finite; expected a finite number")]
    NonFinite {
        origin: String,
        line: usize,
        column: &'static str,
        value: f64,
    },
    #[error(
        "{origin}: line {line}: time_s = {time_s} is earlier than time_s = {previous_s} on line {previous_line}; rows must be in time order"
    )]
    TimeNotMonotone {
        origin: String,
        line: usize,
        time_s: f64,
        previous_s: f64,
        previous_line: usize,
    },
    #[error(
        "{origin}: line {line}: time_s = {time_s} repeats the {track} sample of line {previous_line}; each track needs strictly increasing times"
    )]
    DuplicateTime {
        origin: String,
        line: usize,
        time_s: f64,
        track: &'static str,
        previous_line: usize,
    },
    #[error("{origin}: line {line}: {message}")]
    Csv {
        origin: String,
        line: usize,
        message: String,
    },
    #[error("{origin}: no data rows after the header")]
    NoData { origin: String },
    #[error(
        "{track} track: {found} steady point(s) usable ({points}), but {what} needs at least {needed}; lower --degree, add set speeds or relax the steady-state detection (--steady-tol-rad-s, --min-hold-s)"
    )]
    TooFewPoints {
        track: &'static str,
        found: usize,
        needed: usize,
        what: String,
        points: String,
    },
    #[error("{track} track: fit of degree {degree} failed: {error}")]
    Fit {
        track: &'static str,
        degree: usize,
        error: Box<CorrectionError>,
    },
    #[error("{error}")]
    Curve {
        track: &'static str,
        error: Box<CorrectionError>,
    },
    #[error("{field} = {value} is out of range; allowed {allowed}")]
    Config {
        field: &'static str,
        value: String,
        allowed: &'static str,
    },
    #[error("the new calibration is invalid: {0}")]
    Output(Box<CorrectionError>),
    #[error("cannot read {path}: {error}")]
    Read { path: String, error: std::io::Error },
    #[error("{path}: not UTF-8 text (invalid byte at offset {offset})")]
    NotUtf8 { path: String, offset: usize },
    #[error(transparent)]
    File(#[from] crate::fsio::FsError),
    #[error("cannot draw {path}: {message}")]
    Plot { path: String, message: String },
}

/// The spelling of a track in logs, files and messages.
pub fn track_name(track: Track) -> &'static str {
    match track {
        Track::Left => "left",
        Track::Right => "right",
    }
}

/// Everything `benthic calibrate` can be told, with defaults.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrateConfig {
    pub steady: SteadyConfig,
    pub fit: FitConfig,
    /// Drive-wheel radius r of v_ref = r·ω in the slip ratio (Eq. 21); Table 1: 0.3 m.
    pub wheel_radius_m: f64,
}

impl Default for CalibrateConfig {
    fn default() -> Self {
        Self {
            steady: SteadyConfig::default(),
            fit: FitConfig::default(),
            wheel_radius_m: crate::model::VehicleParams::default().wheel_radius_m,
        }
    }
}

impl CalibrateConfig {
    pub fn validate(&self) -> Result<(), CalibrateError> {
        self.steady.validate()?;
        self.fit.validate()?;
        check(
            "calibrate.wheel_radius_m",
            self.wheel_radius_m,
            1e-3,
            10.0,
            "0.001..=10 m",
        )
    }
}

pub(crate) fn check(
    field: &'static str,
    value: f64,
    lo: f64,
    hi: f64,
    allowed: &'static str,
) -> Result<(), CalibrateError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(CalibrateError::Config {
            field,
            value: value.to_string(),
            allowed,
        })
    }
}

/// One log as text with the name used in messages (usually its path).
#[derive(Debug, Clone, Copy)]
pub struct LogText<'a> {
    pub origin: &'a str,
    pub text: &'a str,
    pub kind: InputKind,
}

/// What the steady-state detection made of one log.
#[derive(Debug, Clone, PartialEq)]
pub struct LogSummary {
    pub origin: String,
    pub kind: InputKind,
    /// Data rows read (both tracks).
    pub rows: usize,
    /// Per track (left, right): samples not in any steady segment (transients, settling).
    pub transient_samples: [usize; 2],
}

/// The calibration of one track.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackCalibration {
    pub track: Track,
    /// The steady points the fit used, in ascending wheel speed.
    pub points: Vec<SteadyPoint>,
    /// Steady segments left out (standstill, reverse), with the reason.
    pub excluded: Vec<(SteadyPoint, Exclusion)>,
    pub fit: TrackFit,
}

/// The result of the pure pipeline.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationRun {
    pub logs: Vec<LogSummary>,
    pub left: TrackCalibration,
    pub right: TrackCalibration,
    pub config: CalibrateConfig,
}

impl CalibrationRun {
    pub fn tracks(&self) -> [&TrackCalibration; 2] {
        [&self.left, &self.right]
    }
}

/// Parses every log, detects steady segments, and fits both tracks.
pub fn calibrate(
    logs: &[LogText<'_>],
    cfg: &CalibrateConfig,
) -> Result<CalibrationRun, CalibrateError> {
    cfg.validate()?;
    if logs.is_empty() {
        return Err(CalibrateError::NoLogs);
    }
    let mut summaries = Vec::with_capacity(logs.len());
    let mut found: [Vec<SteadyPoint>; 2] = [Vec::new(), Vec::new()];
    let mut excluded: [Vec<(SteadyPoint, Exclusion)>; 2] = [Vec::new(), Vec::new()];
    for log in logs {
        let parsed = parse_log(log.text, log.origin, log.kind)?;
        let mut transient = [0, 0];
        let rows = parsed.rows();
        for k in 0..2 {
            let (points, transient_samples) = match &parsed {
                ParsedLog::Samples { left, right, .. } => {
                    let samples = if k == 0 { left } else { right };
                    let d = detect_steady(log.origin, samples, &cfg.steady);
                    (d.points, d.transient_samples)
                }
                ParsedLog::Points { left, right, .. } => {
                    ((if k == 0 { left } else { right }).clone(), 0)
                }
            };
            transient[k] = transient_samples;
            for p in points {
                match steady::exclusion(&p, &cfg.steady) {
                    Some(why) => excluded[k].push((p, why)),
                    None => found[k].push(p),
                }
            }
        }
        summaries.push(LogSummary {
            origin: log.origin.to_string(),
            kind: parsed.kind(),
            rows,
            transient_samples: transient,
        });
    }
    let [mut left_points, mut right_points] = found;
    let [left_excluded, right_excluded] = excluded;
    for pts in [&mut left_points, &mut right_points] {
        pts.sort_by(|a, b| a.wheel_speed_rad_s.total_cmp(&b.wheel_speed_rad_s));
    }
    let left_fit = fit_track(Track::Left, &left_points, &cfg.fit)?;
    let right_fit = fit_track(Track::Right, &right_points, &cfg.fit)?;
    Ok(CalibrationRun {
        logs: summaries,
        left: TrackCalibration {
            track: Track::Left,
            points: left_points,
            excluded: left_excluded,
            fit: left_fit,
        },
        right: TrackCalibration {
            track: Track::Right,
            points: right_points,
            excluded: right_excluded,
            fit: right_fit,
        },
        config: cfg.clone(),
    })
}

/// Provenance written into the calibration file.
#[derive(Debug, Clone, PartialEq)]
pub struct OutputMeta {
    /// Calibration name (1..=64 of A-Z a-z 0-9 . _ -).
    pub name: String,
    /// `YYYY-MM-DD`, passed in (the core reads no clock).
    pub date: String,
    /// e.g. "benthic 0.1.0".
    pub tool_version: String,
    /// The logs the points came from, with their SHA-256.
    pub source_logs: Vec<SourceLog>,
}

/// Builds the calibration (curves in rad/s) and checks that its TOML loads back equal.
pub fn to_calibration(
    run: &CalibrationRun,
    meta: &OutputMeta,
) -> Result<Calibration, CalibrateError> {
    let info = |t: &TrackCalibration| {
        let mut i = FitInfo::from_fit(&t.fit.fit);
        i.method = Some(if run.config.fit.robust {
            FitMethod::Huber
        } else {
            FitMethod::LeastSquares
        });
        i
    };
    let files: Vec<&str> = meta.source_logs.iter().map(|l| l.file.as_str()).collect();
    let selection = |t: &TrackCalibration| match run.config.fit.degree {
        DegreeChoice::Auto => format!(
            "{} degree {} chosen by leave-one-out cross-validation",
            track_name(t.track),
            t.fit.degree
        ),
        DegreeChoice::Fixed(d) => format!("{} degree {d} fixed", track_name(t.track)),
    };
    let s = &run.config.steady;
    let notes = format!(
        "benthic calibrate: {} fit; {}; {}; steady segments: wheel speed within ±{} rad/s for >= {} s after {} s settling",
        if run.config.fit.robust {
            "Huber IRLS"
        } else {
            "least-squares"
        },
        selection(&run.left),
        selection(&run.right),
        s.tolerance_rad_s,
        s.min_duration_s,
        s.settle_s,
    );
    let calibration = Calibration {
        name: meta.name.clone(),
        left: run.left.fit.curve.clone(),
        right: run.right.fit.curve.clone(),
        meta: CalibrationMeta {
            source: format!("chassis test: {}", files.join(", ")),
            date: Some(meta.date.clone()),
            tool_version: Some(meta.tool_version.clone()),
            source_log_sha256: match meta.source_logs.as_slice() {
                [one] => Some(one.sha256.clone()),
                _ => None,
            },
            source_logs: meta.source_logs.clone(),
            notes: Some(notes),
            left_fit: Some(info(&run.left)),
            right_fit: Some(info(&run.right)),
        },
    };
    calibration
        .validate("benthic calibrate output")
        .map_err(|e| CalibrateError::Output(Box::new(e)))?;
    let text = calibration.to_toml_string();
    let back = Calibration::from_toml_str(&text, "benthic calibrate output")
        .map_err(|e| CalibrateError::Output(Box::new(e)))?;
    if back != calibration {
        return Err(CalibrateError::Output(Box::new(CorrectionError::Parse {
            origin: "benthic calibrate output".to_string(),
            message: "the TOML does not read back to the same calibration".to_string(),
        })));
    }
    Ok(calibration)
}

#[cfg(test)]
mod tests;
