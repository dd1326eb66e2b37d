//! The offline tools of the command line: `benthic calibrate` (chassis logs → a fitted
//! calibration file) and `benthic plan` (terrain → obstacles → a re-planned route).

use crate::load_scenario;
use anyhow::{Context, Result, bail};
use benthic::calibrate::{
    CalibrateConfig, CliOptions, DegreeChoice, InputKind, iso_date_from_unix_s, run_cli,
};
use benthic::fsio::{self, Replace};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct PlanArgs {
    /// Bathymetry grid: ESRI ASCII grid (.asc) or CSV (x_m,y_m,z_m).
    #[arg(long)]
    terrain: PathBuf,
    /// Route file: TOML ([[segment]] …) or CSV (type,length_m,radius_m,angle_deg).
    #[arg(long, conflicts_with_all = ["area", "scenario"])]
    route: Option<PathBuf>,
    /// Use a scenario's route (file or built-in name; default case1 when no route is given).
    #[arg(long, conflicts_with = "area")]
    scenario: Option<String>,
    /// Lawnmower area "x0,y0,width,height" (m; lanes along the width, stacked to the left).
    #[arg(long)]
    area: Option<String>,
    #[arg(long, default_value_t = 20.0)]
    lane_spacing_m: f64,
    #[arg(long, default_value_t = 0.0)]
    lane_heading_deg: f64,
    #[arg(long, default_value_t = 10.0)]
    turn_radius_m: f64,
    /// Cells steeper than this are impassable.
    #[arg(long, default_value_t = 10.0)]
    max_slope_deg: f64,
    /// Clearance margin beyond half the vehicle width (covers the tracking-error budget).
    #[arg(long, default_value_t = 1.0)]
    margin_m: f64,
    /// Smallest detour arc radius (the vehicle's comfortable turning radius).
    #[arg(long, default_value_t = 10.0)]
    min_turn_radius_m: f64,
    /// Write route.csv, route.geojson and plan.svg here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replace existing files in --out (otherwise refused).
    #[arg(long, requires = "out")]
    force: bool,
}

#[derive(clap::Args)]
pub struct CalibrateArgs {
    /// Chassis-test logs: CSV with time_s,track,wheel_speed_rad_s,track_speed_mps, or reduced
    /// points track,wheel_speed_rad_s,track_speed_mps.
    #[arg(required = true)]
    logs: Vec<PathBuf>,
    /// Polynomial degree, or auto (leave-one-out cross-validation).
    #[arg(long, default_value = "auto")]
    degree: DegreeChoice,
    /// Highest degree auto considers (default 5).
    #[arg(long)]
    max_degree: Option<usize>,
    /// Huber IRLS instead of plain least squares (resists outlier points).
    #[arg(long)]
    robust: bool,
    /// Read every file as a reduced table of points (one steady point per row).
    #[arg(long)]
    points: bool,
    /// Write the calibration TOML here (e.g. calibration/NAME.toml).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Draw points, fit, nominal r·ω and residuals per track to this SVG.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Replace an existing --out / --plot file (otherwise refused).
    #[arg(long)]
    force: bool,
    /// Print one JSON object instead of the text report.
    #[arg(long)]
    json: bool,
    /// Calibration name (default: the stem of --out).
    #[arg(long)]
    name: Option<String>,
    /// Date written into the file, YYYY-MM-DD (default: today, UTC).
    #[arg(long)]
    date: Option<String>,
    /// Steady segment: wheel speed within ± this many rad/s (default 0.05).
    #[arg(long)]
    steady_tol_rad_s: Option<f64>,
    /// Steady segment: shortest averaged duration in s (default 2).
    #[arg(long)]
    min_hold_s: Option<f64>,
    /// Steady segment: settling time dropped at its start in s (default 1).
    #[arg(long)]
    settle_s: Option<f64>,
    /// Wheel radius r of the slip ratio i = (v - r·ω)/v, m (default 0.3).
    #[arg(long)]
    wheel_radius_m: Option<f64>,
}

/// Today's date (UTC) from the system clock: the only clock `calibrate` reads, at the edge.
fn today() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    iso_date_from_unix_s(secs)
}

pub fn calibrate(args: CalibrateArgs) -> Result<()> {
    let mut config = CalibrateConfig::default();
    config.fit.degree = args.degree;
    config.fit.robust = args.robust;
    if let Some(m) = args.max_degree {
        config.fit.max_degree = m;
    }
    let s = &mut config.steady;
    if let Some(v) = args.steady_tol_rad_s {
        s.tolerance_rad_s = v;
    }
    if let Some(v) = args.min_hold_s {
        s.min_duration_s = v;
    }
    if let Some(v) = args.settle_s {
        s.settle_s = v;
    }
    if let Some(v) = args.wheel_radius_m {
        config.wheel_radius_m = v;
    }
    let opts = CliOptions {
        logs: args.logs,
        kind: if args.points {
            InputKind::Points
        } else {
            InputKind::Auto
        },
        config,
        out: args.out,
        plot: args.plot,
        json: args.json,
        name: args.name,
        date: args.date.unwrap_or_else(today),
        tool_version: format!("benthic {}", env!("CARGO_PKG_VERSION")),
        force: args.force,
    };
    let out = run_cli(&opts)?;
    print!("{}", out.stdout);
    Ok(())
}

fn read(path: &std::path::Path, what: &'static str, limit: u64) -> Result<String> {
    Ok(fsio::read_text(path, what, limit)?)
}

pub fn plan(args: PlanArgs) -> Result<()> {
    use benthic::route::{avoid::AvoidParams, lawnmower, terrain::TerrainConfig};
    let origin = args.terrain.display().to_string();
    let terrain = benthic::plan::terrain_from_str(
        &read(&args.terrain, "terrain", fsio::limit::TERRAIN_BYTES)?,
        &origin,
    )?;
    let avoid = AvoidParams {
        margin_m: args.margin_m,
        min_turn_radius_m: args.min_turn_radius_m,
        ..AvoidParams::default()
    };
    avoid.validate()?;
    let slope = TerrainConfig {
        max_slope_deg: args.max_slope_deg,
    };
    slope.validate()?;
    let route = if let Some(p) = &args.route {
        let text = read(p, "route", fsio::limit::CONFIG_BYTES)?;
        let origin = p.display().to_string();
        if origin.to_ascii_lowercase().ends_with(".csv") {
            lawnmower::route_from_csv_str(&text, &origin, benthic::model::Pose::default())?
        } else {
            lawnmower::route_from_toml_str(&text, &origin)?
        }
    } else if let Some(area) = &args.area {
        let v: Vec<f64> = area
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .with_context(|| format!("--area {area:?}: expected x0,y0,width,height in metres"))?;
        let [x0, y0, w, h] = v[..] else {
            bail!(
                "--area {area:?}: expected 4 numbers x0,y0,width,height, got {}",
                v.len()
            );
        };
        let cfg = lawnmower::LawnmowerConfig {
            origin_x_m: x0,
            origin_y_m: y0,
            width_m: w,
            height_m: h,
            lane_spacing_m: args.lane_spacing_m,
            heading_deg: args.lane_heading_deg,
            turn_radius_m: args.turn_radius_m,
        };
        lawnmower::lawnmower(&cfg, avoid.min_turn_radius_m)?
    } else {
        load_scenario(args.scenario.as_deref().unwrap_or("case1"))?.path
    };
    let result = benthic::plan::plan_route(&terrain, &route, &slope, &avoid)?;
    println!(
        "{} obstacle(s), {} detour(s); route {:.2} m -> {:.2} m; min sampled clearance to inflated obstacles {:.3} m",
        result.obstacles.len(),
        result.replan.detours.len(),
        result.original.length_m(),
        result.replan.path.length_m(),
        result.replan.min_clearance_m
    );
    for d in &result.replan.detours {
        println!(
            "  detour {} from s = {:.2} m to {:.2} m of the original route ({:.2} m of new route)",
            if d.tri_arc.is_some() {
                "(tri-circular arc)"
            } else {
                "(searched)"
            },
            d.original_start_s_m,
            d.original_end_s_m,
            d.end_s_m - d.start_s_m
        );
    }
    if let Some(at) = result.replan.shortened_at_m {
        println!(
            "  route shortened: it ended inside an obstacle; it now ends at s = {at:.2} m of {:.2} m",
            result.original.length_m()
        );
    }
    for (i, o) in result.obstacles.iter().enumerate() {
        println!(
            "  obstacle {i}: centre ({:.2}, {:.2}) m, radius {:.2} m, inflated {:.2} m, {} cells",
            o.centre_x_m,
            o.centre_y_m,
            o.radius_m,
            o.radius_m + avoid.inflation_m(),
            o.cells.len()
        );
    }
    if let Some(dir) = &args.out {
        benthic::plan::write_outputs(
            dir,
            &terrain,
            &result,
            &slope,
            &avoid,
            Replace::from_force(args.force),
        )?;
        println!(
            "wrote route.csv, route.geojson and plan.svg to {}",
            dir.display()
        );
    }
    Ok(())
}
