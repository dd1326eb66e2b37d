use super::*;

fn plane(slope_deg: f64, azimuth_deg: f64, cs: f64, n: usize) -> Terrain {
    let t = slope_deg.to_radians().tan();
    let (sa, ca) = azimuth_deg.to_radians().sin_cos();
    let mut z = Vec::new();
    let west = -3.0;
    let south = 7.0;
    for r in 0..n {
        for c in 0..n {
            let x = west + (c as f64 + 0.5) * cs;
            let y = south + ((n - 1 - r) as f64 + 0.5) * cs;
            z.push(-4500.0 + t * (x * ca + y * sa));
        }
    }
    Terrain::new(n, n, cs, west, south, z).unwrap()
}

#[test]
fn horn_slope_of_tilted_plane_is_exact_everywhere_including_edges() {
    for &cs in &[0.25, 0.5, 1.0, 5.0] {
        for &az in &[0.0, 30.0, 45.0, 120.0, 200.0, 315.0] {
            for &s in &[3.0, 10.0, 27.5] {
                let g = plane(s, az, cs, 7);
                for (k, slope) in g.slope_map_deg().into_iter().enumerate() {
                    let slope = slope.unwrap();
                    assert!(
                        (slope - s).abs() < 1e-9,
                        "cs {cs} az {az} s {s} cell {k}: {slope}"
                    );
                }
            }
        }
    }
}

#[test]
fn threshold_splits_passable_from_impassable() {
    let cfg = TerrainConfig::default();
    assert!(
        plane(9.9, 10.0, 0.5, 4)
            .impassable(&cfg)
            .unwrap()
            .iter()
            .all(|b| !b)
    );
    assert!(
        plane(10.1, 10.0, 0.5, 4)
            .impassable(&cfg)
            .unwrap()
            .iter()
            .all(|&b| b)
    );
    let e = plane(1.0, 0.0, 0.5, 4)
        .impassable(&TerrainConfig {
            max_slope_deg: 95.0,
        })
        .unwrap_err();
    assert!(e.to_string().contains("terrain.max_slope_deg = 95"), "{e}");
}

#[test]
fn nodata_poisons_its_horn_window_only() {
    let mut g = plane(2.0, 0.0, 1.0, 7);
    g.z_m[3 * 7 + 3] = f64::NAN;
    let slope = g.slope_map_deg();
    for r in 0..7usize {
        for c in 0..7usize {
            let near = r.abs_diff(3usize) <= 1 && c.abs_diff(3usize) <= 1;
            assert_eq!(slope[r * 7 + c].is_none(), near, "cell ({r},{c})");
        }
    }
    let comps = g.impassable_components(&TerrainConfig::default()).unwrap();
    assert_eq!(comps.len(), 1);
    assert_eq!(comps[0].len(), 9);
    // At the edge the extrapolated values come from the window itself: the same 3×3 rule.
    let mut e = plane(2.0, 0.0, 1.0, 5);
    e.z_m[5 + 2] = f64::NAN; // row 1, col 2
    let s = e.slope_map_deg();
    assert!(s[2].is_none() && s[2 * 5 + 2].is_none() && s[3 * 5 + 2].is_some());
}

const SMALL_ASC: &str = "NCOLS 3\nnrows 2\nXllCenter 10.25\nyllcenter -4.75\ncellsize 0.5\nnodata_value -9999\n1 2 3\n4 -9999 6\n";

#[test]
fn asc_header_is_case_insensitive_and_centre_registration_shifts_half_a_cell() {
    let g = Terrain::from_asc_str(SMALL_ASC, "small.asc").unwrap();
    assert_eq!((g.ncols(), g.nrows()), (3, 2));
    assert_eq!(g.lower_left_corner_m(), (10.0, -5.0));
    assert_eq!(g.cell_centre_m(1, 0), (10.25, -4.75));
    assert_eq!(g.cell_centre_m(0, 2), (11.25, -4.25));
    assert_eq!(g.z_m(0, 0), Some(1.0));
    assert_eq!(g.z_m(1, 1), None);
    let corner = SMALL_ASC.replace("XllCenter 10.25", "xllcorner 10.25");
    let g = Terrain::from_asc_str(&corner, "c.asc").unwrap();
    assert_eq!(g.lower_left_corner_m(), (10.25, -5.0));
    // Round trip through the writer.
    let back = Terrain::from_asc_str(&g.to_asc_string(), "rt.asc").unwrap();
    assert_eq!(back.lower_left_corner_m(), g.lower_left_corner_m());
    assert_eq!(back.z_m(1, 2), Some(6.0));
    assert_eq!(back.z_m(1, 1), None);
}

fn syntax_at(e: TerrainError) -> (String, usize, usize, String) {
    match e {
        TerrainError::Syntax {
            origin,
            line,
            column,
            message,
        } => (origin, line, column, message),
        other => panic!("expected a syntax error, got {other:?}"),
    }
}

#[test]
fn bad_asc_text_names_origin_line_and_column() {
    let bad_key = SMALL_ASC.replace("cellsize 0.5", "cellsiz 0.5");
    let (o, l, c, m) = syntax_at(Terrain::from_asc_str(&bad_key, "a.asc").unwrap_err());
    assert_eq!((o.as_str(), l, c), ("a.asc", 5, 1));
    assert!(m.contains("cellsiz"), "{m}");

    let bad_value = SMALL_ASC.replace("nrows 2", "nrows two");
    let (_, l, c, _) = syntax_at(Terrain::from_asc_str(&bad_value, "a.asc").unwrap_err());
    assert_eq!((l, c), (2, 7));

    let ragged_long = SMALL_ASC.replace("1 2 3", "1 2 3 9");
    let (_, l, c, m) = syntax_at(Terrain::from_asc_str(&ragged_long, "a.asc").unwrap_err());
    assert_eq!((l, c), (7, 7));
    assert!(m.contains("ragged"), "{m}");

    let ragged_short = SMALL_ASC.replace("4 -9999 6", "4 -9999");
    let (_, l, c, _) = syntax_at(Terrain::from_asc_str(&ragged_short, "a.asc").unwrap_err());
    assert_eq!((l, c), (8, 8));

    let non_numeric = SMALL_ASC.replace("1 2 3", "1 x2 3");
    let (_, l, c, m) = syntax_at(Terrain::from_asc_str(&non_numeric, "a.asc").unwrap_err());
    assert_eq!((l, c), (7, 3));
    assert!(m.contains("`x2`"), "{m}");
    let e = Terrain::from_asc_str(&non_numeric, "a.asc").unwrap_err();
    assert!(e.to_string().starts_with("a.asc:7:3:"), "{e}");

    let nan_cell = SMALL_ASC.replace("1 2 3", "1 2 nan");
    let (_, l, c, _) = syntax_at(Terrain::from_asc_str(&nan_cell, "a.asc").unwrap_err());
    assert_eq!((l, c), (7, 5));

    let extra_row = format!("{SMALL_ASC}7 8 9\n");
    assert_eq!(
        Terrain::from_asc_str(&extra_row, "a.asc").unwrap_err(),
        TerrainError::RowCount {
            origin: "a.asc".into(),
            line: 9,
            expected: 2,
            found: 3
        }
    );
    let missing_row = SMALL_ASC.replace("4 -9999 6\n", "");
    assert!(matches!(
        Terrain::from_asc_str(&missing_row, "a.asc").unwrap_err(),
        TerrainError::RowCount {
            expected: 2,
            found: 1,
            ..
        }
    ));
    let no_cellsize = SMALL_ASC.replace("cellsize 0.5\n", "");
    assert_eq!(
        Terrain::from_asc_str(&no_cellsize, "a.asc").unwrap_err(),
        TerrainError::MissingHeader {
            origin: "a.asc".into(),
            key: "cellsize"
        }
    );
    let dup = SMALL_ASC.replace("nrows 2\n", "nrows 2\nNROWS 2\n");
    let (_, l, _, m) = syntax_at(Terrain::from_asc_str(&dup, "a.asc").unwrap_err());
    assert_eq!(l, 3);
    assert!(m.contains("twice"), "{m}");
    let huge = SMALL_ASC.replace("NCOLS 3", "NCOLS 100000000");
    assert!(matches!(
        Terrain::from_asc_str(&huge, "a.asc").unwrap_err(),
        TerrainError::BadGrid {
            field: "ncols x nrows",
            ..
        }
    ));
    let zero_cs = SMALL_ASC.replace("cellsize 0.5", "cellsize 0");
    assert!(matches!(
        Terrain::from_asc_str(&zero_cs, "z.asc").unwrap_err(),
        TerrainError::BadGrid { field: "cellsize", ref origin, .. } if origin == "z.asc"
    ));
}

const SMALL_CSV: &str = "# two rows\nx_m,y_m,depth_m\n10.25,-4.75,4\n10.75,-4.75,\n11.25,-4.75,6\n10.25,-4.25,1\n10.75,-4.25,2\n11.25,-4.25,3\n";

#[test]
fn csv_points_build_the_same_grid_as_asc() {
    let a = Terrain::from_asc_str(SMALL_ASC, "small.asc").unwrap();
    let c = Terrain::from_csv_str(SMALL_CSV, "small.csv").unwrap();
    assert_eq!((c.ncols(), c.nrows(), c.cell_size_m()), (3, 2, 0.5));
    assert_eq!(c.lower_left_corner_m(), a.lower_left_corner_m());
    for r in 0..2 {
        for col in 0..3 {
            assert_eq!(c.z_m(r, col), a.z_m(r, col), "({r},{col})");
        }
    }
}

#[test]
fn bad_csv_text_names_origin_line_and_column() {
    let (_, l, c, _) = syntax_at(
        Terrain::from_csv_str(&SMALL_CSV.replace("depth_m", "depth"), "b.csv").unwrap_err(),
    );
    assert_eq!((l, c), (2, 1));
    let (_, l, c, m) = syntax_at(
        Terrain::from_csv_str(
            &SMALL_CSV.replace("11.25,-4.75,6", "11.25,-4.7x5,6"),
            "b.csv",
        )
        .unwrap_err(),
    );
    assert_eq!((l, c), (5, 7));
    assert!(m.contains("-4.7x5"), "{m}");
    let (_, l, c, _) = syntax_at(
        Terrain::from_csv_str(
            &SMALL_CSV.replace("10.25,-4.25,1", "10.25,-4.25,1,0"),
            "b.csv",
        )
        .unwrap_err(),
    );
    assert_eq!((l, c), (6, 15));
    let (_, l, _, m) = syntax_at(
        Terrain::from_csv_str(
            &SMALL_CSV.replace("10.75,-4.25,2", "10.25,-4.25,2"),
            "b.csv",
        )
        .unwrap_err(),
    );
    assert_eq!(l, 7);
    assert!(m.contains("duplicate"), "{m}");
    let missing = SMALL_CSV.replace("10.75,-4.25,2\n", "");
    assert_eq!(
        Terrain::from_csv_str(&missing, "b.csv").unwrap_err(),
        TerrainError::MissingPoint {
            origin: "b.csv".into(),
            x_m: 10.75,
            y_m: -4.25
        }
    );
    let (_, l, _, m) = syntax_at(
        Terrain::from_csv_str(&SMALL_CSV.replace("10.75,-4.25,2", "10.7,-4.25,2"), "b.csv")
            .unwrap_err(),
    );
    assert_eq!(l, 7);
    assert!(m.contains("off the grid"), "{m}");
}

/// A flat grid with a steep cone (slope ≈ 30°) of base radius `r` at (cx, cy).
fn cone_grid(cx: f64, cy: f64, r: f64) -> Terrain {
    let (n, cs) = (60, 0.5);
    let mut z = Vec::new();
    for row in 0..n {
        for col in 0..n {
            let x = (col as f64 + 0.5) * cs;
            let y = ((n - 1 - row) as f64 + 0.5) * cs;
            z.push(0.6 * (r - (x - cx).hypot(y - cy)).max(0.0));
        }
    }
    Terrain::new(n, n, cs, 0.0, 0.0, z).unwrap()
}

#[test]
fn a_cone_gives_one_obstacle_whose_circle_covers_every_impassable_cell() {
    let g = cone_grid(15.2, 14.7, 3.0);
    let obs = g.obstacles(&TerrainConfig::default()).unwrap();
    assert_eq!(obs.len(), 1);
    let o = &obs[0];
    assert!(
        (o.centre_x_m - 15.2).abs() < 0.3 && (o.centre_y_m - 14.7).abs() < 0.3,
        "{o:?}"
    );
    // The steep side ends at r = 3 m; Horn smears it by about a cell, corners add √2·cs/2.
    assert!(
        o.radius_m > 3.0 && o.radius_m < 3.0 + 0.5 + 0.36,
        "{}",
        o.radius_m
    );
    let half = g.cell_size_m() / 2.0;
    for cell in &o.cells {
        for (dx, dy) in [(-half, -half), (half, -half), (-half, half), (half, half)] {
            let d = (cell.x_m + dx - o.centre_x_m).hypot(cell.y_m + dy - o.centre_y_m);
            assert!(d <= o.radius_m + 1e-9);
        }
    }
}

#[test]
fn case2_fixture_has_one_mound_on_the_first_lane() {
    let text = include_str!("../../../tests/data/case2-terrain.asc");
    let g = Terrain::from_asc_str(text, "case2-terrain.asc").unwrap();
    assert_eq!((g.ncols(), g.nrows(), g.cell_size_m()), (120, 100, 0.5));
    assert_eq!(g.lower_left_corner_m(), (-10.0, -15.0));
    let cfg = TerrainConfig::default();
    let obs = g.obstacles(&cfg).unwrap();
    assert_eq!(obs.len(), 1, "{obs:?}");
    let o = &obs[0];
    assert!(
        (o.centre_x_m - 17.0).abs() < 0.3 && (o.centre_y_m - 0.5).abs() < 0.3,
        "{o:?}"
    );
    assert!(o.radius_m > 3.5 && o.radius_m < 4.2, "{}", o.radius_m);
    // Away from the mound everything is gentle (< 3°).
    let slope = g.slope_map_deg();
    let mut steep_max: f64 = 0.0;
    for r in 0..g.nrows() {
        for c in 0..g.ncols() {
            let (x, y) = g.cell_centre_m(r, c);
            let s = slope[r * g.ncols() + c].unwrap();
            if (x - 17.0).hypot(y - 0.5) > 4.5 {
                assert!(s < 3.0, "({x},{y}) {s}");
            } else if (x - 17.0).hypot(y - 0.5) < 3.0 {
                steep_max = steep_max.max(s);
                assert!(s > 10.0 || (x - 17.0).hypot(y - 0.5) < 0.5, "({x},{y}) {s}");
            }
        }
    }
    assert!(steep_max > 25.0);
}
