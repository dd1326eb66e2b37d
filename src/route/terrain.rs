//! Bathymetry grids (ESRI ASCII grid and point CSV, parsed from text), Horn slope per cell, and
//! impassable-slope obstacles: 8-connected components → minimum enclosing circle.
//!
//! Conventions:
//! - Values are elevations or depths in metres; the sign does not matter for slope.
//! - Rows are stored north to south as in ESRI grids: row 0 is the northern row.
//! - NODATA is stored as NaN.
//! - Slope (Horn 1981, as `gdaldem slope`): dz/dx = ((c+2f+i) − (a+2d+g)) / 8Δx,
//!   dz/dy = ((a+2b+c) − (g+2h+i)) / 8Δy over the 3×3 window a b c / d e f / g h i.
//!   At the grid edge the missing neighbours are linearly extrapolated (z₋₁ = 2z₀ − z₁ per axis),
//!   which is exact for planes, so the border is not artificially impassable (gdaldem leaves the
//!   border NODATA unless `-compute_edges`); the extrapolation only uses cells of the window
//!   itself. A cell that is NODATA or whose window touches NODATA has no slope and is impassable.

use super::obstacle::{GridCell, Obstacle, min_enclosing_circle};
use serde::Deserialize;
use thiserror::Error;

/// Errors from parsing a grid or deriving obstacles from it. Line and column are 1-based; the
/// column is the character column where the offending token starts.
#[derive(Debug, Error, PartialEq)]
pub enum TerrainError {
    #[error("{origin}:{line}:{column}: {message}")]
    Syntax {
        origin: String,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("{origin}: header key `{key}` is missing")]
    MissingHeader { origin: String, key: &'static str },
    #[error("{origin}:{line}: expected {expected} data rows, found {found}")]
    RowCount {
        origin: String,
        line: usize,
        expected: usize,
        found: usize,
    },
    #[error("{origin}: no point at x_m = {x_m}, y_m = {y_m}; the CSV grid must be complete")]
    MissingPoint { origin: String, x_m: f64, y_m: f64 },
    #[error("{origin}: grid {field} = {value} is out of range; allowed {allowed}")]
    BadGrid {
        origin: String,
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
    #[error("terrain.{field} = {value} is out of range; allowed {allowed}")]
    BadConfig {
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
}

/// Slope-map settings.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TerrainConfig {
    /// Cells steeper than this are impassable (paper §4: ≤ 10° is passable).
    pub max_slope_deg: f64,
}

impl Default for TerrainConfig {
    fn default() -> Self {
        Self {
            max_slope_deg: 10.0,
        }
    }
}

impl TerrainConfig {
    pub fn validate(&self) -> Result<(), TerrainError> {
        if !(self.max_slope_deg.is_finite()
            && self.max_slope_deg > 0.0
            && self.max_slope_deg < 90.0)
        {
            return Err(TerrainError::BadConfig {
                field: "max_slope_deg",
                value: self.max_slope_deg,
                allowed: "0 < max_slope_deg < 90",
            });
        }
        Ok(())
    }
}

/// Largest grid accepted (cells), so a corrupt header cannot ask for an absurd allocation.
pub const MAX_CELLS: usize = 50_000_000;

/// A regular square-cell grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Terrain {
    ncols: usize,
    nrows: usize,
    cell_size_m: f64,
    /// Western edge of column 0 and southern edge of the last row.
    west_m: f64,
    south_m: f64,
    /// Row-major, north row first; NaN = NODATA.
    z_m: Vec<f64>,
}

impl Terrain {
    /// Builds a grid from its outer edges and row-major values (north row first, NaN = NODATA).
    pub fn new(
        ncols: usize,
        nrows: usize,
        cell_size_m: f64,
        west_m: f64,
        south_m: f64,
        z_m: Vec<f64>,
    ) -> Result<Self, TerrainError> {
        let bad = |field, value, allowed| TerrainError::BadGrid {
            origin: "<grid>".into(),
            field,
            value,
            allowed,
        };
        if ncols < 2 || nrows < 2 || ncols.saturating_mul(nrows) > MAX_CELLS {
            return Err(bad(
                "ncols x nrows",
                ncols as f64 * nrows as f64,
                "ncols >= 2, nrows >= 2, ncols*nrows <= 5e7",
            ));
        }
        if !(cell_size_m.is_finite() && cell_size_m > 0.0 && cell_size_m <= 1e5) {
            return Err(bad("cellsize", cell_size_m, "0 < cellsize <= 1e5"));
        }
        if !(west_m.is_finite() && south_m.is_finite()) {
            return Err(bad("origin", f64::NAN, "finite"));
        }
        if z_m.len() != ncols * nrows {
            return Err(bad("value count", z_m.len() as f64, "ncols * nrows"));
        }
        if z_m.iter().any(|z| z.is_infinite()) {
            return Err(bad("value", f64::INFINITY, "finite or NODATA"));
        }
        Ok(Self {
            ncols,
            nrows,
            cell_size_m,
            west_m,
            south_m,
            z_m,
        })
    }

    pub fn ncols(&self) -> usize {
        self.ncols
    }
    pub fn nrows(&self) -> usize {
        self.nrows
    }
    pub fn cell_size_m(&self) -> f64 {
        self.cell_size_m
    }
    /// (west, south) outer corner of the grid.
    pub fn lower_left_corner_m(&self) -> (f64, f64) {
        (self.west_m, self.south_m)
    }

    /// The grid's outer extent (the slopes beyond it are unknown).
    pub fn extent(&self) -> crate::route::search::Region {
        crate::route::search::Region {
            min_x_m: self.west_m,
            min_y_m: self.south_m,
            max_x_m: self.west_m + self.ncols as f64 * self.cell_size_m,
            max_y_m: self.south_m + self.nrows as f64 * self.cell_size_m,
        }
    }

    /// Value of a cell, `None` for NODATA or out of the grid.
    pub fn z_m(&self, row: usize, col: usize) -> Option<f64> {
        if row >= self.nrows || col >= self.ncols {
            return None;
        }
        let z = self.z_m[row * self.ncols + col];
        (!z.is_nan()).then_some(z)
    }

    /// Centre of a cell (row 0 is the north row).
    pub fn cell_centre_m(&self, row: usize, col: usize) -> (f64, f64) {
        let cs = self.cell_size_m;
        (
            self.west_m + (col as f64 + 0.5) * cs,
            self.south_m + ((self.nrows - 1 - row.min(self.nrows - 1)) as f64 + 0.5) * cs,
        )
    }

    /// Value at (row, col) with rows/cols one beyond the edge linearly extrapolated.
    fn z_ext(&self, row: isize, col: isize) -> f64 {
        let (nr, nc) = (self.nrows as isize, self.ncols as isize);
        if row < 0 {
            return 2.0 * self.z_ext(0, col) - self.z_ext(1, col);
        }
        if row >= nr {
            return 2.0 * self.z_ext(nr - 1, col) - self.z_ext(nr - 2, col);
        }
        if col < 0 {
            return 2.0 * self.z_ext(row, 0) - self.z_ext(row, 1);
        }
        if col >= nc {
            return 2.0 * self.z_ext(row, nc - 1) - self.z_ext(row, nc - 2);
        }
        self.z_m[row as usize * self.ncols + col as usize]
    }

    /// Horn slope of one cell in degrees; `None` when the window touches NODATA.
    pub fn slope_deg_at(&self, row: usize, col: usize) -> Option<f64> {
        if row >= self.nrows || col >= self.ncols {
            return None;
        }
        let (r, c) = (row as isize, col as isize);
        let w = |dr: isize, dc: isize| self.z_ext(r + dr, c + dc);
        let (a, b, cc) = (w(-1, -1), w(-1, 0), w(-1, 1));
        let (d, e, f) = (w(0, -1), w(0, 0), w(0, 1));
        let (g, h, i) = (w(1, -1), w(1, 0), w(1, 1));
        // NaN anywhere (NODATA in the window or in an extrapolation source) poisons the result.
        let cs = self.cell_size_m;
        let dzdx = ((cc + 2.0 * f + i) - (a + 2.0 * d + g)) / (8.0 * cs);
        let dzdy = ((a + 2.0 * b + cc) - (g + 2.0 * h + i)) / (8.0 * cs);
        let slope = dzdx.hypot(dzdy).atan().to_degrees();
        (e.is_finite() && slope.is_finite()).then_some(slope)
    }

    /// Slope of every cell (row-major, north first); `None` where NODATA touches the window.
    pub fn slope_map_deg(&self) -> Vec<Option<f64>> {
        (0..self.nrows)
            .flat_map(|r| (0..self.ncols).map(move |c| (r, c)))
            .map(|(r, c)| self.slope_deg_at(r, c))
            .collect()
    }

    /// Impassable mask: NODATA-touching cells and cells steeper than the threshold.
    pub fn impassable(&self, cfg: &TerrainConfig) -> Result<Vec<bool>, TerrainError> {
        cfg.validate()?;
        Ok(self
            .slope_map_deg()
            .into_iter()
            .map(|s| s.is_none_or(|deg| deg > cfg.max_slope_deg))
            .collect())
    }

    /// 8-connected components of impassable cells, each as its cells (row, col), in scan order.
    pub fn impassable_components(
        &self,
        cfg: &TerrainConfig,
    ) -> Result<Vec<Vec<(usize, usize)>>, TerrainError> {
        let mask = self.impassable(cfg)?;
        let (nr, nc) = (self.nrows, self.ncols);
        let mut seen = vec![false; mask.len()];
        let mut components = Vec::new();
        let mut stack = Vec::new();
        for start in 0..mask.len() {
            if !mask[start] || seen[start] {
                continue;
            }
            seen[start] = true;
            stack.push(start);
            let mut cells = Vec::new();
            while let Some(k) = stack.pop() {
                let (r, c) = (k / nc, k % nc);
                cells.push((r, c));
                for dr in -1isize..=1 {
                    for dc in -1isize..=1 {
                        let (rr, cc) = (r as isize + dr, c as isize + dc);
                        if rr < 0 || cc < 0 || rr >= nr as isize || cc >= nc as isize {
                            continue;
                        }
                        let kk = rr as usize * nc + cc as usize;
                        if mask[kk] && !seen[kk] {
                            seen[kk] = true;
                            stack.push(kk);
                        }
                    }
                }
            }
            cells.sort_unstable();
            components.push(cells);
        }
        Ok(components)
    }

    /// One obstacle per 8-connected impassable component: the minimum enclosing circle of the
    /// component's cell corners, so the circle covers the cells' whole area (and, being convex,
    /// any pocket the component surrounds — a dead zone's enclosed ground).
    pub fn obstacles(&self, cfg: &TerrainConfig) -> Result<Vec<Obstacle>, TerrainError> {
        let components = self.impassable_components(cfg)?;
        let mut out = Vec::with_capacity(components.len());
        for cells in components {
            if let Some(o) = self.obstacle_from_cells(&cells) {
                out.push(o);
            }
        }
        Ok(out)
    }

    /// The enclosing-circle obstacle of an arbitrary set of cells (for example a component plus
    /// the pocket it surrounds). `None` for an empty set or a cell outside the grid.
    pub fn obstacle_from_cells(&self, cells: &[(usize, usize)]) -> Option<Obstacle> {
        if cells
            .iter()
            .any(|&(r, c)| r >= self.nrows || c >= self.ncols)
        {
            return None;
        }
        let cs = self.cell_size_m;
        let mut corners: Vec<(usize, usize)> = Vec::with_capacity(cells.len() * 4);
        for &(r, c) in cells {
            // Corner lattice index (i, j): x = west + i·cs, y = south + j·cs.
            let j_top = self.nrows - r;
            for (i, j) in [
                (c, j_top),
                (c + 1, j_top),
                (c, j_top - 1),
                (c + 1, j_top - 1),
            ] {
                corners.push((i, j));
            }
        }
        corners.sort_unstable();
        corners.dedup();
        let pts: Vec<(f64, f64)> = corners
            .iter()
            .map(|&(i, j)| (self.west_m + i as f64 * cs, self.south_m + j as f64 * cs))
            .collect();
        let circle = min_enclosing_circle(&pts)?;
        let grid_cells = cells
            .iter()
            .map(|&(row, col)| {
                let (x_m, y_m) = self.cell_centre_m(row, col);
                GridCell { row, col, x_m, y_m }
            })
            .collect();
        Some(Obstacle {
            centre_x_m: circle.x_m,
            centre_y_m: circle.y_m,
            radius_m: circle.radius_m,
            cells: grid_cells,
        })
    }

    /// ESRI ASCII grid text of this terrain (corner registration, NODATA = -9999).
    pub fn to_asc_string(&self) -> String {
        let mut s = format!(
            "ncols {}\nnrows {}\nxllcorner {}\nyllcorner {}\ncellsize {}\nNODATA_value -9999\n",
            self.ncols, self.nrows, self.west_m, self.south_m, self.cell_size_m
        );
        for row in self.z_m.chunks(self.ncols) {
            let line: Vec<String> = row
                .iter()
                .map(|z| {
                    if z.is_nan() {
                        "-9999".into()
                    } else {
                        format!("{z}")
                    }
                })
                .collect();
            s.push_str(&line.join(" "));
            s.push('\n');
        }
        s
    }
}

mod parse;

#[cfg(test)]
mod tests;
