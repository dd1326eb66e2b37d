//! Run statistics of the CAN runtime: latency percentiles and the control-tick deadline monitor
//! (pure: durations in, counts out).

use crate::metrics::percentile_sorted;
use crate::wire::frame::CodecStats;
use serde::Serialize;
use std::time::Duration;

/// Percentiles of a latency sample, microseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Percentiles {
    pub n: usize,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    pub mean_us: f64,
}

impl Percentiles {
    pub fn of(samples: &[Duration]) -> Self {
        if samples.is_empty() {
            return Self::default();
        }
        let mut us: Vec<f64> = samples.iter().map(|d| d.as_secs_f64() * 1e6).collect();
        us.sort_by(f64::total_cmp);
        Self {
            n: us.len(),
            p50_us: percentile_sorted(&us, 50.0),
            p99_us: percentile_sorted(&us, 99.0),
            max_us: us.last().copied().unwrap_or(0.0),
            mean_us: us.iter().sum::<f64>() / us.len() as f64,
        }
    }
}

/// Deadline accounting of the control tick, in wall time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeadlineMonitor {
    period: Duration,
    deadline: Duration,
    stats: DeadlineStats,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct DeadlineStats {
    /// Ticks whose setpoint left later than `deadline` after the tick was due.
    pub overruns: u64,
    /// Whole periods skipped because a tick started more than a period late.
    pub missed_ticks: u64,
    pub worst_us: f64,
    pub deadline_us: f64,
}

impl DeadlineMonitor {
    /// `fraction` of the wall period is the deadline (clamped to 0.05..=1).
    pub fn new(period: Duration, fraction: f64) -> Self {
        let f = if fraction.is_finite() {
            fraction.clamp(0.05, 1.0)
        } else {
            1.0
        };
        let deadline = period.mul_f64(f);
        Self {
            period,
            deadline,
            stats: DeadlineStats {
                deadline_us: deadline.as_secs_f64() * 1e6,
                ..DeadlineStats::default()
            },
        }
    }

    /// One tick: `started` and `finished` (setpoint handed to the socket) measured from the
    /// moment the tick was due. Returns true on an overrun.
    pub fn record(&mut self, started: Duration, finished: Duration) -> bool {
        if !self.period.is_zero() && started >= self.period {
            let missed = (started.as_nanos() / self.period.as_nanos()) as u64;
            self.stats.missed_ticks += missed;
        }
        let us = finished.as_secs_f64() * 1e6;
        self.stats.worst_us = self.stats.worst_us.max(us);
        let over = finished > self.deadline;
        if over {
            self.stats.overruns += 1;
            if self.stats.overruns.is_power_of_two() {
                tracing::warn!(
                    late_us = us,
                    deadline_us = self.stats.deadline_us,
                    overruns = self.stats.overruns,
                    "control tick overran its deadline"
                );
            }
        }
        over
    }

    pub fn stats(&self) -> DeadlineStats {
        self.stats
    }
}

/// [`CodecStats`] for JSON.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct CodecCounts {
    pub decoded: u64,
    pub unknown_id: u64,
    pub wrong_dlc: u64,
    pub bad_crc: u64,
    pub out_of_range: u64,
    pub other: u64,
    pub before_epoch: u64,
    pub encode_rejected: u64,
}

impl From<CodecStats> for CodecCounts {
    fn from(s: CodecStats) -> Self {
        Self {
            decoded: s.decoded,
            unknown_id: s.unknown_id,
            wrong_dlc: s.wrong_dlc,
            bad_crc: s.bad_crc,
            out_of_range: s.out_of_range,
            other: s.other,
            before_epoch: s.before_epoch,
            encode_rejected: s.encode_rejected,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(x: u64) -> Duration {
        Duration::from_millis(x)
    }

    #[test]
    fn percentiles_of_a_known_sample() {
        let s: Vec<Duration> = (1..=100).map(Duration::from_micros).collect();
        let p = Percentiles::of(&s);
        assert_eq!(p.n, 100);
        assert!((p.p50_us - 50.5).abs() < 1e-6, "{p:?}");
        assert!((p.p99_us - 99.01).abs() < 1e-6, "{p:?}");
        assert_eq!(p.max_us, 100.0);
        assert_eq!(Percentiles::of(&[]), Percentiles::default());
    }

    #[test]
    fn deadline_monitor_counts_overruns_and_missed_ticks() {
        let mut d = DeadlineMonitor::new(ms(100), 0.8);
        assert!(!d.record(ms(1), ms(5)));
        assert!(d.record(ms(2), ms(85)), "85 ms > 80 ms deadline");
        assert!(d.record(ms(250), ms(260)), "started 2.5 periods late");
        let s = d.stats();
        assert_eq!((s.overruns, s.missed_ticks), (2, 2));
        assert_eq!(s.worst_us, 260_000.0);
        assert_eq!(s.deadline_us, 80_000.0);
    }
}
