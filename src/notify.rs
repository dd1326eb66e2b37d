//! The service-manager contract of `benthic run` (sd_notify): when to say READY, WATCHDOG,
//! STATUS and STOPPING. [`Lifecycle`] decides (pure: wall times passed in); a [`Notifier`]
//! sends ([`SdNotifier`] over `$NOTIFY_SOCKET` with the `sd-notify` crate, [`NoNotifier`] when
//! not under systemd, [`MemoryNotifier`] in tests).
//!
//! - `READY=1` once, at the first tick at which the supervisor has decoded a complete sensor set
//!   (both encoders, INS attitude, a position fix) and its controller and estimator are
//!   initialised: systemd's `Type=notify` start completes only then.
//! - `WATCHDOG=1` from the control tick itself, every half `WATCHDOG_USEC` (as sd_watchdog_enabled
//!   recommends), from the first tick on: a hung or starved tick stops the pings and systemd kills
//!   and restarts the process after `WatchdogSec=`.
//! - `STATUS=` with vehicle, mode, cycle and faults when mode or faults change, at most once per
//!   second (a flapping fault bit cannot flood the manager), the latest one always sent.
//! - `STOPPING=1` at shutdown, after the final zero setpoint is on the bus.

use crate::safety::FaultBits;
use crate::safety::Mode;
use std::time::Duration;

/// One notification.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Notice {
    Ready,
    Watchdog,
    Status(String),
    Stopping,
}

impl Notice {
    /// The `KEY=value` line of the protocol.
    pub fn line(&self) -> String {
        match self {
            Notice::Ready => "READY=1".into(),
            Notice::Watchdog => "WATCHDOG=1".into(),
            Notice::Status(s) => format!("STATUS={s}"),
            Notice::Stopping => "STOPPING=1".into(),
        }
    }
}

/// Sends notifications to the service manager.
pub trait Notifier {
    fn send(&mut self, notices: &[Notice]);
}

/// Not under systemd: nothing to tell.
pub struct NoNotifier;

impl Notifier for NoNotifier {
    fn send(&mut self, _: &[Notice]) {}
}

/// Keeps what was sent (tests).
#[derive(Debug, Default)]
pub struct MemoryNotifier(pub Vec<Notice>);

impl Notifier for MemoryNotifier {
    fn send(&mut self, notices: &[Notice]) {
        self.0.extend_from_slice(notices);
    }
}

/// `$NOTIFY_SOCKET` through the `sd-notify` crate. A failed send is logged (at doubling counts):
/// the control loop never waits on the service manager.
#[derive(Debug, Default)]
pub struct SdNotifier {
    failures: u64,
}

impl SdNotifier {
    /// Whether `$NOTIFY_SOCKET` is set (else nothing would be sent).
    pub fn available() -> bool {
        std::env::var_os("NOTIFY_SOCKET").is_some()
    }

    /// The watchdog timeout systemd asked for (`WATCHDOG_USEC`, for this PID).
    pub fn watchdog_timeout() -> Option<Duration> {
        sd_notify::watchdog_enabled()
    }
}

impl Notifier for SdNotifier {
    fn send(&mut self, notices: &[Notice]) {
        if notices.is_empty() {
            return;
        }
        let states: Vec<sd_notify::NotifyState<'_>> = notices
            .iter()
            .map(|n| match n {
                Notice::Ready => sd_notify::NotifyState::Ready,
                Notice::Watchdog => sd_notify::NotifyState::Watchdog,
                Notice::Status(s) => sd_notify::NotifyState::Status(s),
                Notice::Stopping => sd_notify::NotifyState::Stopping,
            })
            .collect();
        if let Err(e) = sd_notify::notify(&states) {
            self.failures += 1;
            if crate::ratelimit::power_of_two_due(self.failures) {
                tracing::warn!(error = %e, count = self.failures, "sd_notify failed");
            }
        }
    }
}

/// The STATUS= text.
pub fn status_text(vehicle: &str, mode: Mode, cycle: usize, faults: FaultBits) -> String {
    let names: Vec<&str> = FaultBits::NAMED
        .iter()
        .filter(|(b, _)| faults.bits() & b.bits() != 0)
        .map(|(_, n)| *n)
        .collect();
    let faults = if names.is_empty() {
        "none".to_string()
    } else {
        names.join(",")
    };
    format!(
        "{vehicle}: {} cycle {cycle}; faults: {faults}",
        mode.as_str()
    )
}

/// Minimum interval between two STATUS= updates.
pub const STATUS_MIN_INTERVAL: Duration = Duration::from_secs(1);

/// Decides what to notify at each tick. Times are wall times since the loop started.
#[derive(Debug, Clone)]
pub struct Lifecycle {
    vehicle: String,
    ping_every: Option<Duration>,
    last_ping: Option<Duration>,
    ready_sent: bool,
    /// (mode, faults) last reported.
    reported: Option<(Mode, u16)>,
    last_status_at: Option<Duration>,
    pings: u64,
    ready_at: Option<Duration>,
}

impl Lifecycle {
    /// `watchdog`: systemd's `WATCHDOG_USEC`, if any; pings go out every half of it (from the
    /// first tick at 90 % of that, see `on_tick`).
    pub fn new(vehicle: &str, watchdog: Option<Duration>) -> Self {
        Self {
            vehicle: vehicle.to_string(),
            ping_every: watchdog.map(|w| w / 2),
            last_ping: None,
            ready_sent: false,
            reported: None,
            last_status_at: None,
            pings: 0,
            ready_at: None,
        }
    }

    pub fn ping_interval(&self) -> Option<Duration> {
        self.ping_every
    }

    pub fn pings(&self) -> u64 {
        self.pings
    }

    /// Wall time READY=1 went out.
    pub fn ready_at(&self) -> Option<Duration> {
        self.ready_at
    }

    /// Appends this tick's notifications to `out`. `ready`: the supervisor has its first
    /// complete sensor set and an initialised controller.
    pub fn on_tick(
        &mut self,
        wall: Duration,
        ready: bool,
        mode: Mode,
        cycle: usize,
        faults: FaultBits,
        out: &mut Vec<Notice>,
    ) {
        if ready && !self.ready_sent {
            self.ready_sent = true;
            self.ready_at = Some(wall);
            out.push(Notice::Ready);
        }
        if let Some(every) = self.ping_every {
            // Ticks land on the interval's grid give or take scheduling jitter: a tick a hair
            // before the half-timeout mark must not push the ping a whole period later, hence
            // 90 %. A tick that comes later than due pings once (never a burst to catch up).
            let due = self
                .last_ping
                .is_none_or(|l| wall.saturating_sub(l) >= every.mul_f64(0.9));
            if due {
                self.last_ping = Some(wall);
                self.pings += 1;
                out.push(Notice::Watchdog);
            }
        }
        let now = (mode, faults.bits());
        let changed = self.reported != Some(now);
        let allowed = self
            .last_status_at
            .is_none_or(|t| wall.saturating_sub(t) >= STATUS_MIN_INTERVAL);
        if changed && allowed {
            self.reported = Some(now);
            self.last_status_at = Some(wall);
            out.push(Notice::Status(status_text(
                &self.vehicle,
                mode,
                cycle,
                faults,
            )));
        }
    }

    /// Shutdown: the last status and STOPPING=1 (after the zero setpoint has been sent).
    pub fn on_stop(&mut self, mode: Mode, cycle: usize, faults: FaultBits, out: &mut Vec<Notice>) {
        out.push(Notice::Status(format!(
            "{} (stopping: zero setpoints sent)",
            status_text(&self.vehicle, mode, cycle, faults)
        )));
        out.push(Notice::Stopping);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn ready_once_only_when_the_core_is_ready() {
        let mut l = Lifecycle::new("v", None);
        let mut out = Vec::new();
        for t in 0..5 {
            l.on_tick(
                ms(t * 100),
                false,
                Mode::Standby,
                0,
                FaultBits::NONE,
                &mut out,
            );
        }
        assert!(!out.contains(&Notice::Ready));
        l.on_tick(ms(500), true, Mode::Standby, 0, FaultBits::NONE, &mut out);
        l.on_tick(ms(600), true, Mode::Tracking, 1, FaultBits::NONE, &mut out);
        assert_eq!(out.iter().filter(|n| **n == Notice::Ready).count(), 1);
        assert_eq!(l.ready_at(), Some(ms(500)));
    }

    #[test]
    fn watchdog_pings_every_half_timeout_from_the_tick() {
        // 10 Hz ticks, WATCHDOG_USEC = 1 s: a ping every 500 ms, i.e. every 5th tick.
        let mut l = Lifecycle::new("v", Some(ms(1000)));
        assert_eq!(l.ping_interval(), Some(ms(500)));
        let mut at = Vec::new();
        for t in 0..30u64 {
            let mut out = Vec::new();
            l.on_tick(
                ms(t * 100),
                false,
                Mode::Standby,
                0,
                FaultBits::NONE,
                &mut out,
            );
            if out.contains(&Notice::Watchdog) {
                at.push(t * 100);
            }
        }
        assert_eq!(at, vec![0, 500, 1000, 1500, 2000, 2500]);
        assert_eq!(l.pings(), 6);
        // A late tick (a 2 s stall) pings once, not four times.
        let mut out = Vec::new();
        l.on_tick(ms(4600), false, Mode::Standby, 0, FaultBits::NONE, &mut out);
        assert_eq!(out.iter().filter(|n| **n == Notice::Watchdog).count(), 1);
        // Jitter: a tick 1 ms early still pings, so the interval stays 500 ms, not 600.
        let mut l = Lifecycle::new("v", Some(ms(1000)));
        let mut out = Vec::new();
        l.on_tick(ms(0), false, Mode::Standby, 0, FaultBits::NONE, &mut out);
        out.clear();
        l.on_tick(ms(499), false, Mode::Standby, 0, FaultBits::NONE, &mut out);
        assert!(out.contains(&Notice::Watchdog));
        out.clear();
        l.on_tick(ms(899), false, Mode::Standby, 0, FaultBits::NONE, &mut out);
        assert!(
            !out.contains(&Notice::Watchdog),
            "never faster than 90 % of the interval"
        );
        // Without WATCHDOG_USEC: no pings at all.
        let mut l = Lifecycle::new("v", None);
        let mut out = Vec::new();
        l.on_tick(ms(0), true, Mode::Standby, 0, FaultBits::NONE, &mut out);
        assert!(!out.contains(&Notice::Watchdog));
    }

    #[test]
    fn status_on_change_at_most_once_per_second_and_the_latest_wins() {
        let mut l = Lifecycle::new("collector-1", None);
        let status = |out: &[Notice]| -> Vec<String> {
            out.iter()
                .filter_map(|n| match n {
                    Notice::Status(s) => Some(s.clone()),
                    _ => None,
                })
                .collect()
        };
        let mut out = Vec::new();
        l.on_tick(ms(0), false, Mode::Standby, 0, FaultBits::NONE, &mut out);
        l.on_tick(ms(100), false, Mode::Standby, 0, FaultBits::NONE, &mut out);
        assert_eq!(
            status(&out),
            vec!["collector-1: standby cycle 0; faults: none"]
        );
        // A fault bit flapping every tick for a second: no update before 1 s has passed.
        out.clear();
        for t in 2..=10u64 {
            let f = if t % 2 == 0 {
                FaultBits::FRAME_REJECTS
            } else {
                FaultBits::NONE
            };
            l.on_tick(ms(t * 100), false, Mode::Tracking, t as usize, f, &mut out);
        }
        assert_eq!(status(&out).len(), 1, "{out:?}");
        assert_eq!(
            status(&out)[0],
            "collector-1: tracking cycle 10; faults: FrameRejects"
        );
        out.clear();
        l.on_tick(
            ms(1100),
            false,
            Mode::Fault,
            11,
            FaultBits::ENCODER_TIMEOUT | FaultBits::ESTOP,
            &mut out,
        );
        l.on_tick(
            ms(2000),
            false,
            Mode::Fault,
            12,
            FaultBits::ENCODER_TIMEOUT | FaultBits::ESTOP,
            &mut out,
        );
        assert_eq!(
            status(&out),
            vec!["collector-1: fault cycle 12; faults: EStop,EncoderTimeout"]
        );
        out.clear();
        l.on_stop(Mode::Fault, 12, FaultBits::ESTOP, &mut out);
        assert_eq!(out.last(), Some(&Notice::Stopping));
        assert_eq!(Notice::Stopping.line(), "STOPPING=1");
        assert_eq!(Notice::Status("x".into()).line(), "STATUS=x");
    }
}
