//! Reports of simulation runs: the paper-style table, the JSON summary, CSV time series and SVG plots.
//! This is shell code (it writes files); the figures come from the pure `metrics` module.

use crate::fsio::{self, Replace};
use crate::node::runner::RunResult;
use plotters::prelude::*;
use serde_json::{Value, json};
use std::fmt::Write as _;
use std::path::Path;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ReportError {
    #[error("cannot write {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("cannot write CSV {path}: {source}")]
    Csv { path: String, source: csv::Error },
    #[error("cannot draw {path}: {message}")]
    Plot { path: String, message: String },
    #[error(transparent)]
    File(#[from] crate::fsio::FsError),
}

/// One run as the JSON object the checks rely on (plus extra keys).
pub fn run_json(r: &RunResult) -> Value {
    json!({
        "controller": r.controller.as_str(),
        "correction": r.correction,
        "cycles": r.cycles,
        "rms_m": r.tracking.rms_m,
        "max_m": r.tracking.max_m,
        "mean_sq_m2": r.tracking.mean_sq_m2,
        "lat_rms_m": r.tracking.lat_rms_m,
        "lat_max_m": r.tracking.lat_max_m,
        "lon_rms_m": r.tracking.lon_rms_m,
        "compute_total_s": r.timing.total_s,
        "step_median_s": r.timing.median_s,
        "step_p99_s": r.timing.p99_s,
        "step_max_s": r.timing.max_s,
        "ingest_total_s": r.ingest.total_s,
        "ingest_median_s": r.ingest.median_s,
        "iterations_median": r.iterations_median,
        "final_mode": r.final_mode.as_str(),
        "solver_fallbacks": r.counters.solver_fallbacks,
        "rejected_outliers": r.counters.rejected_outlier,
        "min_clearance_m": r.min_clearance_m,
    })
}

/// The whole report as one JSON object.
pub fn report_json(scenario: &str, runs: &[RunResult]) -> Value {
    json!({
        "scenario": scenario,
        "deviation_definitions": {
            "rms_m": "root mean square of |p - p_ref| over cycles 1..N (p: true position, p_ref: reference sample of the same cycle)",
            "max_m": "maximum of |p - p_ref|",
            "mean_sq_m2": "mean of |p - p_ref|^2",
            "lat_rms_m": "RMS of the component of p - p_ref across the reference heading",
            "lon_rms_m": "RMS of the component of p - p_ref along the reference heading",
        },
        "runs": runs.iter().map(run_json).collect::<Vec<_>>(),
    })
}

/// The table in the style of the paper's Table 2.
pub fn table(scenario: &str, runs: &[RunResult]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "scenario {scenario}: deviation = |true position - reference sample|, cycles 1..N; lat = across, lon = along the reference heading"
    );
    let _ = writeln!(
        s,
        "{:<9} {:<5} {:>6} {:>11} {:>10} {:>10} {:>10} {:>8} {:>8} {:>10} {:>9} {:>9} {:>9}",
        "controller",
        "corr",
        "cycles",
        "compute_s",
        "median_us",
        "p99_us",
        "ingest_us",
        "rms_m",
        "max_m",
        "mean_sq_m2",
        "lat_rms_m",
        "lon_rms_m",
        "end_mode"
    );
    for r in runs {
        let _ = writeln!(
            s,
            "{:<10} {:<5} {:>6} {:>11.4} {:>10.1} {:>10.1} {:>10.1} {:>8.3} {:>8.3} {:>10.4} {:>9.3} {:>9.3} {:>9}",
            r.controller.label(),
            if r.correction { "yes" } else { "no" },
            r.cycles,
            r.timing.total_s,
            r.timing.median_s * 1e6,
            r.timing.p99_s * 1e6,
            r.ingest.median_s * 1e6,
            r.tracking.rms_m,
            r.tracking.max_m,
            r.tracking.mean_sq_m2,
            r.tracking.lat_rms_m,
            r.tracking.lon_rms_m,
            r.final_mode.as_str(),
        );
    }
    s
}

fn run_stem(r: &RunResult) -> String {
    format!(
        "{}-{}",
        r.controller.as_str(),
        if r.correction { "corr" } else { "nocorr" }
    )
}

/// Writes `DIR/<run>.csv` per run, `trajectories.svg` and `deviation.svg`.
pub fn write_outputs(
    dir: &Path,
    scenario: &str,
    runs: &[RunResult],
    replace: Replace,
) -> Result<(), ReportError> {
    let mut files = Vec::new();
    for r in runs {
        let path = dir.join(format!("{}.csv", run_stem(r)));
        let bytes = csv_bytes(&path, r)?;
        files.push((path, bytes));
    }
    let summary = dir.join("summary.json");
    let text = serde_json::to_string_pretty(&report_json(scenario, runs)).unwrap_or_default();
    files.push((summary, text.into_bytes()));
    let path = dir.join("trajectories.svg");
    if let Some(svg) = plot_trajectories(&path, scenario, runs)? {
        files.push((path, svg.into_bytes()));
    }
    let path = dir.join("deviation.svg");
    let svg = plot_deviation(&path, scenario, runs)?;
    files.push((path, svg.into_bytes()));
    Ok(fsio::write_all_atomic(&files, replace)?)
}

fn csv_bytes(path: &Path, r: &RunResult) -> Result<Vec<u8>, ReportError> {
    let err = |source| ReportError::Csv {
        path: path.display().to_string(),
        source,
    };
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record([
        "cycle",
        "t_s",
        "x_m",
        "y_m",
        "heading_rad",
        "ref_x_m",
        "ref_y_m",
        "ref_heading_rad",
        "est_x_m",
        "est_y_m",
        "est_heading_rad",
        "dev_m",
        "lon_m",
        "lat_m",
        "u_left_rad_s",
        "u_right_rad_s",
        "setpoint_left_rad_s",
        "setpoint_right_rad_s",
        "wheel_left_rad_s",
        "wheel_right_rad_s",
        "mode",
        "step_time_s",
        "iterations",
        "est_current_east_mps",
        "est_current_north_mps",
        "est_slip_left",
        "est_slip_right",
        "true_current_east_mps",
        "true_current_north_mps",
    ])
    .map_err(err)?;
    for c in &r.records {
        let est = c
            .estimate
            .unwrap_or(crate::model::Pose::new(f64::NAN, f64::NAN, f64::NAN));
        let f = |v: f64| format!("{v:.6}");
        // Empty where the controller estimates no disturbance.
        let opt = |v: Option<f64>| v.map_or_else(String::new, f);
        w.write_record([
            c.cycle.to_string(),
            f(c.t_s),
            f(c.truth.x_m),
            f(c.truth.y_m),
            f(c.truth.heading_rad),
            f(c.reference.x_m),
            f(c.reference.y_m),
            f(c.reference.heading_rad),
            f(est.x_m),
            f(est.y_m),
            f(est.heading_rad),
            f(c.deviation.position_m),
            f(c.deviation.longitudinal_m),
            f(c.deviation.lateral_m),
            f(c.nominal.left_rad_s),
            f(c.nominal.right_rad_s),
            f(c.setpoints.left_rad_s),
            f(c.setpoints.right_rad_s),
            f(c.wheels_true.left_rad_s),
            f(c.wheels_true.right_rad_s),
            c.mode.as_str().to_string(),
            format!("{:.9}", c.step_time_s),
            c.iterations.to_string(),
            opt(c.disturbance.map(|d| d.current_east_mps)),
            opt(c.disturbance.map(|d| d.current_north_mps)),
            opt(c.disturbance.map(|d| d.slip_left)),
            opt(c.disturbance.map(|d| d.slip_right)),
            f(c.current_true_mps[0]),
            f(c.current_true_mps[1]),
        ])
        .map_err(err)?;
    }
    w.into_inner().map_err(|e| ReportError::Io {
        path: path.display().to_string(),
        source: e.into_error(),
    })
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

fn plot_err(path: &Path, e: impl std::fmt::Display) -> ReportError {
    ReportError::Plot {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

fn plot_trajectories(
    path: &Path,
    scenario: &str,
    runs: &[RunResult],
) -> Result<Option<String>, ReportError> {
    let Some(first) = runs.first() else {
        return Ok(None);
    };
    let pts = runs
        .iter()
        .flat_map(|r| r.records.iter().flat_map(|c| [c.truth, c.reference]));
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in pts {
        x0 = x0.min(p.x_m);
        x1 = x1.max(p.x_m);
        y0 = y0.min(p.y_m);
        y1 = y1.max(p.y_m);
    }
    let pad = 0.05 * (x1 - x0).max(y1 - y0).max(1.0);
    let mut svg = String::new();
    let root = SVGBackend::with_string(&mut svg, (1000, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{scenario}: trajectories vs reference"),
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d((x0 - pad)..(x1 + pad), (y0 - pad)..(y1 + pad))
        .map_err(|e| plot_err(path, e))?;
    chart
        .configure_mesh()
        .x_desc("east x (m)")
        .y_desc("north y (m)")
        .draw()
        .map_err(|e| plot_err(path, e))?;
    chart
        .draw_series(LineSeries::new(
            first
                .records
                .iter()
                .map(|c| (c.reference.x_m, c.reference.y_m)),
            BLACK.stroke_width(2),
        ))
        .map_err(|e| plot_err(path, e))?
        .label("reference")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
    for (i, r) in runs.iter().enumerate() {
        let col = COLOURS[i % COLOURS.len()];
        chart
            .draw_series(LineSeries::new(
                r.records.iter().map(|c| (c.truth.x_m, c.truth.y_m)),
                col.stroke_width(1),
            ))
            .map_err(|e| plot_err(path, e))?
            .label(run_stem(r))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| plot_err(path, e))?;
    root.present().map_err(|e| plot_err(path, e))?;
    drop(chart);
    drop(root);
    Ok(Some(svg))
}

fn plot_deviation(path: &Path, scenario: &str, runs: &[RunResult]) -> Result<String, ReportError> {
    let t_max = runs
        .iter()
        .flat_map(|r| r.records.last().map(|c| c.t_s))
        .fold(1.0, f64::max);
    let d_max = runs.iter().map(|r| r.tracking.max_m).fold(0.7, f64::max) * 1.05;
    let mut svg = String::new();
    let root = SVGBackend::with_string(&mut svg, (1000, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{scenario}: position deviation |p - p_ref|"),
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..t_max, 0.0..d_max)
        .map_err(|e| plot_err(path, e))?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("deviation (m)")
        .draw()
        .map_err(|e| plot_err(path, e))?;
    chart
        .draw_series(LineSeries::new([(0.0, 0.6), (t_max, 0.6)], RED.mix(0.5)))
        .map_err(|e| plot_err(path, e))?
        .label("0.6 m requirement")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED));
    for (i, r) in runs.iter().enumerate() {
        let col = COLOURS[i % COLOURS.len()];
        chart
            .draw_series(LineSeries::new(
                r.records.iter().map(|c| (c.t_s, c.deviation.position_m)),
                col,
            ))
            .map_err(|e| plot_err(path, e))?
            .label(run_stem(r))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| plot_err(path, e))?;
    root.present().map_err(|e| plot_err(path, e))?;
    drop(chart);
    drop(root);
    Ok(svg)
}
