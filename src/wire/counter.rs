//! Receiver-side rolling-counter check for MotorSetpoint (at the drive): rejects repeated,
//! stale and jumping counters. Surface commands carry a freshness value instead (`crate::auth`).

use crate::wire::frame::FrameError;

pub(crate) fn check_counter(counter: u8) -> Result<(), FrameError> {
    if counter > CounterGuard::MAX_COUNTER {
        return Err(FrameError::CounterOutOfRange { counter });
    }
    Ok(())
}

/// Receiver-side check of one sender's 4-bit rolling counter (one guard per protected message).
///
/// The step `d = (counter − last) mod 16` decides: `d = 0` is a repeat; `1 ≤ d ≤ max_delta` is
/// accepted (`d > 1` means frames were lost, tolerated up to `max_delta − 1`); `d ≥ 8` went
/// backwards (a stale, delayed or replayed frame); anything between is a jump. A rejected
/// (non-repeat) counter becomes the new reference, so a restarted sender is accepted again from
/// its second frame and a single reordered frame costs at most one following frame. The first
/// frame after construction or [`CounterGuard::reset`] is accepted. Timeouts are the safety
/// layer's job (this type has no clock).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CounterGuard {
    last: Option<u8>,
    max_delta: u8,
    stats: CounterStats,
}

/// Outcomes counted by a [`CounterGuard`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CounterStats {
    pub accepted: u64,
    /// Accepted frames that showed lost frames before them (`d > 1`), and how many were lost.
    pub gaps: u64,
    pub lost: u64,
    pub repeated: u64,
    pub stale: u64,
    pub jumped: u64,
}

impl Default for CounterGuard {
    /// `max_delta = 2`: one lost frame in a row is tolerated.
    fn default() -> Self {
        Self {
            last: None,
            max_delta: 2,
            stats: CounterStats::default(),
        }
    }
}

impl CounterGuard {
    pub const MAX_COUNTER: u8 = 15;
    const MODULUS: u8 = 16;

    /// `max_delta` in 1..=7 (8 and above would make "backwards" ambiguous).
    pub fn new(max_delta: u8) -> Result<Self, FrameError> {
        if !(1..=7).contains(&max_delta) {
            return Err(FrameError::BadMaxDelta { max_delta });
        }
        Ok(Self {
            max_delta,
            ..Self::default()
        })
    }

    pub fn check(&mut self, counter: u8) -> Result<(), FrameError> {
        check_counter(counter)?;
        let Some(last) = self.last else {
            self.last = Some(counter);
            self.stats.accepted += 1;
            return Ok(());
        };
        let d = (counter + Self::MODULUS - last) % Self::MODULUS;
        let verdict = if d == 0 {
            self.stats.repeated += 1;
            Err(FrameError::CounterRepeated { counter })
        } else if d <= self.max_delta {
            self.stats.accepted += 1;
            if d > 1 {
                self.stats.gaps += 1;
                self.stats.lost += u64::from(d - 1);
            }
            Ok(())
        } else if d >= Self::MODULUS / 2 {
            self.stats.stale += 1;
            Err(FrameError::CounterStale { last, got: counter })
        } else {
            self.stats.jumped += 1;
            Err(FrameError::CounterJump {
                last,
                got: counter,
                max_delta: self.max_delta,
            })
        };
        self.last = Some(counter);
        if let Err(e) = &verdict {
            let rejected = self.stats.repeated + self.stats.stale + self.stats.jumped;
            if crate::ratelimit::power_of_two_due(rejected) {
                tracing::warn!(error = %e, rejected, "rejected rolling counter");
            }
        }
        verdict
    }

    /// Forget the reference (e.g. after a link timeout): the next counter is accepted.
    pub fn reset(&mut self) {
        self.last = None;
    }

    pub fn last(&self) -> Option<u8> {
        self.last
    }

    pub fn stats(&self) -> CounterStats {
        self.stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn counter_guard_accepts_wrap_and_rejects_repeats_and_stale() {
        let mut g = CounterGuard::default();
        for k in 10..=15 {
            assert_eq!(g.check(k), Ok(()));
        }
        assert_eq!(g.check(0), Ok(()), "wrap 15 -> 0");
        assert_eq!(g.check(1), Ok(()));
        assert_eq!(g.check(1), Err(FrameError::CounterRepeated { counter: 1 }));
        assert_eq!(
            g.check(0),
            Err(FrameError::CounterStale { last: 1, got: 0 })
        );
        assert_eq!(g.check(1), Ok(()), "resynchronised on the rejected 0");
        assert_eq!(
            g.check(3),
            Ok(()),
            "one lost frame tolerated with max_delta 2"
        );
        assert_eq!(
            g.check(6),
            Err(FrameError::CounterJump {
                last: 3,
                got: 6,
                max_delta: 2
            })
        );
        assert_eq!(g.check(7), Ok(()));
        assert_eq!(
            g.check(16),
            Err(FrameError::CounterOutOfRange { counter: 16 })
        );
        let st = g.stats();
        assert_eq!(
            (
                st.accepted,
                st.repeated,
                st.stale,
                st.jumped,
                st.gaps,
                st.lost
            ),
            (11, 1, 1, 1, 1, 1)
        );
        g.reset();
        assert_eq!(g.check(7), Ok(()), "first after reset is accepted");
        assert_eq!(
            CounterGuard::new(0),
            Err(FrameError::BadMaxDelta { max_delta: 0 })
        );
        assert_eq!(
            CounterGuard::new(8),
            Err(FrameError::BadMaxDelta { max_delta: 8 })
        );
    }

    #[test]
    fn restarted_sender_costs_one_frame() {
        let mut g = CounterGuard::new(1).expect("valid");
        for k in 0..=9 {
            assert_eq!(g.check(k), Ok(()));
        }
        // Sender restarts at 0: 0 is rejected (looks 9 steps back), then 1, 2, ... are accepted.
        assert!(matches!(
            g.check(0),
            Err(FrameError::CounterJump { .. } | FrameError::CounterStale { .. })
        ));
        assert_eq!(g.check(1), Ok(()));
        assert_eq!(g.check(2), Ok(()));
    }

    #[test]
    fn the_reference_is_the_last_counter_seen_and_reset_forgets_it() {
        let mut g = CounterGuard::default();
        assert_eq!(g.last(), None);
        assert_eq!(g.check(5), Ok(()));
        assert_eq!(g.last(), Some(5));
        assert_eq!(g.check(6), Ok(()));
        assert_eq!(g.last(), Some(6));
        // a rejected (non-repeat) counter becomes the reference
        assert!(g.check(12).is_err());
        assert_eq!(g.last(), Some(12));
        assert!(g.check(12).is_err());
        assert_eq!(g.last(), Some(12));
        // out of range: refused before the guard, the reference is kept
        assert!(g.check(16).is_err());
        assert_eq!(g.last(), Some(12));
        g.reset();
        assert_eq!(g.last(), None);
    }

    /// Counts the WARN events delivered while it is the thread's default subscriber.
    struct WarnCounter(std::sync::Arc<std::sync::atomic::AtomicUsize>);

    impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for WarnCounter {
        fn on_event(
            &self,
            event: &tracing::Event<'_>,
            _: tracing_subscriber::layer::Context<'_, S>,
        ) {
            if *event.metadata().level() == tracing::Level::WARN {
                self.0.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
        }
    }

    /// Rejections of every kind count together: a flood is logged at the 1st, 2nd, 4th, 8th …
    /// rejection, not per frame (and not per kind).
    #[test]
    fn rejections_are_logged_at_powers_of_two_of_their_total() {
        use tracing_subscriber::layer::SubscriberExt;
        let count = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let subscriber = tracing_subscriber::registry().with(WarnCounter(count.clone()));
        tracing::subscriber::with_default(subscriber, || {
            let warnings = || count.load(std::sync::atomic::Ordering::Relaxed);
            let mut g = CounterGuard::default();
            assert_eq!(g.check(0), Ok(()));
            // repeat, repeat, stale, repeat, jump, repeat, stale, repeat, jump, jump: 10
            // rejections; which of them log (counting per kind, or a wrong total, logs others)
            let mut logged = Vec::new();
            for (n, k) in [0, 0, 15, 15, 4, 4, 3, 3, 10, 1].into_iter().enumerate() {
                let before = warnings();
                assert!(g.check(k).is_err(), "{k}");
                if warnings() > before {
                    logged.push(n + 1);
                }
            }
            let st = g.stats();
            assert_eq!((st.repeated, st.stale, st.jumped), (5, 2, 3));
            assert_eq!(logged, [1, 2, 4, 8], "rejections that logged");
        });
    }

    proptest! {
        #[test]
        fn counter_guard_properties(start in 0u8..=15, n in 1usize..60, max_delta in 1u8..=7, back in 1u8..=8) {
            let mut g = CounterGuard::new(max_delta).expect("valid");
            let mut k = start;
            for _ in 0..n {
                prop_assert_eq!(g.check(k), Ok(()));
                k = (k + 1) % 16;
            }
            let last = (k + 15) % 16;
            prop_assert_eq!(g.check(last), Err(FrameError::CounterRepeated { counter: last }));
            let old = (last + 16 - back) % 16;
            prop_assert_eq!(g.check(old), Err(FrameError::CounterStale { last, got: old }));
        }
    }
}
