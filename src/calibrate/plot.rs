//! The calibration figure (as the paper's Fig. 5): per track, steady points with ±std bars, the fitted curve and the nominal r·ω line, above a residuals panel; rendered to an SVG string.

use plotters::prelude::*;

use super::fit::eval;
use super::{CalibrationRun, TrackCalibration, track_name};

const WIDTH: u32 = 1200;
const HEIGHT: u32 = 800;
const CURVE_SAMPLES: usize = 200;

const POINT: RGBColor = RGBColor(31, 119, 180);
const FIT: RGBColor = RGBColor(214, 39, 40);
const NOMINAL: RGBColor = RGBColor(110, 110, 110);

/// Renders the figure; the error is plotters' message.
pub fn render_svg(run: &CalibrationRun) -> Result<String, String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, HEIGHT)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let columns = root.split_evenly((1, 2));
        for (area, t) in columns.iter().zip(run.tracks()) {
            let (top, bottom) = area.split_vertically(HEIGHT * 64 / 100);
            draw_fit(&top, t, run.config.wheel_radius_m)?;
            draw_residuals(&bottom, t)?;
        }
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(svg)
}

/// x extent with a margin: the calibrated range plus 5 % each side, and 0 when close.
fn x_extent(t: &TrackCalibration) -> (f64, f64) {
    let [lo, hi] = t.fit.range_rad_s;
    let pad = 0.05 * (hi - lo).max(1e-3);
    let x0 = if lo < 0.3 * hi { 0.0 } else { lo - pad };
    (x0, hi + pad)
}

/// Vertical error bar with caps of `cap` (x units).
fn bar(x: f64, y0: f64, y1: f64, cap: f64, style: ShapeStyle) -> [PathElement<(f64, f64)>; 3] {
    [
        PathElement::new(vec![(x, y0), (x, y1)], style),
        PathElement::new(vec![(x - cap, y0), (x + cap, y0)], style),
        PathElement::new(vec![(x - cap, y1), (x + cap, y1)], style),
    ]
}

fn draw_fit<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    t: &TrackCalibration,
    r: f64,
) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let c = &t.fit.fit.coefficients;
    let (x0, x1) = x_extent(t);
    let curve: Vec<(f64, f64)> = (0..=CURVE_SAMPLES)
        .map(|k| {
            let w = t.fit.range_rad_s[0]
                + (t.fit.range_rad_s[1] - t.fit.range_rad_s[0]) * k as f64 / CURVE_SAMPLES as f64;
            (w, eval(c, w))
        })
        .collect();
    let y_hi = t
        .points
        .iter()
        .map(|p| p.track_speed_mps + p.track_speed_std_mps.unwrap_or(0.0))
        .chain(curve.iter().map(|p| p.1))
        .chain([r * x1])
        .fold(0.1, f64::max)
        * 1.05;
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!(
                "{} track: v_real = f(w), degree {} ({} points)",
                track_name(t.track),
                t.fit.degree,
                t.points.len()
            ),
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(35)
        .y_label_area_size(55)
        .build_cartesian_2d(x0..x1, 0.0..y_hi)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("drive-wheel speed w (rad/s)")
        .y_desc("track speed (m/s)")
        .draw()
        .map_err(e)?;
    chart
        .draw_series(LineSeries::new(
            [(x0, r * x0), (x1, r * x1)],
            NOMINAL.stroke_width(1),
        ))
        .map_err(e)?
        .label(format!("nominal r*w (r = {r} m)"))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], NOMINAL));
    chart
        .draw_series(LineSeries::new(curve, FIT.stroke_width(2)))
        .map_err(e)?
        .label("fit f(w)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], FIT));
    let cap = 0.01 * (x1 - x0);
    for p in &t.points {
        let sd = p.track_speed_std_mps.unwrap_or(0.0);
        chart
            .draw_series(bar(
                p.wheel_speed_rad_s,
                p.track_speed_mps - sd,
                p.track_speed_mps + sd,
                cap,
                POINT.stroke_width(1),
            ))
            .map_err(e)?;
    }
    chart
        .draw_series(
            t.points
                .iter()
                .map(|p| Circle::new((p.wheel_speed_rad_s, p.track_speed_mps), 4, POINT.filled())),
        )
        .map_err(e)?
        .label("steady points (mean, +-std)")
        .legend(|(x, y)| Circle::new((x + 10, y), 4, POINT.filled()));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(e)
}

fn draw_residuals<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    t: &TrackCalibration,
) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let c = &t.fit.fit.coefficients;
    let (x0, x1) = x_extent(t);
    // Residuals and spreads in mm/s.
    let res: Vec<(f64, f64, f64, f64)> = t
        .points
        .iter()
        .zip(&t.fit.weights)
        .map(|(p, &w)| {
            (
                p.wheel_speed_rad_s,
                1e3 * (p.track_speed_mps - eval(c, p.wheel_speed_rad_s)),
                1e3 * p.track_speed_std_mps.unwrap_or(0.0),
                w,
            )
        })
        .collect();
    let y_max = res
        .iter()
        .map(|&(_, r, sd, _)| r.abs() + sd)
        .fold(0.1, f64::max)
        * 1.1;
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!(
                "residuals (rms {:.2} mm/s, max {:.2} mm/s)",
                1e3 * t.fit.fit.rms_residual_mps,
                1e3 * t.fit.fit.max_residual_mps
            ),
            ("sans-serif", 16),
        )
        .margin(12)
        .x_label_area_size(35)
        .y_label_area_size(55)
        .build_cartesian_2d(x0..x1, -y_max..y_max)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("drive-wheel speed w (rad/s)")
        .y_desc("v - f(w) (mm/s)")
        .draw()
        .map_err(e)?;
    chart
        .draw_series(LineSeries::new([(x0, 0.0), (x1, 0.0)], FIT.stroke_width(1)))
        .map_err(e)?;
    let cap = 0.01 * (x1 - x0);
    for &(w, r, sd, _) in &res {
        chart
            .draw_series(bar(w, r - sd, r + sd, cap, POINT.stroke_width(1)))
            .map_err(e)?;
    }
    // Down-weighted points (robust fit) are hollow.
    chart
        .draw_series(res.iter().map(|&(w, r, _, weight)| {
            let style = if weight < 1.0 {
                POINT.stroke_width(2)
            } else {
                POINT.filled()
            };
            Circle::new((w, r), 4, style)
        }))
        .map_err(e)?;
    Ok(())
}
