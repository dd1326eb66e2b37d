//! A small rate limiter for log lines that can flood (one warning per rejected CAN frame, per
//! dropped send): at most one line per interval, and the line that is let through carries how
//! many were suppressed since the last one. Time is passed in, so it is pure and testable.

use std::sync::Mutex;
use std::time::Duration;

/// Lets one event through per `interval`; counts the rest.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RateLimiter {
    interval: Duration,
    last: Option<Duration>,
    suppressed: u64,
}

impl RateLimiter {
    pub const fn new(interval: Duration) -> Self {
        Self {
            interval,
            last: None,
            suppressed: 0,
        }
    }

    /// `Some(n)` if an event at `now` may be logged, `n` being the events suppressed since the
    /// last one let through; `None` (and counted) otherwise. The first event always passes. A
    /// clock that steps backwards restarts the interval rather than muting the limiter.
    pub fn check(&mut self, now: Duration) -> Option<u64> {
        let due = match self.last {
            None => true,
            Some(last) => now < last || now - last >= self.interval,
        };
        if due {
            self.last = Some(now);
            Some(std::mem::take(&mut self.suppressed))
        } else {
            self.suppressed = self.suppressed.saturating_add(1);
            None
        }
    }

    /// Events suppressed since the last one let through.
    pub fn suppressed(&self) -> u64 {
        self.suppressed
    }
}

/// A [`RateLimiter`] usable from `&self` methods (e.g. the codec's `decode`). A poisoned lock
/// lets the event through: losing a log line is worse than an extra one.
#[derive(Debug)]
pub struct SharedRateLimiter(Mutex<RateLimiter>);

impl SharedRateLimiter {
    pub const fn new(interval: Duration) -> Self {
        Self(Mutex::new(RateLimiter::new(interval)))
    }

    pub fn check(&self, now: Duration) -> Option<u64> {
        match self.0.lock() {
            Ok(mut l) => l.check(now),
            Err(_) => Some(0),
        }
    }
}

impl Default for SharedRateLimiter {
    fn default() -> Self {
        Self::new(FRAME_WARN_INTERVAL)
    }
}

/// For counters without a clock: true at counts 1, 2, 4, 8, … (log lines grow logarithmically
/// with the count, and each says how many there have been).
pub fn power_of_two_due(count: u64) -> bool {
    count.is_power_of_two()
}

/// Interval of the limiters on per-frame warnings.
pub const FRAME_WARN_INTERVAL: Duration = Duration::from_secs(10);

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn one_event_per_interval_and_the_suppressed_count_is_reported() {
        let mut l = RateLimiter::new(ms(1000));
        assert_eq!(l.check(ms(0)), Some(0));
        // A flood of 50 events in the next second: none passes.
        for i in 1..=50 {
            assert_eq!(l.check(ms(i * 19)), None, "event {i}");
        }
        assert_eq!(l.suppressed(), 50);
        assert_eq!(
            l.check(ms(1000)),
            Some(50),
            "the next line says how many were muted"
        );
        assert_eq!(l.check(ms(1500)), None);
        assert_eq!(l.check(ms(2000)), Some(1));
        assert_eq!(l.check(ms(9000)), Some(0));
    }

    #[test]
    fn a_backward_clock_does_not_mute_the_limiter() {
        let mut l = RateLimiter::new(ms(1000));
        assert_eq!(l.check(ms(5000)), Some(0));
        assert_eq!(l.check(ms(100)), Some(0));
        assert_eq!(l.check(ms(200)), None);
    }

    #[test]
    fn power_of_two_counts_log_logarithmically() {
        let due: Vec<u64> = (1..=100).filter(|&c| power_of_two_due(c)).collect();
        assert_eq!(due, vec![1, 2, 4, 8, 16, 32, 64]);
        assert!(!power_of_two_due(0));
    }

    #[test]
    fn shared_limiter_behaves_the_same() {
        let l = SharedRateLimiter::new(ms(10));
        assert_eq!(l.check(ms(0)), Some(0));
        assert_eq!(l.check(ms(5)), None);
        assert_eq!(l.check(ms(10)), Some(1));
    }
}
