//! The wall clocks of the edge: [`MonotonicClock`] (the host's monotonic time, for measuring
//! compute time) and [`ScaledClock`], the runtime's injected clock: tokio's monotonic time,
//! optionally scaled (`--time-scale K` runs the whole loop K times faster than real time), and
//! the conversion of kernel receive timestamps onto it.
//!
//! `ScaledClock` is built on `tokio::time::Instant`, so in tests with paused tokio time it is
//! virtual and fully deterministic; in production it is the host's monotonic clock.

use crate::node::clock::Clock;
use std::time::{Duration, SystemTime};
use tokio::time::Instant;

/// The host's monotonic clock, epoch at construction.
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    epoch: std::time::Instant,
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self {
            epoch: std::time::Instant::now(),
        }
    }
}

impl Clock for MonotonicClock {
    fn now(&self) -> Duration {
        self.epoch.elapsed()
    }
}

/// Time since construction × `scale`.
#[derive(Debug, Clone, Copy)]
pub struct ScaledClock {
    epoch: Instant,
    scale: f64,
}

impl ScaledClock {
    /// `scale` must be finite and > 0 (checked by the callers' configs); anything else is
    /// treated as 1.
    pub fn new(scale: f64) -> Self {
        Self {
            epoch: Instant::now(),
            scale: if scale.is_finite() && scale > 0.0 {
                scale
            } else {
                1.0
            },
        }
    }

    pub fn scale(&self) -> f64 {
        self.scale
    }

    /// A span of clock time as wall time.
    pub fn to_wall(&self, d: Duration) -> Duration {
        d.div_f64(self.scale)
    }

    /// A span of wall time as clock time.
    pub fn from_wall(&self, d: Duration) -> Duration {
        d.mul_f64(self.scale)
    }

    /// The clock time of a kernel receive stamp (wall clock): now minus the frame's (scaled)
    /// time in the socket queue. A stamp from the future (a wall-clock step) counts as now.
    pub fn from_kernel(&self, stamp: SystemTime) -> Duration {
        let queued = SystemTime::now()
            .duration_since(stamp)
            .unwrap_or(Duration::ZERO);
        self.now().saturating_sub(self.from_wall(queued))
    }
}

/// Kernel receive stamps onto a [`ScaledClock`] without reading a clock per frame: one pair of
/// (wall, clock) readings, taken at each tick, converts every stamp of the frames that follow
/// (a clock read is a system call where there is no vDSO, ~0.1 ms in the project's emulated
/// test guest, and frames come by the hundred per second). A stamp outside the window the pair
/// is good for — more than `window` (wall) after it, or more than 1 s before it: a frame late
/// by a stalled loop, or a step of the wall clock — re-reads the pair first, so it maps as
/// [`ScaledClock::from_kernel`] does.
#[derive(Debug, Clone, Copy)]
pub struct KernelTimeMap {
    wall: SystemTime,
    clock: Duration,
    window: Duration,
}

impl KernelTimeMap {
    /// A map read now, good for stamps up to `window` (wall) after it (a tick's wall period).
    pub fn new(clock: &ScaledClock, window: Duration) -> Self {
        Self {
            wall: SystemTime::now(),
            clock: clock.now(),
            window,
        }
    }

    /// Re-reads the pair (at a tick).
    pub fn refresh(&mut self, clock: &ScaledClock) {
        self.wall = SystemTime::now();
        self.clock = clock.now();
    }

    /// The clock time of a kernel receive stamp.
    pub fn to_clock(&mut self, clock: &ScaledClock, stamp: SystemTime) -> Duration {
        match stamp.duration_since(self.wall) {
            Ok(after) if after <= self.window => self.clock + clock.from_wall(after),
            Err(e) if e.duration() <= Duration::from_secs(1) => {
                self.clock.saturating_sub(clock.from_wall(e.duration()))
            }
            _ => {
                self.refresh(clock);
                clock.from_kernel(stamp)
            }
        }
    }
}

impl Clock for ScaledClock {
    fn now(&self) -> Duration {
        self.from_wall(self.epoch.elapsed())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(flavor = "current_thread", start_paused = true)]
    async fn scaled_clock_runs_k_times_faster_on_paused_time() {
        let c = ScaledClock::new(10.0);
        assert_eq!(c.now(), Duration::ZERO);
        tokio::time::advance(Duration::from_millis(100)).await;
        assert_eq!(c.now(), Duration::from_secs(1));
        assert_eq!(
            c.to_wall(Duration::from_secs(1)),
            Duration::from_millis(100)
        );
        assert_eq!(ScaledClock::new(f64::NAN).scale(), 1.0);
        assert_eq!(ScaledClock::new(-2.0).scale(), 1.0);
    }

    #[tokio::test(flavor = "current_thread", start_paused = true)]
    async fn kernel_stamps_map_to_now_minus_the_queue_time() {
        let c = ScaledClock::new(2.0);
        tokio::time::advance(Duration::from_secs(5)).await;
        let now = c.now();
        // A frame stamped 100 ms (wall) ago sat 200 ms of clock time in the queue.
        let t = c.from_kernel(SystemTime::now() - Duration::from_millis(100));
        let queued = now.saturating_sub(t);
        assert!(
            queued >= Duration::from_millis(199) && queued <= Duration::from_millis(201),
            "{queued:?}"
        );
        let future = c.from_kernel(SystemTime::now() + Duration::from_secs(1));
        assert_eq!(future, c.now());
    }
}

#[cfg(test)]
mod map_tests {
    use super::*;

    #[tokio::test(flavor = "current_thread", start_paused = true)]
    async fn the_map_converts_like_from_kernel_and_rereads_outside_its_window() {
        let c = ScaledClock::new(10.0);
        tokio::time::advance(Duration::from_secs(3)).await;
        let mut m = KernelTimeMap::new(&c, Duration::from_millis(100));
        let w = SystemTime::now();
        // 20 ms (wall) before the map: 200 ms of clock before it
        let t = m.to_clock(&c, w - Duration::from_millis(20));
        let d = c.now().saturating_sub(t);
        assert!(
            (Duration::from_millis(199)..=Duration::from_millis(201)).contains(&d),
            "{d:?}"
        );
        // 50 ms after the map (a frame between two ticks): 500 ms of clock after it
        let t = m.to_clock(&c, w + Duration::from_millis(50));
        let d = t.saturating_sub(c.now());
        assert!(
            (Duration::from_millis(499)..=Duration::from_millis(501)).contains(&d),
            "{d:?}"
        );
        // a wall step an hour ahead: re-read, counts as now (as from_kernel)
        assert_eq!(m.to_clock(&c, w + Duration::from_secs(3600)), c.now());
        // an hour back: re-read, an hour before now (the core holds it at its last tick)
        let back = m.to_clock(&c, SystemTime::now() - Duration::from_secs(3600));
        assert_eq!(back, Duration::ZERO);
    }
}

#[cfg(test)]
mod monotonic_tests {
    use super::*;

    #[test]
    fn monotonic_clock_does_not_go_back() {
        let c = MonotonicClock::default();
        let a = c.now();
        let b = c.now();
        assert!(b >= a);
    }
}
