//! Setpoint acknowledgement: the drive has no acknowledge frame on this bus, so its track
//! encoders are the acknowledgement. While driving, a measured wheel speed that stays further
//! than the tolerance from the setpoint commanded on the previous tick for the timeout means
//! the drive is not following (stalled, ignoring the bus, or a different node commanding it).

use crate::safety::SafetyConfig;
use std::time::Duration;

pub(crate) struct DriveAck {
    tolerance_rad_s: f64,
    timeout: Option<Duration>,
    /// Motor setpoints sent on the previous tick while driving.
    commanded: Option<[f64; 2]>,
    diverging_since: Option<Duration>,
    /// Ticks on which the drive was found not following (each one a stop).
    pub trips: u64,
}

impl DriveAck {
    pub fn new(cfg: &SafetyConfig) -> Self {
        Self {
            tolerance_rad_s: cfg.drive_ack_tolerance_rad_s,
            timeout: (cfg.drive_ack_timeout_s > 0.0)
                .then(|| Duration::from_secs_f64(cfg.drive_ack_timeout_s.max(0.0))),
            commanded: None,
            diverging_since: None,
            trips: 0,
        }
    }

    /// At a tick `now`: true when the drive has been off its setpoint for the timeout.
    /// `measured` are the latest encoder wheel speeds.
    pub fn check(&mut self, now: Duration, driving: bool, measured: [Option<f64>; 2]) -> bool {
        let (Some(limit), true, Some(cmd), [Some(l), Some(r)]) =
            (self.timeout, driving, self.commanded, measured)
        else {
            self.diverging_since = None;
            return false;
        };
        let off = (cmd[0] - l).abs().max((cmd[1] - r).abs());
        if off <= self.tolerance_rad_s {
            self.diverging_since = None;
            return false;
        }
        let since = *self.diverging_since.get_or_insert(now);
        if now.saturating_sub(since) >= limit {
            self.trips += 1;
            tracing::error!(
                off_rad_s = off,
                commanded = ?cmd,
                measured = ?[l, r],
                "drive not following its setpoints: fast stop"
            );
            self.diverging_since = None;
            return true;
        }
        false
    }

    /// The setpoints this tick sent (`None` when not driving: nothing to acknowledge).
    pub fn sent(&mut self, setpoints: Option<[f64; 2]>) {
        self.commanded = setpoints.filter(|s| s.iter().all(|v| v.is_finite()));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(x: u64) -> Duration {
        Duration::from_millis(x)
    }

    #[test]
    fn divergence_for_the_timeout_trips_once_and_agreement_resets() {
        let mut a = DriveAck::new(&SafetyConfig::default());
        a.sent(Some([3.0, 3.0]));
        assert!(
            !a.check(ms(0), true, [Some(2.5), Some(3.1)]),
            "within 2 rad/s"
        );
        assert!(!a.check(ms(100), true, [Some(0.5), Some(3.0)]));
        assert!(!a.check(ms(1000), true, [Some(0.4), Some(3.0)]), "0.9 s");
        assert!(
            !a.check(ms(1050), true, [Some(2.9), Some(3.0)]),
            "followed again: reset"
        );
        assert!(!a.check(ms(1100), true, [Some(0.0), Some(3.0)]));
        assert!(a.check(ms(2100), true, [Some(0.0), Some(3.0)]), "1.0 s off");
        assert_eq!(a.trips, 1);
        assert!(
            !a.check(ms(2200), false, [Some(0.0), Some(3.0)]),
            "not driving"
        );
        a.sent(None);
        assert!(
            !a.check(ms(9000), true, [Some(0.0), Some(3.0)]),
            "nothing commanded"
        );
        let mut off = DriveAck::new(&SafetyConfig {
            drive_ack_timeout_s: 0.0,
            ..SafetyConfig::default()
        });
        off.sent(Some([3.0, 3.0]));
        assert!(!off.check(ms(0), true, [Some(0.0), Some(0.0)]));
        assert!(!off.check(ms(5000), true, [Some(0.0), Some(0.0)]));
        let mut nan = DriveAck::new(&SafetyConfig::default());
        nan.sent(Some([f64::NAN, 3.0]));
        assert!(!nan.check(ms(0), true, [Some(0.0), Some(0.0)]));
        assert!(
            !nan.check(ms(1500), true, [Some(0.0), Some(0.0)]),
            "NaN command never trips: non-finite setpoints are replaced by the runtime"
        );
    }
}
