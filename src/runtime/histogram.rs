//! A fixed-memory streaming latency histogram: log-spaced bins from 1 µs to 100 s, so a run of
//! any length keeps its p50/p99/max in the same 4 KiB (the latency vectors it replaces grew by
//! 48 bytes per tick: ~100 MB over a month at 10 Hz).

use crate::runtime::stats::Percentiles;
use std::time::Duration;

/// Bins per decade: adjacent bin edges differ by 10^(1/64) ≈ 3.7 %, so a reported quantile is
/// within ±1.8 % (half a bin, geometric) of the sample at its rank.
pub const BINS_PER_DECADE: usize = 64;
/// Decades above 1 µs covered (1 µs .. 100 s); faster samples count in the first bin, slower
/// ones in the last.
const DECADES: usize = 8;
const BINS: usize = BINS_PER_DECADE * DECADES;

/// Ratio of a bin's upper edge to its lower edge.
pub fn bin_ratio() -> f64 {
    10f64.powf(1.0 / BINS_PER_DECADE as f64)
}

/// Streaming histogram of durations (microsecond resolution of the edges, exact max and mean).
#[derive(Debug, Clone, PartialEq)]
pub struct LatencyHistogram {
    counts: Box<[u64; BINS]>,
    n: u64,
    sum_us: f64,
    min_us: f64,
    max_us: f64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHistogram {
    pub fn new() -> Self {
        Self {
            counts: Box::new([0; BINS]),
            n: 0,
            sum_us: 0.0,
            min_us: f64::INFINITY,
            max_us: 0.0,
        }
    }

    fn bin_of(us: f64) -> usize {
        if us.is_nan() || us < 1.0 {
            return 0;
        }
        let i = (us.log10() * BINS_PER_DECADE as f64).floor();
        if i >= (BINS - 1) as f64 {
            BINS - 1
        } else {
            i as usize
        }
    }

    /// Lower edge of bin `i`, µs.
    fn lower_us(i: usize) -> f64 {
        10f64.powf(i as f64 / BINS_PER_DECADE as f64)
    }

    pub fn record(&mut self, d: Duration) {
        let us = d.as_secs_f64() * 1e6;
        self.counts[Self::bin_of(us)] += 1;
        self.n += 1;
        self.sum_us += us;
        self.min_us = self.min_us.min(us);
        self.max_us = self.max_us.max(us);
    }

    pub fn count(&self) -> u64 {
        self.n
    }

    /// The sample at nearest rank ⌈q·n⌉ (q in 0..=1), as the geometric middle of its bin clamped
    /// to the exact min and max; 0 when empty.
    pub fn quantile_us(&self, q: f64) -> f64 {
        if self.n == 0 {
            return 0.0;
        }
        let q = if q.is_finite() {
            q.clamp(0.0, 1.0)
        } else {
            1.0
        };
        let rank = ((q * self.n as f64).ceil() as u64).clamp(1, self.n);
        let mut seen = 0u64;
        for (i, c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                let mid = if i == 0 {
                    self.min_us
                } else if i == BINS - 1 {
                    self.max_us
                } else {
                    Self::lower_us(i) * bin_ratio().sqrt()
                };
                return mid.clamp(self.min_us, self.max_us);
            }
        }
        self.max_us
    }

    /// The summary the run prints.
    pub fn percentiles(&self) -> Percentiles {
        if self.n == 0 {
            return Percentiles::default();
        }
        Percentiles {
            n: usize::try_from(self.n).unwrap_or(usize::MAX),
            p50_us: self.quantile_us(0.5),
            p99_us: self.quantile_us(0.99),
            max_us: self.max_us,
            mean_us: self.sum_us / self.n as f64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn exact(sorted: &[f64], q: f64) -> f64 {
        let n = sorted.len();
        let rank = ((q * n as f64).ceil() as usize).clamp(1, n);
        sorted[rank - 1]
    }

    #[test]
    fn empty_and_single_samples() {
        let mut h = LatencyHistogram::new();
        assert_eq!(h.percentiles(), Percentiles::default());
        h.record(Duration::from_micros(1234));
        let p = h.percentiles();
        assert_eq!(p.n, 1);
        assert_eq!(
            (p.p50_us, p.p99_us, p.max_us, p.mean_us),
            (1234.0, 1234.0, 1234.0, 1234.0)
        );
    }

    /// The "4 KiB" of the module comment. That it stays 4 KiB whatever the run length (no
    /// allocation per sample) is `tests/histogram_no_alloc.rs`, with a counting allocator.
    #[test]
    fn the_bins_take_4_kib() {
        assert_eq!(
            std::mem::size_of_val(&*LatencyHistogram::new().counts),
            4096
        );
    }

    #[test]
    fn out_of_range_samples_land_in_the_end_bins() {
        let mut h = LatencyHistogram::new();
        h.record(Duration::ZERO);
        h.record(Duration::from_secs(1000));
        assert_eq!(h.quantile_us(0.5), 0.0);
        assert_eq!(h.quantile_us(1.0), 1e9);
    }

    proptest! {
        #[test]
        fn quantiles_match_the_exact_ones_within_the_bin_resolution(
            us in proptest::collection::vec(1.0f64..5e7, 1..2000),
        ) {
            let mut h = LatencyHistogram::new();
            for &x in &us {
                h.record(Duration::from_secs_f64(x / 1e6));
            }
            let mut sorted: Vec<f64> = us.iter().map(|&x| Duration::from_secs_f64(x / 1e6).as_secs_f64() * 1e6).collect();
            sorted.sort_by(f64::total_cmp);
            let half = bin_ratio().sqrt() * (1.0 + 1e-9);
            for q in [0.0, 0.1, 0.5, 0.9, 0.99, 1.0] {
                let (e, t) = (h.quantile_us(q), exact(&sorted, q));
                prop_assert!(e / t <= half && t / e <= half, "q {q}: {e} vs exact {t}");
            }
            let p = h.percentiles();
            prop_assert_eq!(p.max_us, sorted[sorted.len() - 1]);
            let mean = sorted.iter().sum::<f64>() / sorted.len() as f64;
            prop_assert!((p.mean_us - mean).abs() <= 1e-9 * mean);
        }
    }
}
