//! Collection routes: the boustrophedon (lawnmower) generator over a rectangle, and route files
//! (TOML and CSV) parsed from and written to text.
//!
//! TOML route file:
//! ```toml
//! start = { x_m = 0.0, y_m = 0.0, heading_deg = 0.0 }
//! [[segment]]
//! type = "line"
//! length_m = 34.0
//! [[segment]]
//! type = "arc"        # positive angle_deg turns left
//! radius_m = 10.0
//! angle_deg = 180.0
//! ```
//! CSV route file: header `type,length_m,radius_m,angle_deg`, one segment per line:
//! `line,34,,` or `arc,31.4159…,10,180` (an arc's length_m may be empty; if given it must equal
//! radius·|angle|). Blank lines and `#` lines are ignored; no quoting. A CSV route carries no
//! start pose: the caller supplies it.

use super::path::{MAX_ROUTE_M, Path, RouteError, Segment};
use crate::model::Pose;
use serde::Deserialize;
use thiserror::Error;

/// Errors from generating or reading routes. Line and column are 1-based.
#[derive(Debug, Error, PartialEq)]
pub enum LawnmowerError {
    #[error("lawnmower.{field} = {value} is out of range; allowed {allowed}")]
    BadConfig {
        field: &'static str,
        value: f64,
        allowed: String,
    },
    #[error("{origin}:{line}:{column}: {message}")]
    Syntax {
        origin: String,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("{origin}: {source}")]
    Route {
        origin: String,
        #[source]
        source: RouteError,
    },
}

/// A boustrophedon over a rectangle. The first lane starts at the origin corner and runs along
/// `heading_deg` for `width_m`; further lanes are stacked `lane_spacing_m` apart to the left of
/// that heading, alternating direction, while they fit in `height_m`. Turns lie outside the
/// rectangle (in the headland): a semicircle when spacing = 2·radius, arc–line–arc when wider,
/// and a three-arc bulb (away α, back 180° + 2α, away α) when narrower.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LawnmowerConfig {
    pub origin_x_m: f64,
    pub origin_y_m: f64,
    /// Extent along the lanes (the lane length).
    pub width_m: f64,
    /// Extent across the lanes.
    pub height_m: f64,
    pub lane_spacing_m: f64,
    /// Direction of the first lane, degrees counter-clockwise from east.
    pub heading_deg: f64,
    pub turn_radius_m: f64,
}

impl Default for LawnmowerConfig {
    fn default() -> Self {
        Self {
            origin_x_m: 0.0,
            origin_y_m: 0.0,
            width_m: 100.0,
            height_m: 40.0,
            lane_spacing_m: 10.0,
            heading_deg: 0.0,
            turn_radius_m: 5.0,
        }
    }
}

/// Most lanes one generated route may have.
pub const MAX_LANES: usize = 100_000;

impl LawnmowerConfig {
    /// Checks every field; the turn radius must be at least the vehicle's `min_turn_radius_m`.
    pub fn validate(&self, min_turn_radius_m: f64) -> Result<(), LawnmowerError> {
        let check = |field, value: f64, ok: bool, allowed: String| {
            if value.is_finite() && ok {
                Ok(())
            } else {
                tracing::warn!(field, value, "rejected lawnmower config");
                Err(LawnmowerError::BadConfig {
                    field,
                    value,
                    allowed,
                })
            }
        };
        let lim = 1e6;
        check(
            "origin_x_m",
            self.origin_x_m,
            self.origin_x_m.abs() <= 1e7,
            "|x| <= 1e7 m".into(),
        )?;
        check(
            "origin_y_m",
            self.origin_y_m,
            self.origin_y_m.abs() <= 1e7,
            "|y| <= 1e7 m".into(),
        )?;
        check(
            "width_m",
            self.width_m,
            self.width_m > 0.0 && self.width_m <= lim,
            "0 < width_m <= 1e6".into(),
        )?;
        check(
            "height_m",
            self.height_m,
            (0.0..=lim).contains(&self.height_m),
            "0..=1e6".into(),
        )?;
        check(
            "lane_spacing_m",
            self.lane_spacing_m,
            self.lane_spacing_m > 0.0 && self.lane_spacing_m <= 1e5,
            "0 < lane_spacing_m <= 1e5".into(),
        )?;
        check(
            "heading_deg",
            self.heading_deg,
            self.heading_deg.abs() <= 360.0,
            "-360..=360".into(),
        )?;
        let rmin = min_turn_radius_m.max(0.5);
        check(
            "turn_radius_m",
            self.turn_radius_m,
            self.turn_radius_m >= rmin && self.turn_radius_m <= 1e5,
            format!("{rmin}..=1e5 m (the minimum turning radius and above)"),
        )?;
        let lanes = self.height_m / self.lane_spacing_m;
        check(
            "height_m / lane_spacing_m",
            lanes,
            lanes < MAX_LANES as f64,
            format!("< {MAX_LANES} lanes"),
        )?;
        let total_m = (lanes.floor() + 1.0) * self.width_m;
        check(
            "width_m x lanes",
            total_m,
            total_m <= MAX_ROUTE_M,
            format!("<= {MAX_ROUTE_M} m of lanes in all"),
        )
    }

    /// Number of lanes that fit across the rectangle.
    pub fn lane_count(&self) -> usize {
        (self.height_m / self.lane_spacing_m + 1e-9).floor() as usize + 1
    }
}

/// The U-turn from one lane to the next `spacing_m` to its left (`left`) or right.
pub fn u_turn(spacing_m: f64, radius_m: f64, left: bool) -> Vec<Segment> {
    let s = if left { 1.0 } else { -1.0 };
    let arc = |angle_deg: f64| Segment::Arc {
        radius_m,
        angle_deg: s * angle_deg,
    };
    let excess = spacing_m - 2.0 * radius_m;
    if excess.abs() <= 1e-9 * spacing_m {
        vec![arc(180.0)]
    } else if excess > 0.0 {
        vec![arc(90.0), Segment::Line { length_m: excess }, arc(90.0)]
    } else {
        // Bulb: the middle arc's centre sits on the lanes' mid-line, 2r from the other two.
        let a = spacing_m / 2.0 + radius_m;
        let x2 = (4.0 * radius_m * radius_m - a * a).max(0.0).sqrt();
        let alpha = 90.0 - a.atan2(x2).to_degrees();
        vec![arc(-alpha), arc(180.0 + 2.0 * alpha), arc(-alpha)]
    }
}

/// Generates the boustrophedon route.
pub fn lawnmower(cfg: &LawnmowerConfig, min_turn_radius_m: f64) -> Result<Path, LawnmowerError> {
    cfg.validate(min_turn_radius_m)?;
    let n = cfg.lane_count();
    let mut segments = Vec::with_capacity(4 * n);
    for lane in 0..n {
        if lane > 0 {
            segments.extend(u_turn(cfg.lane_spacing_m, cfg.turn_radius_m, lane % 2 == 1));
        }
        segments.push(Segment::Line {
            length_m: cfg.width_m,
        });
    }
    let start = Pose::new(cfg.origin_x_m, cfg.origin_y_m, cfg.heading_deg.to_radians());
    Path::new(start, segments).map_err(|source| LawnmowerError::Route {
        origin: "lawnmower".into(),
        source,
    })
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct StartPose {
    x_m: f64,
    y_m: f64,
    heading_deg: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RouteFile {
    start: StartPose,
    /// Kept as spanned tables so a bad segment's error can name its own line (serde's
    /// internally tagged enums lose the position).
    segment: Vec<toml::Spanned<toml::Table>>,
}

/// 1-based (line, column) of a byte offset.
fn line_col(text: &str, byte: usize) -> (usize, usize) {
    let byte = byte.min(text.len());
    let before = text.get(..byte).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

fn syntax(origin: &str, line: usize, column: usize, message: String) -> LawnmowerError {
    let e = LawnmowerError::Syntax {
        origin: origin.to_string(),
        line,
        column,
        message,
    };
    tracing::warn!(%e, "rejected route file");
    e
}

fn route(origin: &str, start: Pose, segments: Vec<Segment>) -> Result<Path, LawnmowerError> {
    Path::new(start, segments).map_err(|source| {
        tracing::warn!(origin, %source, "rejected route");
        LawnmowerError::Route {
            origin: origin.to_string(),
            source,
        }
    })
}

/// Parses a TOML route file.
pub fn route_from_toml_str(text: &str, origin: &str) -> Result<Path, LawnmowerError> {
    let file: RouteFile = toml::from_str(text).map_err(|e| {
        let (line, column) = e.span().map_or((1, 1), |s| line_col(text, s.start));
        syntax(origin, line, column, e.message().to_string())
    })?;
    let s = file.start;
    if !(s.x_m.is_finite() && s.y_m.is_finite() && s.heading_deg.is_finite()) {
        return Err(syntax(
            origin,
            1,
            1,
            "start must have finite x_m, y_m, heading_deg".into(),
        ));
    }
    let mut segments = Vec::with_capacity(file.segment.len());
    for (index, spanned) in file.segment.into_iter().enumerate() {
        let (line, column) = line_col(text, spanned.span().start);
        let seg: Segment = spanned.into_inner().try_into().map_err(|e| {
            syntax(
                origin,
                line,
                column,
                format!("segment {index}: {}", e.message()),
            )
        })?;
        segments.push(seg);
    }
    route(
        origin,
        Pose::new(s.x_m, s.y_m, s.heading_deg.to_radians()),
        segments,
    )
}

fn segment_fields(seg: &Segment) -> (&'static str, f64, Option<(f64, f64)>) {
    match *seg {
        Segment::Line { length_m } => ("line", length_m, None),
        Segment::Arc {
            radius_m,
            angle_deg,
        } => ("arc", seg.length_m(), Some((radius_m, angle_deg))),
    }
}

/// Writes a route as TOML (floats in shortest round-trip form).
pub fn route_to_toml_string(path: &Path) -> String {
    let s = path.start();
    let mut out = format!(
        "start = {{ x_m = {:?}, y_m = {:?}, heading_deg = {:?} }}\n",
        s.x_m,
        s.y_m,
        s.heading_rad.to_degrees()
    );
    for seg in path.segments() {
        match segment_fields(seg) {
            (_, length_m, None) => out.push_str(&format!(
                "\n[[segment]]\ntype = \"line\"\nlength_m = {length_m:?}\n"
            )),
            (_, _, Some((r, a))) => out.push_str(&format!(
                "\n[[segment]]\ntype = \"arc\"\nradius_m = {r:?}\nangle_deg = {a:?}\n"
            )),
        }
    }
    out
}

/// Writes a route's segments as CSV (the start pose is not part of the CSV format).
pub fn route_to_csv_string(path: &Path) -> String {
    let mut out = String::from("type,length_m,radius_m,angle_deg\n");
    for seg in path.segments() {
        match segment_fields(seg) {
            (kind, len, None) => out.push_str(&format!("{kind},{len:?},,\n")),
            (kind, len, Some((r, a))) => out.push_str(&format!("{kind},{len:?},{r:?},{a:?}\n")),
        }
    }
    out
}

/// Parses a CSV route file; `start` is the pose the route begins at.
pub fn route_from_csv_str(text: &str, origin: &str, start: Pose) -> Result<Path, LawnmowerError> {
    let mut segments = Vec::new();
    let mut header_seen = false;
    for (i, line) in text.lines().enumerate() {
        let ln = i + 1;
        let trimmed = line.trim();
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        let mut fields = Vec::new();
        let mut col = 1;
        for f in line.split(',') {
            fields.push((col, f.trim()));
            col += f.chars().count() + 1;
        }
        if !header_seen {
            let names: Vec<&str> = fields.iter().map(|f| f.1).collect();
            if names != ["type", "length_m", "radius_m", "angle_deg"] {
                return Err(syntax(
                    origin,
                    ln,
                    1,
                    format!("header `{trimmed}` is not `type,length_m,radius_m,angle_deg`"),
                ));
            }
            header_seen = true;
            continue;
        }
        if fields.len() != 4 {
            let c = fields.get(4).map_or(line.chars().count() + 1, |f| f.0);
            return Err(syntax(
                origin,
                ln,
                c,
                format!("{} fields, expected 4", fields.len()),
            ));
        }
        let num = |k: usize| -> Result<Option<f64>, LawnmowerError> {
            let (c, t) = fields[k];
            if t.is_empty() {
                return Ok(None);
            }
            t.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .map(Some)
                .ok_or_else(|| syntax(origin, ln, c, format!("field `{t}` is not a number")))
        };
        let need = |k: usize, name: &str| {
            num(k)?.ok_or_else(|| {
                syntax(
                    origin,
                    ln,
                    fields[k].0,
                    format!("{name} is required for this type"),
                )
            })
        };
        let seg = match fields[0].1 {
            "line" => {
                for k in [2, 3] {
                    if num(k)?.is_some() {
                        return Err(syntax(
                            origin,
                            ln,
                            fields[k].0,
                            "a line has no radius_m or angle_deg".into(),
                        ));
                    }
                }
                Segment::Line {
                    length_m: need(1, "length_m")?,
                }
            }
            "arc" => {
                let seg = Segment::Arc {
                    radius_m: need(2, "radius_m")?,
                    angle_deg: need(3, "angle_deg")?,
                };
                if let Some(len) = num(1)?
                    && (len - seg.length_m()).abs() > 1e-6 * (1.0 + len.abs())
                {
                    return Err(syntax(
                        origin,
                        ln,
                        fields[1].0,
                        format!(
                            "length_m = {len} differs from radius_m·|angle| = {}",
                            seg.length_m()
                        ),
                    ));
                }
                seg
            }
            other => {
                return Err(syntax(
                    origin,
                    ln,
                    fields[0].0,
                    format!("type `{other}` is not `line` or `arc`"),
                ));
            }
        };
        segments.push(seg);
    }
    if !header_seen {
        return Err(syntax(
            origin,
            1,
            1,
            "missing header `type,length_m,radius_m,angle_deg`".into(),
        ));
    }
    route(origin, start, segments)
}

#[cfg(test)]
mod tests;
