//! The route clock and its progress governor: which reference sample a tick tracks.
//!
//! The paper indexes the reference by time: tick k tracks sample k. On a vehicle that is only
//! right while the vehicle keeps up. When it falls behind (its drive's own watchdog stopped it
//! during a CAN outage, a stall, heavy slip) a time-indexed reference runs on, and on resumption
//! the MPC is asked for a catch-up sprint against metres of along-track error, cutting corners
//! on the way. Here the clock still sets the pace (the reference never moves faster than one
//! sample per period, so it never asks for more than the planned speed), but the reference does
//! not advance to a sample the vehicle's estimate is more than `progress_hold_lag_m` behind
//! while it moves at less than half the planned speed (or twice that lag at any speed: see
//! [`behind`]): a time-scaling governor whose rate is 1 or 0 per sample. Samples are the planned ones (no
//! interpolation), so the MPC's window, the status frame's cycle and every recorded cycle keep
//! their meaning; the price is a hold granularity of one sample (v·T).
//!
//! A vehicle that keeps up is never held (its lag stays below the threshold), so the paper's
//! cases run as before; `progress_hold_lag_m = 0` turns the governor off.

use crate::model::Pose;
use std::time::Duration;

/// Route progress in reference samples, advanced by the clock and held by the governor.
#[derive(Debug, Clone, Default)]
pub(crate) struct RouteClock {
    /// Time of cycle 0 of the current run of the clock (moved on every (re)start).
    start: Option<Duration>,
    /// Cycles the governor withheld since `start`.
    held: u64,
    cycle: usize,
    /// When the route last advanced a sample (or the clock last (re)started).
    advanced_at: Option<Duration>,
    stats: ProgressStats,
}

/// What the governor did over a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ProgressStats {
    /// Ticks on which the reference advanced less than the clock said.
    pub held_ticks: u64,
    /// Samples withheld in all (the route's delay against its plan, in periods).
    pub held_cycles: u64,
}

impl RouteClock {
    pub fn cycle(&self) -> usize {
        self.cycle
    }

    pub fn stats(&self) -> ProgressStats {
        self.stats
    }

    /// (Re)starts the clock at the current cycle: the route waits while the vehicle is not
    /// driving.
    pub fn restart(&mut self, now: Duration, period: Duration) {
        self.start = Some(now.saturating_sub(period.mul_f64(self.cycle as f64)));
        self.held = 0;
        self.advanced_at = Some(now);
    }

    /// How long the route has stood at its sample while the clock ran (zero before the first
    /// start): the no-progress watchdog's measure.
    pub fn stalled_for(&self, now: Duration) -> Duration {
        self.advanced_at
            .map_or(Duration::ZERO, |t| now.saturating_sub(t))
    }

    /// Advances towards the cycle the clock says is due, sample by sample, stopping before the
    /// first sample `behind(k)` says the vehicle is too far behind. No-op before the first start.
    pub fn advance(
        &mut self,
        now: Duration,
        period: Duration,
        mut behind: impl FnMut(usize) -> bool,
    ) -> usize {
        let Some(start) = self.start else {
            return self.cycle;
        };
        let elapsed = (now.saturating_sub(start).as_secs_f64() / period.as_secs_f64()).round();
        let due = (elapsed as u64).saturating_sub(self.held) as usize;
        let mut k = self.cycle;
        while k < due && !behind(k + 1) {
            k += 1;
        }
        if k > self.cycle {
            self.advanced_at = Some(now);
        }
        if k < due {
            let withheld = (due - k) as u64;
            self.held += withheld;
            self.stats.held_ticks += 1;
            self.stats.held_cycles += withheld;
        }
        self.cycle = k;
        k
    }
}

/// The governor's test: is `pose` more than `hold_lag_m` behind `sample` along the route, and
/// is that a vehicle falling behind rather than tracking noise? A vehicle moving at less than
/// half the planned speed (`slow`: its drive stopped it, it is accelerating again, it stalls)
/// is held at `hold_lag_m`; one that moves at speed only beyond twice that (heavy slip): a
/// lag of ordinary tracking with a noisy pose (plain MPC on raw INS fixes reaches 0.5 m) must
/// not step a 1 m-spaced reference back. Off (`hold_lag_m = 0`) or without a usable estimate
/// the clock alone decides.
pub(crate) fn behind(pose: Option<&Pose>, sample: &Pose, hold_lag_m: f64, slow: bool) -> bool {
    match pose {
        Some(p) if hold_lag_m > 0.0 && p.is_finite() => {
            let lag = -p.along_cross_error(sample).0;
            lag > hold_lag_m && (slow || lag > 2.0 * hold_lag_m)
        }
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: Duration = Duration::from_secs(1);

    fn at(s: f64) -> Duration {
        Duration::from_secs_f64(s)
    }

    #[test]
    fn without_a_lag_the_clock_alone_decides() {
        let mut c = RouteClock::default();
        assert_eq!(c.advance(at(5.0), T, |_| false), 0, "not started");
        c.restart(at(10.0), T);
        for k in 0..20 {
            assert_eq!(c.advance(at(10.0 + k as f64), T, |_| false), k);
        }
        // A missed tick: the clock jumps two samples when the vehicle kept up.
        assert_eq!(c.advance(at(31.0), T, |_| false), 21);
        assert_eq!(c.stats(), ProgressStats::default());
    }

    #[test]
    fn a_vehicle_that_stops_is_waited_for_and_the_pace_never_exceeds_the_clock() {
        // The vehicle is at sample 5 from t = 5 s to t = 12 s (its drive stopped it), then
        // moves one sample per period again.
        let mut c = RouteClock::default();
        c.restart(at(0.0), T);
        let pos = |t: f64| {
            if t < 5.0 {
                t
            } else if t < 12.0 {
                5.0
            } else {
                t - 7.0
            }
        };
        let mut prev = 0;
        for tick in 1..=30 {
            let t = tick as f64;
            let k = c.advance(at(t), T, |k| pos(t) < k as f64 - 0.5);
            assert!(
                k <= prev + 1,
                "never more than one sample per period: {prev} -> {k}"
            );
            assert!(
                (pos(t) - k as f64).abs() <= 0.5 + 1e-9,
                "t {t}: sample {k}, vehicle {}",
                pos(t)
            );
            prev = k;
        }
        assert_eq!(prev, 23);
        assert_eq!(c.stats().held_cycles, 7);
        assert_eq!(c.stats().held_ticks, 7);
    }

    #[test]
    fn a_held_route_counts_its_standstill_and_an_advance_or_restart_ends_it() {
        let mut c = RouteClock::default();
        assert_eq!(c.stalled_for(at(50.0)), Duration::ZERO, "not started");
        c.restart(at(0.0), T);
        c.advance(at(3.0), T, |_| false);
        assert_eq!(c.stalled_for(at(3.0)), Duration::ZERO);
        for t in 4..=20 {
            c.advance(at(t as f64), T, |_| true);
        }
        assert_eq!(c.cycle(), 3);
        assert_eq!(c.stalled_for(at(20.0)), Duration::from_secs(17));
        c.advance(at(21.0), T, |_| false);
        assert_eq!(c.stalled_for(at(21.0)), Duration::ZERO);
        c.advance(at(30.0), T, |_| true);
        c.restart(at(40.0), T);
        assert_eq!(c.stalled_for(at(41.0)), Duration::from_secs(1));
    }

    #[test]
    fn restart_resumes_where_the_route_stopped() {
        let mut c = RouteClock::default();
        c.restart(at(0.0), T);
        c.advance(at(4.0), T, |k| k > 3);
        assert_eq!(c.cycle(), 3);
        c.restart(at(100.0), T);
        assert_eq!(c.advance(at(100.0), T, |_| false), 3);
        assert_eq!(c.advance(at(102.0), T, |_| false), 5);
    }

    #[test]
    fn behind_measures_along_the_sample_heading() {
        let sample = Pose::new(10.0, 0.0, 0.0);
        let lagging = Pose::new(9.2, 3.0, 0.0);
        assert!(behind(Some(&lagging), &sample, 0.5, true));
        assert!(
            !behind(Some(&lagging), &sample, 0.5, false),
            "moving at speed: noise"
        );
        assert!(!behind(Some(&lagging), &sample, 0.9, true));
        assert!(!behind(Some(&lagging), &sample, 0.0, true), "off");
        assert!(!behind(None, &sample, 0.5, true));
        assert!(!behind(
            Some(&Pose::new(f64::NAN, 0.0, 0.0)),
            &sample,
            0.5,
            true
        ));
        let ahead = Pose::new(11.0, 0.0, 0.0);
        assert!(!behind(Some(&ahead), &sample, 0.5, true));
        let slipping = Pose::new(8.9, 0.0, 0.0);
        assert!(
            behind(Some(&slipping), &sample, 0.5, false),
            "beyond twice the lag"
        );
        let north = Pose::new(0.0, 10.0, std::f64::consts::FRAC_PI_2);
        assert!(behind(Some(&Pose::new(0.0, 9.0, 0.3)), &north, 0.5, true));
    }
}
