//! Clocks behind a trait, so the same loop runs on wall time (`run`), or measures its compute time
//! (`sim`), or runs on a log's own time (`replay`) — the core never reads a clock itself. The
//! wall-clock implementations are at the edge (`runtime::wall_clock`); here only the trait and a
//! clock that moves when told to.

use std::time::Duration;

/// A monotonic time source.
pub trait Clock {
    /// Time since the clock's epoch.
    fn now(&self) -> Duration;
}

/// A clock that only moves when told to: deterministic tests and time-free runs.
#[derive(Debug, Default)]
pub struct ManualClock {
    now: std::cell::Cell<Duration>,
}

impl ManualClock {
    pub fn advance(&self, by: Duration) {
        self.now.set(self.now.get() + by);
    }
}

impl Clock for ManualClock {
    fn now(&self) -> Duration {
        self.now.get()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manual_clock_moves_only_when_advanced() {
        let c = ManualClock::default();
        assert_eq!(c.now(), Duration::ZERO);
        c.advance(Duration::from_millis(250));
        assert_eq!(c.now(), Duration::from_millis(250));
    }
}
