//! `benthic plan`: slope map → obstacles → re-planned route, written as CSV, GeoJSON and an SVG of
//! terrain slope, obstacles, original and re-planned routes. Planning is pure; only
//! [`write_outputs`] touches files.

use crate::fsio::{self, Replace};
use crate::route::avoid::{AvoidError, AvoidParams, Replan, plan_within};
use crate::route::obstacle::Obstacle;
use crate::route::path::Path;
use crate::route::terrain::{Terrain, TerrainConfig, TerrainError};
use plotters::prelude::*;
use serde_json::json;
use std::fmt::Write as _;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum PlanError {
    #[error(transparent)]
    Terrain(#[from] TerrainError),
    #[error(transparent)]
    Avoid(#[from] AvoidError),
    #[error("cannot write {path}: {message}")]
    Write { path: String, message: String },
    #[error(transparent)]
    File(#[from] crate::fsio::FsError),
}

/// Reads a slope map from text, choosing the format by the file name (`.csv` or ESRI `.asc`).
pub fn terrain_from_str(text: &str, origin: &str) -> Result<Terrain, TerrainError> {
    if origin.to_ascii_lowercase().ends_with(".csv") {
        Terrain::from_csv_str(text, origin)
    } else {
        Terrain::from_asc_str(text, origin)
    }
}

/// The result of planning a route over a terrain.
#[derive(Debug)]
pub struct RoutePlan {
    pub original: Path,
    pub obstacles: Vec<Obstacle>,
    pub replan: Replan,
}

/// Finds the obstacles of `terrain` and re-plans `route` around them.
pub fn plan_route(
    terrain: &Terrain,
    route: &Path,
    slope: &TerrainConfig,
    avoid: &AvoidParams,
) -> Result<RoutePlan, PlanError> {
    let obstacles = terrain.obstacles(slope)?;
    let replan = plan_within(route, &obstacles, avoid, Some(terrain.extent()))?;
    Ok(RoutePlan {
        original: route.clone(),
        obstacles,
        replan,
    })
}

/// Samples a path every `step_m` (and at its end).
pub fn sample_path(path: &Path, step_m: f64) -> Vec<(f64, crate::model::Pose)> {
    let n = (path.length_m() / step_m).ceil().max(1.0) as usize;
    (0..=n)
        .map(|i| {
            let s = (i as f64 * step_m).min(path.length_m());
            (s, path.pose_at(s))
        })
        .collect()
}

/// CSV of the re-planned route sampled every 0.5 m: arc length, position, heading, curvature.
pub fn route_csv(path: &Path) -> String {
    let mut out = String::from("s_m,x_m,y_m,heading_rad,curvature_1_per_m\n");
    for (s, p) in sample_path(path, 0.5) {
        let _ = writeln!(
            out,
            "{s:.3},{:.4},{:.4},{:.6},{:.6}",
            p.x_m,
            p.y_m,
            p.heading_rad,
            path.curvature_at(s.min(path.length_m() - 1e-9))
        );
    }
    out
}

/// GeoJSON FeatureCollection in the local metric frame (x east, y north, metres): the re-planned
/// route as a LineString and each obstacle as a Point with its radii.
pub fn route_geojson(plan: &RoutePlan, avoid: &AvoidParams) -> serde_json::Value {
    let coords: Vec<[f64; 2]> = sample_path(&plan.replan.path, 0.5)
        .into_iter()
        .map(|(_, p)| [p.x_m, p.y_m])
        .collect();
    let mut features = vec![json!({
        "type": "Feature",
        "properties": {"name": "re-planned route", "length_m": plan.replan.path.length_m(),
                       "detours": plan.replan.detours.len(),
                       "searched_detours": plan.replan.detours.iter().filter(|d| d.tri_arc.is_none()).count(),
                       "shortened_at_m": plan.replan.shortened_at_m,
                       "frame": "local metric (x east, y north)"},
        "geometry": {"type": "LineString", "coordinates": coords},
    })];
    for (i, o) in plan.obstacles.iter().enumerate() {
        features.push(json!({
            "type": "Feature",
            "properties": {"name": format!("obstacle {i}"), "radius_m": o.radius_m,
                           "inflated_radius_m": o.radius_m + avoid.inflation_m(), "cells": o.cells.len()},
            "geometry": {"type": "Point", "coordinates": [o.centre_x_m, o.centre_y_m]},
        }));
    }
    json!({"type": "FeatureCollection", "features": features})
}

fn write_err(path: &std::path::Path, e: impl std::fmt::Display) -> PlanError {
    PlanError::Write {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Writes `route.csv`, `route.geojson` and `plan.svg` into `dir`.
pub fn write_outputs(
    dir: &std::path::Path,
    terrain: &Terrain,
    plan: &RoutePlan,
    slope: &TerrainConfig,
    avoid: &AvoidParams,
    replace: Replace,
) -> Result<(), PlanError> {
    let gj = dir.join("route.geojson");
    let text =
        serde_json::to_string_pretty(&route_geojson(plan, avoid)).map_err(|e| write_err(&gj, e))?;
    let svg = dir.join("plan.svg");
    let drawing = draw_plan(terrain, plan, slope, avoid).map_err(|e| write_err(&svg, e))?;
    let files = [
        (
            dir.join("route.csv"),
            route_csv(&plan.replan.path).into_bytes(),
        ),
        (gj, text.into_bytes()),
        (svg, drawing.into_bytes()),
    ];
    Ok(fsio::write_all_atomic(&files, replace)?)
}

fn draw_plan(
    terrain: &Terrain,
    plan: &RoutePlan,
    slope: &TerrainConfig,
    avoid: &AvoidParams,
) -> Result<String, Box<dyn std::error::Error>> {
    let (x0, y0) = terrain.lower_left_corner_m();
    let cs = terrain.cell_size_m();
    let (x1, y1) = (
        x0 + cs * terrain.ncols() as f64,
        y0 + cs * terrain.nrows() as f64,
    );
    let w = 1000u32;
    let h = ((w as f64) * (y1 - y0) / (x1 - x0)).clamp(300.0, 1600.0) as u32;
    let mut svg = String::new();
    let root = SVGBackend::with_string(&mut svg, (w, h + 60)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "slope (white 0° → dark {:.0}°+), obstacles, original (grey) and re-planned (blue) route",
                slope.max_slope_deg
            ),
            ("sans-serif", 16),
        )
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("east x (m)")
        .y_desc("north y (m)")
        .draw()?;
    let slopes = terrain.slope_map_deg();
    let ncols = terrain.ncols();
    chart.draw_series(slopes.iter().enumerate().filter_map(|(i, sl)| {
        let (row, col) = (i / ncols, i % ncols);
        let (cx, cy) = terrain.cell_centre_m(row, col);
        let colour = match sl {
            None => RGBColor(120, 0, 0),
            Some(d) if *d > slope.max_slope_deg => RGBColor(200, 60, 40),
            Some(d) => {
                let g = (255.0 - 200.0 * (d / slope.max_slope_deg).min(1.0)) as u8;
                if g > 250 {
                    return None;
                }
                RGBColor(g, g, g)
            }
        };
        Some(Rectangle::new(
            [
                (cx - cs / 2.0, cy - cs / 2.0),
                (cx + cs / 2.0, cy + cs / 2.0),
            ],
            colour.filled(),
        ))
    }))?;
    let circle = |x: f64, y: f64, r: f64| -> Vec<(f64, f64)> {
        (0..=90)
            .map(|i| {
                let a = i as f64 * std::f64::consts::TAU / 90.0;
                (x + r * a.cos(), y + r * a.sin())
            })
            .collect()
    };
    for o in &plan.obstacles {
        chart.draw_series(LineSeries::new(
            circle(o.centre_x_m, o.centre_y_m, o.radius_m),
            RED.stroke_width(2),
        ))?;
        chart.draw_series(LineSeries::new(
            circle(o.centre_x_m, o.centre_y_m, o.radius_m + avoid.inflation_m()),
            RED.mix(0.5),
        ))?;
    }
    let line = |p: &Path| -> Vec<(f64, f64)> {
        sample_path(p, 0.25)
            .into_iter()
            .map(|(_, q)| (q.x_m, q.y_m))
            .collect()
    };
    chart.draw_series(LineSeries::new(
        line(&plan.original),
        RGBColor(130, 130, 130).stroke_width(2),
    ))?;
    chart.draw_series(LineSeries::new(
        line(&plan.replan.path),
        BLUE.stroke_width(2),
    ))?;
    root.present()?;
    drop(chart);
    drop(root);
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Pose;
    use crate::route::path::Segment;

    #[test]
    fn case2_terrain_plan_clears_the_mound() {
        let text = include_str!("../tests/data/case2-terrain.asc");
        let terrain = terrain_from_str(text, "case2-terrain.asc").unwrap();
        let route = Path::new(
            Pose::default(),
            vec![
                Segment::Line { length_m: 34.0 },
                Segment::Arc {
                    radius_m: 10.0,
                    angle_deg: 180.0,
                },
                Segment::Line { length_m: 34.0 },
            ],
        )
        .unwrap();
        let avoid = AvoidParams::default();
        let p = plan_route(&terrain, &route, &TerrainConfig::default(), &avoid).unwrap();
        assert_eq!(p.obstacles.len(), 1);
        assert_eq!(p.replan.detours.len(), 1);
        assert!(p.replan.min_clearance_m > -1e-6);
        let csv = route_csv(&p.replan.path);
        assert!(csv.lines().count() > 200);
        let gj = route_geojson(&p, &avoid);
        assert_eq!(gj["features"][0]["geometry"]["type"], "LineString");
        assert_eq!(gj["features"].as_array().unwrap().len(), 2);
    }
}
