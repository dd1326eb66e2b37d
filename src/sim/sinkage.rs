//! Spatially patchy sinkage field: seeded value noise over a square lattice, smoothly interpolated.
//!
//! Lattice values come from a hash of (key, cell), not from a stored grid, so the field is
//! unbounded, costs no memory, and is the same wherever and however often it is sampled.

use super::truth::SinkageConfig;
use super::{Stream, stream_rng};
use rand::RngCore;

/// Fraction of track speed lost to sinkage as a function of position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SinkageField {
    key: u64,
    inv_patch_m: f64,
    min_fraction: f64,
    span_fraction: f64,
}

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Quintic fade: C² continuous, so the field and its slope have no kinks at cell edges.
fn fade(t: f64) -> f64 {
    t * t * t * (t * (6.0 * t - 15.0) + 10.0)
}

impl SinkageField {
    /// A field for a validated config, seeded from the run seed.
    pub fn new(cfg: &SinkageConfig, seed: u64) -> Self {
        Self {
            key: stream_rng(seed, Stream::Sinkage).next_u64(),
            inv_patch_m: 1.0 / cfg.patch_length_m,
            min_fraction: cfg.min_fraction,
            span_fraction: cfg.max_fraction - cfg.min_fraction,
        }
    }

    fn lattice(&self, ix: i64, iy: i64) -> f64 {
        let h = splitmix64(splitmix64(self.key ^ ix as u64) ^ iy as u64);
        (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Speed-loss fraction at (x, y), within [min_fraction, max_fraction].
    pub fn fraction_at(&self, x_m: f64, y_m: f64) -> f64 {
        self.fraction_cached(x_m, y_m, &mut CornerCache::default())
    }

    /// As [`Self::fraction_at`], reusing the lattice values of the last cell: a track stays in
    /// one cell for many substeps, so the hashing is done once per cell crossed.
    pub fn fraction_cached(&self, x_m: f64, y_m: f64, cache: &mut CornerCache) -> f64 {
        let gx = x_m * self.inv_patch_m;
        let gy = y_m * self.inv_patch_m;
        if !(gx.is_finite() && gy.is_finite()) {
            return self.min_fraction;
        }
        let (fx, fy) = (gx.floor(), gy.floor());
        let cell = (fx as i64, fy as i64);
        if cache.cell != Some(cell) {
            let (ix, iy) = cell;
            cache.corners = [
                self.lattice(ix, iy),
                self.lattice(ix.wrapping_add(1), iy),
                self.lattice(ix, iy.wrapping_add(1)),
                self.lattice(ix.wrapping_add(1), iy.wrapping_add(1)),
            ];
            cache.cell = Some(cell);
        }
        let [v00, v10, v01, v11] = cache.corners;
        let (tx, ty) = (fade(gx - fx), fade(gy - fy));
        let a = v00 + tx * (v10 - v00);
        let b = v01 + tx * (v11 - v01);
        let n = (a + ty * (b - a)).clamp(0.0, 1.0);
        self.min_fraction + self.span_fraction * n
    }
}

/// The lattice values of the cell a probe was last in.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CornerCache {
    cell: Option<(i64, i64)>,
    corners: [f64; 4],
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn field_stays_in_range_is_patchy_and_smooth() {
        let f = SinkageField::new(&SinkageConfig::default(), 11);
        let (mut lo, mut hi, mut sum) = (1.0f64, 0.0f64, 0.0);
        let n = 200 * 200;
        let mut max_step = 0.0f64;
        for i in 0..200 {
            for j in 0..200 {
                let (x, y) = (i as f64 * 2.5 - 250.0, j as f64 * 2.5 - 250.0);
                let s = f.fraction_at(x, y);
                lo = lo.min(s);
                hi = hi.max(s);
                sum += s;
                max_step = max_step.max((f.fraction_at(x + 0.1, y) - s).abs());
            }
        }
        assert!(lo >= 0.0 && hi <= 0.05);
        // Patchy: the field actually spans most of its range over 500 m × 500 m.
        assert!(lo < 0.01 && hi > 0.04, "lo {lo} hi {hi}");
        let mean = sum / n as f64;
        assert!((mean - 0.025).abs() < 0.004, "mean {mean}");
        // Slowly varying: 0.1 m moves the fraction by far less than the 5 % span.
        assert!(max_step < 0.0015, "max step {max_step}");
    }

    #[test]
    fn field_depends_on_seed_only() {
        let a = SinkageField::new(&SinkageConfig::default(), 1);
        let b = SinkageField::new(&SinkageConfig::default(), 1);
        let c = SinkageField::new(&SinkageConfig::default(), 2);
        assert_eq!(a.fraction_at(13.0, -7.0), b.fraction_at(13.0, -7.0));
        assert_ne!(a.fraction_at(13.0, -7.0), c.fraction_at(13.0, -7.0));
        assert_eq!(a.fraction_at(f64::NAN, 0.0), 0.0);
    }

    #[test]
    fn cached_lookup_equals_direct_lookup() {
        let f = SinkageField::new(&SinkageConfig::default(), 4);
        let mut cache = CornerCache::default();
        for k in 0..5000 {
            let t = k as f64 * 0.037;
            let (x, y) = (t * 3.0 - 200.0, 40.0 * (0.01 * t).sin());
            assert_eq!(f.fraction_cached(x, y, &mut cache), f.fraction_at(x, y));
        }
    }
}
