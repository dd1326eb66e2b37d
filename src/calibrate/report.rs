//! Reports of a calibration run: the human-readable text (segments, degree selection, coefficients, residuals, slip curve) and the JSON object.

use std::fmt::Write as _;

use serde_json::{Value, json};

use super::fit::{DegreeChoice, eval};
use super::steady::SteadyPoint;
use super::{CalibrationRun, TrackCalibration, track_name};
use crate::correction::slip_ratio;

/// Wheel speeds of the tabulated slip curve: evenly over the calibrated range.
const SLIP_GRID: usize = 9;

/// Eq. (21) along the fitted curve: (ω, f(ω), r·ω, i) on [`SLIP_GRID`] speeds over the range.
pub fn slip_curve(t: &TrackCalibration, wheel_radius_m: f64) -> Vec<(f64, f64, f64, Option<f64>)> {
    let [lo, hi] = t.fit.range_rad_s;
    (0..SLIP_GRID)
        .map(|k| {
            let w = lo + (hi - lo) * k as f64 / (SLIP_GRID - 1) as f64;
            let v = eval(&t.fit.fit.coefficients, w);
            (w, v, wheel_radius_m * w, slip_ratio(v, w, wheel_radius_m))
        })
        .collect()
}

fn opt(x: Option<f64>) -> Value {
    match x {
        Some(v) if v.is_finite() => json!(v),
        _ => Value::Null,
    }
}

fn point_json(p: &SteadyPoint, fitted: Option<(f64, f64)>, r: f64) -> Value {
    let mut v = json!({
        "origin": p.origin,
        "first_line": p.first_line,
        "last_line": p.last_line,
        "start_s": opt(p.start_s),
        "end_s": opt(p.end_s),
        "samples": p.samples,
        "wheel_speed_rad_s": p.wheel_speed_rad_s,
        "wheel_speed_std_rad_s": opt(p.wheel_speed_std_rad_s),
        "track_speed_mps": p.track_speed_mps,
        "track_speed_std_mps": opt(p.track_speed_std_mps),
        "slip": opt(slip_ratio(p.track_speed_mps, p.wheel_speed_rad_s, r)),
    });
    if let (Some((f, w)), Some(obj)) = (fitted, v.as_object_mut()) {
        obj.insert("fitted_mps".to_string(), json!(f));
        obj.insert("residual_mps".to_string(), json!(p.track_speed_mps - f));
        obj.insert("weight".to_string(), json!(w));
    }
    v
}

fn track_json(t: &TrackCalibration, run: &CalibrationRun) -> Value {
    let r = run.config.wheel_radius_m;
    let f = &t.fit;
    let (v_lo, v_hi) = f.curve.calibrated_speed_range_mps();
    let c = &f.fit.coefficients;
    json!({
        "coefficients": c,
        "input_unit": "rad/s",
        "range": f.range_rad_s,
        "speed_range_mps": [v_lo, v_hi],
        "rms_residual_mps": f.fit.rms_residual_mps,
        "max_residual_mps": f.fit.max_residual_mps,
        "r_squared": opt(f.fit.r_squared),
        "degree": f.degree,
        "points": t.points.len(),
        "method": if run.config.fit.robust { "huber" } else { "least_squares" },
        "irls_iterations": f.iterations,
        "degree_selection": match run.config.fit.degree {
            DegreeChoice::Auto => "loocv",
            DegreeChoice::Fixed(_) => "fixed",
        },
        "cv": f.cv.iter().map(|s| json!({
            "degree": s.degree,
            "loo_rms_mps": opt(Some(s.rms_mps())),
            "loo_mse_m2_s2": opt(Some(s.mse_m2_s2)),
            "loo_mse_se_m2_s2": opt(Some(s.mse_se_m2_s2)),
            "monotone": s.turn.is_none(),
            "turn_rad_s": opt(s.turn.map(|t| t.at)),
        })).collect::<Vec<_>>(),
        "steady_points": t.points.iter().zip(&f.weights)
            .map(|(p, &w)| point_json(p, Some((eval(c, p.wheel_speed_rad_s), w)), r))
            .collect::<Vec<_>>(),
        "excluded": t.excluded.iter().map(|(p, why)| {
            let mut v = point_json(p, None, r);
            if let Some(o) = v.as_object_mut() {
                o.insert("reason".to_string(), json!(why.as_str()));
            }
            v
        }).collect::<Vec<_>>(),
        "slip_curve": slip_curve(t, r).iter().map(|&(w, v, v_ref, i)| json!({
            "wheel_speed_rad_s": w,
            "track_speed_mps": v,
            "nominal_mps": v_ref,
            "slip": opt(i),
        })).collect::<Vec<_>>(),
    })
}

/// The JSON report: `{"tracks": {"left": {...}, "right": {...}}, "logs": [...], ...}`.
pub fn report_json(run: &CalibrationRun) -> Value {
    json!({
        "tracks": {
            "left": track_json(&run.left, run),
            "right": track_json(&run.right, run),
        },
        "logs": run.logs.iter().map(|l| json!({
            "origin": l.origin,
            "kind": l.kind.as_str(),
            "rows": l.rows,
            "transient_samples": {"left": l.transient_samples[0], "right": l.transient_samples[1]},
        })).collect::<Vec<_>>(),
        "wheel_radius_m": run.config.wheel_radius_m,
        "slip_definition": "i = (v_real - v_ref) / v_real with v_ref = r * omega (Eq. 21)",
    })
}

fn std_str(s: Option<f64>, scale: f64, digits: usize) -> String {
    s.map_or_else(|| "-".to_string(), |v| format!("{:.digits$}", v * scale))
}

/// The text report.
pub fn report_text(run: &CalibrationRun) -> String {
    let mut s = String::new();
    let cfg = &run.config;
    let _ = writeln!(
        s,
        "benthic calibrate: {} log(s); {} fit, degree {}; wheel radius r = {} m; steady = wheel speed within ±{} rad/s for >= {} s after {} s settling",
        run.logs.len(),
        if cfg.fit.robust {
            "Huber IRLS"
        } else {
            "least-squares"
        },
        match cfg.fit.degree {
            DegreeChoice::Auto => format!("auto (leave-one-out CV, max {})", cfg.fit.max_degree),
            DegreeChoice::Fixed(d) => d.to_string(),
        },
        cfg.wheel_radius_m,
        cfg.steady.tolerance_rad_s,
        cfg.steady.min_duration_s,
        cfg.steady.settle_s,
    );
    for l in &run.logs {
        let _ = writeln!(
            s,
            "  {} ({}): {} rows; transient/settling samples left {}, right {}",
            l.origin,
            l.kind.as_str(),
            l.rows,
            l.transient_samples[0],
            l.transient_samples[1]
        );
    }
    for t in run.tracks() {
        track_text(&mut s, t, run);
    }
    s
}

fn track_text(s: &mut String, t: &TrackCalibration, run: &CalibrationRun) {
    let r = run.config.wheel_radius_m;
    let f = &t.fit;
    let c = &f.fit.coefficients;
    let _ = writeln!(
        s,
        "\n{} track: {} steady point(s), {} excluded",
        track_name(t.track),
        t.points.len(),
        t.excluded.len()
    );
    let wide = t
        .points
        .iter()
        .map(|p| p.location().chars().count())
        .max()
        .unwrap_or(0)
        .max(6);
    let _ = writeln!(
        s,
        "  {:>2}  {:<wide$} {:>15} {:>5}  {:>8} {:>7}  {:>8} {:>7}  {:>8} {:>8} {:>6} {:>7}",
        "#",
        "source",
        "time_s",
        "n",
        "w_rad_s",
        "sd",
        "v_mps",
        "sd_mm/s",
        "fit_mps",
        "res_mm/s",
        "weight",
        "slip_i"
    );
    for (k, (p, &w)) in t.points.iter().zip(&f.weights).enumerate() {
        let fitted = eval(c, p.wheel_speed_rad_s);
        let span = match (p.start_s, p.end_s) {
            (Some(a), Some(b)) => format!("{a:.1}-{b:.1}"),
            _ => "-".to_string(),
        };
        let slip = slip_ratio(p.track_speed_mps, p.wheel_speed_rad_s, r)
            .map_or_else(|| "-".to_string(), |i| format!("{i:.4}"));
        let _ = writeln!(
            s,
            "  {:>2}  {:<wide$} {:>15} {:>5}  {:>8.4} {:>7} {:>9.5} {:>7}  {:>8.5} {:>8.3} {:>6.3} {:>7}",
            k + 1,
            p.location(),
            span,
            p.samples,
            p.wheel_speed_rad_s,
            std_str(p.wheel_speed_std_rad_s, 1.0, 4),
            p.track_speed_mps,
            std_str(p.track_speed_std_mps, 1e3, 2),
            fitted,
            (p.track_speed_mps - fitted) * 1e3,
            w,
            slip
        );
    }
    for (p, why) in &t.excluded {
        let _ = writeln!(
            s,
            "  excluded: {:.4} rad/s at {} ({})",
            p.wheel_speed_rad_s,
            p.location(),
            why.as_str()
        );
    }
    if !f.cv.is_empty() {
        let metric = if run.config.fit.robust {
            "RMS of the best 90 %"
        } else {
            "RMS"
        };
        let scores: Vec<String> =
            f.cv.iter()
                .map(|cv| {
                    let mark = if cv.degree == f.degree { "*" } else { "" };
                    match cv.turn {
                        Some(turn) => format!(
                            "{}: {:.3}{mark} (not monotone: turns at {:.3} rad/s)",
                            cv.degree,
                            cv.rms_mps() * 1e3,
                            turn.at
                        ),
                        None => format!("{}: {:.3}{mark}", cv.degree, cv.rms_mps() * 1e3),
                    }
                })
                .collect();
        let _ = writeln!(
            s,
            "  degree by leave-one-out CV ({metric} of the prediction errors, mm/s; * = chosen, lowest within {} SE of the best): {}",
            run.config.fit.se_factor,
            scores.join(", ")
        );
    }
    let _ = writeln!(
        s,
        "  f(w) = sum c_k w^k [m/s], w in rad/s, degree {}:",
        f.degree
    );
    let coef: Vec<String> = c.iter().map(|x| format!("{x:.9e}")).collect();
    let _ = writeln!(s, "    coefficients = [{}]", coef.join(", "));
    let (v_lo, v_hi) = f.curve.calibrated_speed_range_mps();
    let [lo, hi] = f.range_rad_s;
    let _ = writeln!(
        s,
        "  calibrated range [{lo:.4}, {hi:.4}] rad/s -> [{v_lo:.4}, {v_hi:.4}] m/s"
    );
    let r2 = f
        .fit
        .r_squared
        .map_or_else(|| "-".to_string(), |x| format!("{x:.8}"));
    let _ = writeln!(
        s,
        "  residuals: rms {:.3} mm/s, max {:.3} mm/s, R^2 {r2}{}",
        f.fit.rms_residual_mps * 1e3,
        f.fit.max_residual_mps * 1e3,
        if run.config.fit.robust {
            format!(
                "; IRLS {} iteration(s), {} point(s) down-weighted",
                f.iterations,
                f.weights.iter().filter(|&&w| w < 1.0).count()
            )
        } else {
            String::new()
        }
    );
    let slip: Vec<String> = slip_curve(t, r)
        .iter()
        .map(|&(w, _, _, i)| match i {
            Some(i) => format!("{w:.2}: {:+.2}%", 100.0 * i),
            None => format!("{w:.2}: -"),
        })
        .collect();
    let _ = writeln!(
        s,
        "  slip i(w) = (f(w) - r w)/f(w) (Eq. 21), w rad/s: {}",
        slip.join(", ")
    );
}
