//! Reads criterion's results (`<criterion dir>/**/new/{benchmark,estimates}.json`) for the
//! `controller_step/(Np,Nc)` and `mpc_step/(Np,Nc)` groups, prints the table of medians of
//! docs/performance.md (markdown) with the log–log slope of cost against horizon, and draws
//! docs/performance.svg. Run by `scripts/perf-plot.sh`:
//!
//! `cargo run --release --example perf_plot -- [--criterion DIR] [--out docs/performance.svg]`

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use plotters::prelude::*;

/// (group prefix, function id, legend) of the plotted series, in legend order.
const SERIES: &[(&str, &str, &str)] = &[
    ("controller_step", "mpc_dense", "MPC, dense fast path"),
    ("controller_step", "mpc_clarabel", "MPC, Clarabel"),
    ("controller_step", "mpc_kf", "MPC+KF"),
    ("controller_step", "mpc_akf", "MPC+AKF"),
    (
        "controller_step",
        "nmpc_single",
        "NMPC (SQP), single shooting",
    ),
    (
        "controller_step",
        "nmpc_multiple",
        "NMPC (SQP), multiple shooting",
    ),
    ("controller_step", "rti_single", "NMPC-RTI, single shooting"),
    (
        "controller_step",
        "rti_multiple",
        "NMPC-RTI, multiple shooting",
    ),
    ("mpc_step", "dense_cold", "MPC dense, cold start (mpc_step)"),
    (
        "mpc_step",
        "sparse_lean3",
        "MPC Clarabel sparse form (mpc_step)",
    ),
];

const COLOURS: [RGBColor; 10] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(120, 60, 20),
    RGBColor(100, 100, 100),
    RGBColor(0, 60, 120),
    RGBColor(160, 30, 30),
];

/// Median step time in µs per (group prefix, function) and horizon (Np, Nc).
type Medians = BTreeMap<(String, String), BTreeMap<(usize, usize), f64>>;

fn parse_group(group: &str) -> Option<(String, (usize, usize))> {
    let (prefix, h) = group.split_once('/')?;
    let h = h.strip_prefix('(')?.strip_suffix(')')?;
    let (np, nc) = h.split_once(',')?;
    Some((
        prefix.to_string(),
        (np.trim().parse().ok()?, nc.trim().parse().ok()?),
    ))
}

fn collect(dir: &Path, out: &mut Medians) -> Result<()> {
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let path = entry?.path();
        if !path.is_dir() {
            continue;
        }
        let bench = path.join("new").join("benchmark.json");
        if bench.is_file() {
            let b: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&bench)?)?;
            let e: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(
                path.join("new").join("estimates.json"),
            )?)?;
            let (Some(group), Some(func), Some(ns)) = (
                b["group_id"].as_str(),
                b["function_id"].as_str(),
                e["median"]["point_estimate"].as_f64(),
            ) else {
                continue;
            };
            if let Some((prefix, h)) = parse_group(group) {
                out.entry((prefix, func.to_string()))
                    .or_default()
                    .insert(h, ns / 1e3);
            }
        } else {
            collect(&path, out)?;
        }
    }
    Ok(())
}

/// Least-squares slope of log(time) against log(Np) over the horizons from Np = 20 up
/// (T = 0.1 s there; (10,5) runs at T = 1 s).
fn slope(points: &BTreeMap<(usize, usize), f64>) -> Option<f64> {
    let pts: Vec<(f64, f64)> = points
        .iter()
        .filter(|((np, _), _)| *np >= 20)
        .map(|((np, _), t)| ((*np as f64).ln(), t.ln()))
        .collect();
    if pts.len() < 2 {
        return None;
    }
    let n = pts.len() as f64;
    let (mx, my) = (
        pts.iter().map(|p| p.0).sum::<f64>() / n,
        pts.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    Some(sxy / sxx)
}

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("target"));
    let mut dir = target.join("criterion");
    let mut svg = PathBuf::from("docs/performance.svg");
    while let Some(a) = args.next() {
        match a.as_str() {
            "--criterion" => dir = args.next().context("--criterion DIR")?.into(),
            "--out" => svg = args.next().context("--out FILE")?.into(),
            other => {
                bail!("unknown argument {other:?}; usage: perf_plot [--criterion DIR] [--out FILE]")
            }
        }
    }
    let mut med = Medians::new();
    collect(&dir, &mut med)?;
    let horizons: Vec<(usize, usize)> = {
        let mut h: Vec<_> = med.values().flat_map(|m| m.keys().copied()).collect();
        h.sort_unstable();
        h.dedup();
        h
    };
    if horizons.is_empty() {
        bail!(
            "no controller_step/mpc_step results under {}; run the benches first",
            dir.display()
        );
    }

    // markdown table: one row per series, one column per horizon, µs
    print!("| controller |");
    for (np, nc) in &horizons {
        print!(" ({np},{nc}) |");
    }
    println!(" slope |");
    print!("|---|");
    for _ in &horizons {
        print!("---:|");
    }
    println!("---:|");
    for (prefix, func, label) in SERIES {
        let Some(m) = med.get(&(prefix.to_string(), func.to_string())) else {
            continue;
        };
        print!("| {label} |");
        for h in &horizons {
            match m.get(h) {
                Some(t) if *t >= 1e4 => print!(" {:.1} ms |", t / 1e3),
                Some(t) => print!(" {t:.0} µs |"),
                None => print!(" – |"),
            }
        }
        match slope(m) {
            Some(s) => println!(" {s:.2} |"),
            None => println!(" – |"),
        }
    }

    let (t_lo, t_hi) = med
        .values()
        .flat_map(|m| m.values().copied())
        .fold((f64::INFINITY, 0.0f64), |(a, b), t| (a.min(t), b.max(t)));
    let np_hi = horizons.iter().map(|h| h.0).max().unwrap_or(80) as f64;
    let root = SVGBackend::new(&svg, (1000, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "benthic: median controller step vs prediction horizon (criterion)",
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(
            (8.0f64..np_hi * 1.15).log_scale(),
            (t_lo * 0.7..t_hi * 1.5).log_scale(),
        )?;
    chart
        .configure_mesh()
        .x_desc("prediction horizon Np (Nc = Np/2; T = 1 s at Np = 10, 0.1 s above)")
        .y_desc("median step (µs)")
        .y_label_formatter(&|v| {
            if *v >= 1000.0 {
                format!("{:.0} ms", v / 1000.0)
            } else {
                format!("{v:.0}")
            }
        })
        .draw()?;
    for (i, (prefix, func, label)) in SERIES.iter().enumerate() {
        let Some(m) = med.get(&(prefix.to_string(), func.to_string())) else {
            continue;
        };
        let col = COLOURS[i % COLOURS.len()];
        let pts: Vec<(f64, f64)> = m.iter().map(|((np, _), t)| (*np as f64, *t)).collect();
        let style = if *prefix == "mpc_step" {
            col.stroke_width(1)
        } else {
            col.stroke_width(2)
        };
        chart
            .draw_series(LineSeries::new(pts.clone(), style))?
            .label(*label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col));
        chart.draw_series(pts.iter().map(|p| Circle::new(*p, 3, col.filled())))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    eprintln!("wrote {}", svg.display());
    Ok(())
}
