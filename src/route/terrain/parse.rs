//! Text parsers for bathymetry grids: ESRI ASCII grid and a point CSV.
//!
//! ESRI ASCII grid: header lines `key value` (keys case-insensitive, any order): `ncols`,
//! `nrows`, `xllcorner` or `xllcenter`, `yllcorner` or `yllcenter`, `cellsize`, optional
//! `NODATA_value`; then `nrows` lines of `ncols` whitespace-separated values, north row first.
//! One grid row per line is required (a row wrapped over lines is reported as ragged).
//!
//! CSV: a header `x_m,y_m,z_m` (the third name may also be `depth_m` or `elevation_m`), then one
//! point per line at the cell centres of a complete regular grid with square cells, in any order;
//! an empty third field is NODATA. Blank lines and lines starting with `#` are ignored. No quoting.

use super::{Terrain, TerrainError};

/// A whitespace-separated token with its 1-based character column.
fn tokens(line: &str) -> Vec<(usize, &str)> {
    let mut out = Vec::new();
    let mut start: Option<usize> = None;
    for (b, ch) in line.char_indices() {
        match (ch.is_whitespace(), start) {
            (true, Some(s)) => {
                out.push((s, &line[s..b]));
                start = None;
            }
            (false, None) => start = Some(b),
            _ => {}
        }
    }
    if let Some(s) = start {
        out.push((s, &line[s..]));
    }
    out.into_iter()
        .map(|(b, t)| (line[..b].chars().count() + 1, t))
        .collect()
}

fn syntax(origin: &str, line: usize, column: usize, message: String) -> TerrainError {
    let e = TerrainError::Syntax {
        origin: origin.to_string(),
        line,
        column,
        message,
    };
    tracing::warn!(%e, "rejected terrain text");
    e
}

fn finite(t: &str) -> Option<f64> {
    t.parse::<f64>().ok().filter(|v| v.is_finite())
}

#[derive(Default)]
struct Header {
    ncols: Option<usize>,
    nrows: Option<usize>,
    /// (value, is_centre)
    xll: Option<(f64, bool)>,
    yll: Option<(f64, bool)>,
    cellsize: Option<f64>,
    nodata: Option<f64>,
}

impl Terrain {
    /// Parses an ESRI ASCII grid. `origin` (a file name or other label) prefixes every error.
    pub fn from_asc_str(text: &str, origin: &str) -> Result<Self, TerrainError> {
        let mut h = Header::default();
        let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l)).peekable();
        // Header: lines whose first token starts with a letter.
        while let Some(&(ln, line)) = lines.peek() {
            let toks = tokens(line);
            let Some(&(col, key)) = toks.first() else {
                lines.next();
                continue;
            };
            if !key.starts_with(|c: char| c.is_ascii_alphabetic()) {
                break;
            }
            lines.next();
            let key_lc = key.to_ascii_lowercase();
            let Some(&(vcol, value)) = toks.get(1) else {
                let end = line.chars().count() + 1;
                return Err(syntax(
                    origin,
                    ln,
                    end,
                    format!("header key `{key}` has no value"),
                ));
            };
            if let Some(&(xcol, extra)) = toks.get(2) {
                return Err(syntax(
                    origin,
                    ln,
                    xcol,
                    format!("unexpected `{extra}` after header value"),
                ));
            }
            let num = || {
                finite(value).ok_or_else(|| {
                    syntax(
                        origin,
                        ln,
                        vcol,
                        format!("header `{key}` value `{value}` is not a number"),
                    )
                })
            };
            let count = || {
                value
                    .parse::<usize>()
                    .ok()
                    .filter(|&n| n > 0)
                    .ok_or_else(|| {
                        syntax(
                            origin,
                            ln,
                            vcol,
                            format!("header `{key}` value `{value}` is not a positive integer"),
                        )
                    })
            };
            let dup = |taken: bool| {
                if taken {
                    Err(syntax(
                        origin,
                        ln,
                        col,
                        format!("header key `{key}` given twice"),
                    ))
                } else {
                    Ok(())
                }
            };
            match key_lc.as_str() {
                "ncols" => {
                    dup(h.ncols.is_some())?;
                    h.ncols = Some(count()?);
                }
                "nrows" => {
                    dup(h.nrows.is_some())?;
                    h.nrows = Some(count()?);
                }
                "xllcorner" | "xllcenter" => {
                    dup(h.xll.is_some())?;
                    h.xll = Some((num()?, key_lc == "xllcenter"));
                }
                "yllcorner" | "yllcenter" => {
                    dup(h.yll.is_some())?;
                    h.yll = Some((num()?, key_lc == "yllcenter"));
                }
                "cellsize" => {
                    dup(h.cellsize.is_some())?;
                    h.cellsize = Some(num()?);
                }
                "nodata_value" => {
                    dup(h.nodata.is_some())?;
                    h.nodata = Some(num()?);
                }
                _ => {
                    return Err(syntax(
                        origin,
                        ln,
                        col,
                        format!(
                            "unknown header key `{key}`; expected ncols, nrows, xllcorner|xllcenter, \
                             yllcorner|yllcenter, cellsize, NODATA_value"
                        ),
                    ));
                }
            }
        }
        let missing = |key| {
            tracing::warn!(origin, key, "terrain header key missing");
            TerrainError::MissingHeader {
                origin: origin.to_string(),
                key,
            }
        };
        let ncols = h.ncols.ok_or_else(|| missing("ncols"))?;
        let nrows = h.nrows.ok_or_else(|| missing("nrows"))?;
        let (xll, x_centre) = h.xll.ok_or_else(|| missing("xllcorner"))?;
        let (yll, y_centre) = h.yll.ok_or_else(|| missing("yllcorner"))?;
        let cs = h.cellsize.ok_or_else(|| missing("cellsize"))?;
        if ncols.saturating_mul(nrows) > super::MAX_CELLS || ncols < 2 || nrows < 2 {
            return Err(TerrainError::BadGrid {
                origin: origin.to_string(),
                field: "ncols x nrows",
                value: ncols as f64 * nrows as f64,
                allowed: "ncols >= 2, nrows >= 2, ncols*nrows <= 5e7",
            });
        }
        let mut z = Vec::with_capacity(ncols * nrows);
        let mut rows = 0usize;
        let mut last_line = 0usize;
        for (ln, line) in lines {
            last_line = ln;
            let toks = tokens(line);
            if toks.is_empty() {
                continue;
            }
            if rows == nrows {
                return Err(row_count(origin, ln, nrows, rows + 1));
            }
            if let Some(&(col, _)) = toks.get(ncols) {
                return Err(syntax(
                    origin,
                    ln,
                    col,
                    format!(
                        "ragged row: {} values, expected ncols = {ncols}",
                        toks.len()
                    ),
                ));
            }
            if toks.len() < ncols {
                let end = line.chars().count() + 1;
                return Err(syntax(
                    origin,
                    ln,
                    end,
                    format!(
                        "ragged row: {} values, expected ncols = {ncols}",
                        toks.len()
                    ),
                ));
            }
            for &(col, t) in &toks {
                let v = t.parse::<f64>().ok().filter(|v| !v.is_nan());
                match v {
                    Some(v) if Some(v) == h.nodata => z.push(f64::NAN),
                    Some(v) if v.is_finite() => z.push(v),
                    _ => {
                        return Err(syntax(
                            origin,
                            ln,
                            col,
                            format!("cell value `{t}` is not a number"),
                        ));
                    }
                }
            }
            rows += 1;
        }
        if rows != nrows {
            return Err(row_count(origin, last_line.max(1), nrows, rows));
        }
        let west = if x_centre { xll - cs / 2.0 } else { xll };
        let south = if y_centre { yll - cs / 2.0 } else { yll };
        Terrain::new(ncols, nrows, cs, west, south, z).map_err(|e| with_origin(e, origin))
    }

    /// Parses a point CSV (see the module doc for the format).
    pub fn from_csv_str(text: &str, origin: &str) -> Result<Self, TerrainError> {
        let mut pts: Vec<(usize, f64, f64, f64)> = Vec::new();
        let mut header_seen = false;
        for (i, line) in text.lines().enumerate() {
            let ln = i + 1;
            let trimmed = line.trim();
            if trimmed.is_empty() || trimmed.starts_with('#') {
                continue;
            }
            let fields = split_fields(line);
            if !header_seen {
                let names: Vec<&str> = fields.iter().map(|f| f.1.trim()).collect();
                let ok = names.len() == 3
                    && names[0] == "x_m"
                    && names[1] == "y_m"
                    && matches!(names[2], "z_m" | "depth_m" | "elevation_m");
                if !ok {
                    return Err(syntax(
                        origin,
                        ln,
                        1,
                        format!(
                            "header `{trimmed}` is not `x_m,y_m,z_m` (or depth_m / elevation_m)"
                        ),
                    ));
                }
                header_seen = true;
                continue;
            }
            if fields.len() != 3 {
                let col = fields.get(3).map_or(line.chars().count() + 1, |f| f.0);
                return Err(syntax(
                    origin,
                    ln,
                    col,
                    format!("{} fields, expected 3", fields.len()),
                ));
            }
            let num = |k: usize| {
                let (col, t) = fields[k];
                finite(t.trim()).ok_or_else(|| {
                    syntax(
                        origin,
                        ln,
                        col,
                        format!("field `{}` is not a number", t.trim()),
                    )
                })
            };
            let x = num(0)?;
            let y = num(1)?;
            let z = if fields[2].1.trim().is_empty() {
                f64::NAN
            } else {
                num(2)?
            };
            pts.push((ln, x, y, z));
        }
        if !header_seen {
            return Err(syntax(origin, 1, 1, "missing header `x_m,y_m,z_m`".into()));
        }
        let bad = |field, value, allowed| {
            tracing::warn!(origin, field, value, "rejected terrain CSV");
            TerrainError::BadGrid {
                origin: origin.to_string(),
                field,
                value,
                allowed,
            }
        };
        let xs: Vec<f64> = pts.iter().map(|p| p.1).collect();
        let ys: Vec<f64> = pts.iter().map(|p| p.2).collect();
        let step =
            common_step(&xs, &ys).ok_or_else(|| bad("distinct x_m or y_m", 1.0, ">= 2 each"))?;
        let (x0, nx, dx) = lattice(&xs, step).ok_or_else(|| bad("distinct x_m", 1.0, ">= 2"))?;
        let (y0, ny, dy) = lattice(&ys, step).ok_or_else(|| bad("distinct y_m", 1.0, ">= 2"))?;
        if (dx - dy).abs() > 1e-9 * dx.max(dy) {
            return Err(bad(
                "y spacing",
                dy,
                "equal to the x spacing (square cells)",
            ));
        }
        if nx.saturating_mul(ny) > super::MAX_CELLS {
            return Err(bad("ncols x nrows", nx as f64 * ny as f64, "<= 5e7"));
        }
        // Node indices of the points, sorted: duplicates and the first missing node are found
        // without allocating the lattice, so a sparse file spanning a huge one costs nothing.
        let mut keyed: Vec<(usize, usize, f64, f64, f64)> = Vec::with_capacity(pts.len());
        for &(ln, x, y, v) in &pts {
            let (c, r_south) = (((x - x0) / dx).round(), ((y - y0) / dx).round());
            let off = (x - (x0 + c * dx))
                .abs()
                .max((y - (y0 + r_south * dx)).abs());
            let inside = c >= 0.0 && (c as usize) < nx && r_south >= 0.0 && (r_south as usize) < ny;
            if off > 1e-6 * dx || !inside {
                return Err(syntax(
                    origin,
                    ln,
                    1,
                    format!("point ({x}, {y}) is off the grid of spacing {dx}"),
                ));
            }
            keyed.push(((ny - 1 - r_south as usize) * nx + c as usize, ln, x, y, v));
        }
        // Stable: of two points on one node, the later line is the duplicate.
        keyed.sort_by_key(|e| e.0);
        if let Some(w) = keyed.windows(2).find(|w| w[0].0 == w[1].0) {
            let (_, ln, x, y, _) = w[1];
            return Err(syntax(origin, ln, 1, format!("duplicate point ({x}, {y})")));
        }
        let missing = keyed
            .iter()
            .enumerate()
            .find(|(i, e)| e.0 != *i)
            .map_or(keyed.len(), |(i, _)| i);
        if missing < nx * ny {
            let (r, c) = (missing / nx, missing % nx);
            let e = TerrainError::MissingPoint {
                origin: origin.to_string(),
                x_m: x0 + c as f64 * dx,
                y_m: y0 + (ny - 1 - r) as f64 * dx,
            };
            tracing::warn!(%e, "rejected terrain CSV");
            return Err(e);
        }
        let z: Vec<f64> = keyed.iter().map(|e| e.4).collect();
        Terrain::new(nx, ny, dx, x0 - dx / 2.0, y0 - dx / 2.0, z)
            .map_err(|e| with_origin(e, origin))
    }
}

fn row_count(origin: &str, line: usize, expected: usize, found: usize) -> TerrainError {
    tracing::warn!(origin, line, expected, found, "terrain row count");
    TerrainError::RowCount {
        origin: origin.to_string(),
        line,
        expected,
        found,
    }
}

fn with_origin(e: TerrainError, origin: &str) -> TerrainError {
    match e {
        TerrainError::BadGrid {
            field,
            value,
            allowed,
            ..
        } => TerrainError::BadGrid {
            origin: origin.to_string(),
            field,
            value,
            allowed,
        },
        other => other,
    }
}

/// Comma-separated fields with their 1-based character columns.
fn split_fields(line: &str) -> Vec<(usize, &str)> {
    let mut out = Vec::new();
    let mut col = 1;
    for f in line.split(',') {
        out.push((col, f));
        col += f.chars().count() + 1;
    }
    out
}

/// Sorted distinct values (within a relative 1e-9) of one coordinate.
fn distinct(values: &[f64]) -> Vec<f64> {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let tol = 1e-9 * (1.0 + v.iter().fold(0.0f64, |m, x| m.max(x.abs())));
    v.dedup_by(|b, a| (*b - *a).abs() <= tol);
    v
}

/// The grid spacing: the most frequent gap between neighbouring distinct coordinates over both
/// axes (ties → the smaller), so one stray point cannot redefine the grid.
fn common_step(xs: &[f64], ys: &[f64]) -> Option<f64> {
    let mut gaps: Vec<f64> = [distinct(xs), distinct(ys)]
        .iter()
        .flat_map(|v| v.windows(2).map(|w| w[1] - w[0]).collect::<Vec<_>>())
        .collect();
    gaps.sort_by(f64::total_cmp);
    let mut best: Option<(usize, f64)> = None;
    let mut i = 0;
    while i < gaps.len() {
        let mut j = i;
        while j < gaps.len() && gaps[j] - gaps[i] <= 1e-6 * gaps[i] {
            j += 1;
        }
        if best.is_none_or(|(n, _)| j - i > n) {
            best = Some((j - i, gaps[i]));
        }
        i = j;
    }
    best.map(|(_, g)| g).filter(|g| g.is_finite() && *g > 0.0)
}

/// (first value, count, refined spacing) of one axis given the common spacing.
fn lattice(values: &[f64], step: f64) -> Option<(f64, usize, f64)> {
    let v = distinct(values);
    let (lo, hi) = (*v.first()?, *v.last()?);
    let span = ((hi - lo) / step).round();
    // More nodes than any grid may have is refused by the caller's cell check.
    let n = if span.is_finite() && span < super::MAX_CELLS as f64 {
        span as usize + 1
    } else {
        super::MAX_CELLS + 1
    };
    if n < 2 {
        return None;
    }
    Some((lo, n, (hi - lo) / (n - 1) as f64))
}
