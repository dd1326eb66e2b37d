//! Per-track fit of the steady points: degree by leave-one-out cross-validation, optional Huber IRLS, and the monotonicity check of the result.
//!
//! The least squares itself is [`fit_polynomial`] (scaled inputs, SVD); this file decides which
//! degree and which weights. Cross-validation: every point is predicted by the fit to the
//! others; a degree's score is the mean squared prediction error (with `robust`, the worst
//! ⌈m/10⌉ errors are dropped first, so one blunder cannot pick the degree), with its standard
//! error. The lowest degree whose strictly increasing fit scores within `se_factor` standard
//! errors of the best increasing one wins (the one-standard-error rule: with m = 8 points an
//! extra term must earn its place). If a fit that turns is significantly better than every
//! increasing one, the data themselves turn over and the calibration is rejected.

use std::str::FromStr;

use serde::Deserialize;

use super::steady::SteadyPoint;
use super::{CalibrateError, check, track_name};
use crate::correction::{
    CorrectionError, CurveBranch, InputUnit, MAX_FIT_DEGREE, PolyFit, TrackCurve, Turn,
    fit_polynomial,
};
use crate::inputs::Track;

/// `--degree N|auto`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(try_from = "String")]
pub enum DegreeChoice {
    /// Chosen by leave-one-out cross-validation, 1..=min(max_degree, points − 2).
    #[default]
    Auto,
    Fixed(usize),
}

impl FromStr for DegreeChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let s = s.trim();
        if s.eq_ignore_ascii_case("auto") {
            return Ok(DegreeChoice::Auto);
        }
        match s.parse::<usize>() {
            Ok(d) if (1..=MAX_FIT_DEGREE).contains(&d) => Ok(DegreeChoice::Fixed(d)),
            _ => Err(format!(
                "degree = {s:?} is invalid; expected auto or 1..={MAX_FIT_DEGREE}"
            )),
        }
    }
}

impl TryFrom<String> for DegreeChoice {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}

/// Fit settings.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FitConfig {
    pub degree: DegreeChoice,
    /// Highest degree `auto` considers. 5 is one above the paper's quartic; with 8 points a
    /// degree-5 leave-one-out fit has a single residual degree of freedom.
    pub max_degree: usize,
    /// Huber IRLS instead of plain least squares.
    pub robust: bool,
    /// Huber threshold in robust standard deviations; 1.345 gives 95 % efficiency on Gaussian
    /// noise.
    pub huber_k: f64,
    /// Lower bound of the robust residual scale: points fitted better than this are never
    /// down-weighted (0.1 mm/s, far below any track-speed sensor's resolution).
    pub scale_floor_mps: f64,
    pub max_iterations: usize,
    /// A lower degree is preferred while its CV score is within this many standard errors of
    /// the best (1 = the one-standard-error rule; 0 = plain minimum).
    pub se_factor: f64,
}

impl Default for FitConfig {
    fn default() -> Self {
        Self {
            degree: DegreeChoice::Auto,
            max_degree: 5,
            robust: false,
            huber_k: 1.345,
            scale_floor_mps: 1e-4,
            max_iterations: 100,
            se_factor: 1.0,
        }
    }
}

impl FitConfig {
    pub fn validate(&self) -> Result<(), CalibrateError> {
        if let DegreeChoice::Fixed(d) = self.degree
            && !(1..=MAX_FIT_DEGREE).contains(&d)
        {
            return Err(CalibrateError::Config {
                field: "fit.degree",
                value: d.to_string(),
                allowed: "auto or 1..=12",
            });
        }
        if !(1..=MAX_FIT_DEGREE).contains(&self.max_degree) {
            return Err(CalibrateError::Config {
                field: "fit.max_degree",
                value: self.max_degree.to_string(),
                allowed: "1..=12",
            });
        }
        if !(1..=10_000).contains(&self.max_iterations) {
            return Err(CalibrateError::Config {
                field: "fit.max_iterations",
                value: self.max_iterations.to_string(),
                allowed: "1..=10000",
            });
        }
        check("fit.huber_k", self.huber_k, 0.1, 10.0, "0.1..=10")?;
        check(
            "fit.scale_floor_mps",
            self.scale_floor_mps,
            1e-12,
            1.0,
            "1e-12..=1 m/s",
        )?;
        check("fit.se_factor", self.se_factor, 0.0, 10.0, "0..=10")
    }
}

/// Cross-validation result of one candidate degree.
#[derive(Debug, Clone, PartialEq)]
pub struct CvScore {
    pub degree: usize,
    /// Mean squared leave-one-out prediction error (trimmed with `robust`), m²/s²; ∞ when a
    /// leave-one-out fit was singular.
    pub mse_m2_s2: f64,
    /// Its standard error, m²/s².
    pub mse_se_m2_s2: f64,
    /// Where the full fit stops increasing, if it does (such a degree is not eligible).
    pub turn: Option<Turn>,
}

impl CvScore {
    /// √MSE: the typical prediction error, m/s.
    pub fn rms_mps(&self) -> f64 {
        self.mse_m2_s2.sqrt()
    }
}

/// The fit of one track.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackFit {
    pub degree: usize,
    /// Coefficients ascending in rad/s, residuals and statistics over the points.
    pub fit: PolyFit,
    /// Calibrated range [lo, hi] rad/s: the lowest and highest point.
    pub range_rad_s: [f64; 2],
    /// The validated run-time curve.
    pub curve: TrackCurve,
    /// Final weight of every point (all 1 without `robust`; < 1 marks a down-weighted point).
    pub weights: Vec<f64>,
    /// IRLS iterations (0 without `robust`).
    pub iterations: usize,
    /// Candidate scores (empty for a fixed degree).
    pub cv: Vec<CvScore>,
}

/// Huber M-estimate by IRLS: weights min(1, k·s/|r|) with the robust scale s = 1.4826·median|r|
/// (at least `scale_floor_mps`), refitted until no weight moves by more than 1e-9.
/// Returns the fit, the final weights and the iterations used.
pub fn huber_fit(
    wheel_rad_s: &[f64],
    speed_mps: &[f64],
    degree: usize,
    cfg: &FitConfig,
) -> Result<(PolyFit, Vec<f64>, usize), CorrectionError> {
    let unit = InputUnit::RadPerS;
    let mut fit = fit_polynomial(wheel_rad_s, speed_mps, degree, unit, None)?;
    let mut weights = vec![1.0; wheel_rad_s.len()];
    for iteration in 1..=cfg.max_iterations {
        let scale = (1.4826 * median_abs(&fit.residuals_mps)).max(cfg.scale_floor_mps);
        let cut = cfg.huber_k * scale;
        let next: Vec<f64> = fit
            .residuals_mps
            .iter()
            .map(|r| if r.abs() <= cut { 1.0 } else { cut / r.abs() })
            .collect();
        let change = next
            .iter()
            .zip(&weights)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        weights = next;
        fit = fit_polynomial(wheel_rad_s, speed_mps, degree, unit, Some(&weights))?;
        if change < 1e-9 {
            return Ok((fit, weights, iteration));
        }
    }
    Ok((fit, weights, cfg.max_iterations))
}

fn median_abs(values: &[f64]) -> f64 {
    let mut a: Vec<f64> = values.iter().map(|v| v.abs()).collect();
    a.sort_by(f64::total_cmp);
    match a.len() {
        0 => 0.0,
        n if n % 2 == 1 => a[n / 2],
        n => 0.5 * (a[n / 2 - 1] + a[n / 2]),
    }
}

/// Horner evaluation of ascending coefficients.
pub(crate) fn eval(c: &[f64], x: f64) -> f64 {
    c.iter().rev().fold(0.0, |acc, &ck| acc * x + ck)
}

/// Plain or robust fit, per the config.
fn fit_once(
    x: &[f64],
    y: &[f64],
    degree: usize,
    cfg: &FitConfig,
) -> Result<(PolyFit, Vec<f64>, usize), CorrectionError> {
    if cfg.robust {
        huber_fit(x, y, degree, cfg)
    } else {
        let fit = fit_polynomial(x, y, degree, InputUnit::RadPerS, None)?;
        Ok((fit, vec![1.0; x.len()], 0))
    }
}

/// Leave-one-out (MSE, standard error of the MSE) of one degree; ∞ if a reduced fit fails.
fn loo_score(x: &[f64], y: &[f64], degree: usize, cfg: &FitConfig) -> (f64, f64) {
    let mut sq = Vec::with_capacity(x.len());
    for i in 0..x.len() {
        let xs: Vec<f64> = (0..x.len()).filter(|&j| j != i).map(|j| x[j]).collect();
        let ys: Vec<f64> = (0..x.len()).filter(|&j| j != i).map(|j| y[j]).collect();
        match fit_once(&xs, &ys, degree, cfg) {
            Ok((f, _, _)) => sq.push((y[i] - eval(&f.coefficients, x[i])).powi(2)),
            Err(_) => return (f64::INFINITY, f64::INFINITY),
        }
    }
    if cfg.robust {
        sq.sort_by(f64::total_cmp);
        let drop = sq.len().div_ceil(10).min(sq.len().saturating_sub(2));
        sq.truncate(sq.len() - drop);
    }
    let n = sq.len() as f64;
    let mean = sq.iter().sum::<f64>() / n;
    let var = sq.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, (var / n).sqrt())
}

/// The degree to fit: see the module documentation.
fn choose_degree(cv: &[CvScore], se_factor: f64) -> usize {
    let finite = |c: &&CvScore| c.mse_m2_s2.is_finite();
    let by_mse = |a: &&CvScore, b: &&CvScore| a.mse_m2_s2.total_cmp(&b.mse_m2_s2);
    let best_all = cv.iter().filter(finite).min_by(by_mse);
    let best_increasing = cv
        .iter()
        .filter(finite)
        .filter(|c| c.turn.is_none())
        .min_by(by_mse);
    match (best_all, best_increasing) {
        (Some(a), Some(b)) => {
            let threshold = |c: &CvScore| c.mse_m2_s2 + se_factor * c.mse_se_m2_s2;
            if a.turn.is_some() && b.mse_m2_s2 > threshold(a) {
                // The data turn over: fit the best degree and let validation say where.
                return a.degree;
            }
            let limit = threshold(b);
            cv.iter()
                .find(|c| c.turn.is_none() && c.mse_m2_s2 <= limit)
                .map_or(b.degree, |c| c.degree)
        }
        (Some(a), None) => a.degree,
        (None, _) => cv.first().map_or(1, |c| c.degree),
    }
}

/// Origins of the points, for messages ("a.csv, b.csv").
fn origins(points: &[SteadyPoint]) -> String {
    let mut o: Vec<&str> = Vec::new();
    for p in points {
        if !o.contains(&p.origin.as_str()) {
            o.push(&p.origin);
        }
    }
    if o.is_empty() {
        "<no points>".to_string()
    } else {
        o.join(", ")
    }
}

fn too_few(track: Track, points: &[SteadyPoint], needed: usize, what: String) -> CalibrateError {
    let listed = if points.is_empty() {
        "none found".to_string()
    } else {
        points
            .iter()
            .map(|p| format!("{:.3} rad/s at {}", p.wheel_speed_rad_s, p.location()))
            .collect::<Vec<_>>()
            .join("; ")
    };
    CalibrateError::TooFewPoints {
        track: track_name(track),
        found: points.len(),
        needed,
        what,
        points: listed,
    }
}

/// Fits one track's steady points (ascending wheel speed, all ω > 0).
pub fn fit_track(
    track: Track,
    points: &[SteadyPoint],
    cfg: &FitConfig,
) -> Result<TrackFit, CalibrateError> {
    let x: Vec<f64> = points.iter().map(|p| p.wheel_speed_rad_s).collect();
    let y: Vec<f64> = points.iter().map(|p| p.track_speed_mps).collect();
    let m = points.len();
    let name = track_name(track);
    let fit_err = |degree: usize| {
        move |error: CorrectionError| CalibrateError::Fit {
            track: name,
            degree,
            error: Box::new(error),
        }
    };
    let lo = x.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = x.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let range = [lo, hi];
    let origin = origins(points);
    let curve_of = |coefficients: &[f64], degree: usize| {
        CurveBranch::new(
            coefficients.to_vec(),
            range,
            InputUnit::RadPerS,
            &origin,
            &format!("{name} fit of degree {degree}"),
        )
    };
    let (degree, cv) = match cfg.degree {
        DegreeChoice::Fixed(d) => {
            if m < d + 1 {
                return Err(too_few(track, points, d + 1, format!("degree {d}")));
            }
            (d, Vec::new())
        }
        DegreeChoice::Auto => {
            if m < 3 {
                return Err(too_few(
                    track,
                    points,
                    3,
                    "choosing the degree by cross-validation".to_string(),
                ));
            }
            let top = cfg.max_degree.min(m - 2);
            let mut cv = Vec::with_capacity(top);
            for d in 1..=top {
                let turn = match fit_once(&x, &y, d, cfg) {
                    Ok((f, _, _)) => match curve_of(&f.coefficients, d) {
                        Err(CorrectionError::NotMonotone { turn, .. }) => Some(turn),
                        _ => None,
                    },
                    Err(_) => continue,
                };
                let (mse, se) = loo_score(&x, &y, d, cfg);
                cv.push(CvScore {
                    degree: d,
                    mse_m2_s2: mse,
                    mse_se_m2_s2: se,
                    turn,
                });
            }
            (choose_degree(&cv, cfg.se_factor), cv)
        }
    };
    let (fit, weights, iterations) = fit_once(&x, &y, degree, cfg).map_err(fit_err(degree))?;
    let branch = curve_of(&fit.coefficients, degree).map_err(|error| {
        tracing::warn!(track = name, degree, %error, "calibration fit rejected");
        CalibrateError::Curve {
            track: name,
            error: Box::new(error),
        }
    })?;
    Ok(TrackFit {
        degree,
        range_rad_s: range,
        curve: TrackCurve::from_branches(InputUnit::RadPerS, branch, None),
        fit,
        weights,
        iterations,
        cv,
    })
}

#[cfg(test)]
#[path = "fit_tests.rs"]
mod tests;
