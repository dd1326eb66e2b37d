//! The systemd side of the `benthic run` loop, called from the control tick itself: sd_notify
//! (READY / WATCHDOG / STATUS / STOPPING, decided by [`Lifecycle`]), reloads on SIGHUP applied
//! between two ticks, the shutdown sequence, and the hang-injection hook the watchdog test uses.
//!
//! Fault injection (tests only): `benthic run --inject-hang-after-s S` (hidden flag) makes the
//! first tick at or after S seconds on the run's clock block in a real `std::thread::sleep`, so
//! the loop is truly stuck, as a dead-locked solver or a starved thread would leave it: watchdog
//! pings stop and systemd restarts the service.

use crate::config::reload::{
    ConfigReloader, Reload, ReloadOutcome, ReloadPlan, Tunables, describe,
};
use crate::config::{DeployConfig, Overrides};
use crate::node::core::RuntimeCore;
use crate::notify::{Lifecycle, NoNotifier, Notice, Notifier, SdNotifier};
use crate::record::{Level, Recorder};
use crate::runtime::freshness::{FreshnessKeeper, FreshnessStats};
use crate::runtime::link::Link;
use crate::runtime::mission_keeper::{MissionKeeper, MissionStateStats};
use crate::runtime::socket::BusOpener;
use crate::supervisor::StepOutput;
use serde::Serialize;
use std::path::PathBuf;
use std::time::Duration;
use tokio::time::Instant;

/// What asks for a reload.
pub enum ReloadTrigger {
    Never,
    /// SIGHUP (installed when the loop starts; before that the signal is not expected).
    Sighup(Option<tokio::signal::unix::Signal>),
    /// A channel (tests).
    Channel(tokio::sync::mpsc::UnboundedReceiver<()>),
}

impl ReloadTrigger {
    /// Installs the SIGHUP handler; needs the runtime.
    fn install(&mut self) {
        if let ReloadTrigger::Sighup(slot @ None) = self {
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup()) {
                Ok(s) => *slot = Some(s),
                Err(e) => tracing::warn!(error = %e, "no SIGHUP handler: reload unavailable"),
            }
        }
    }

    /// Resolves on the next request (never, if there is no source).
    pub async fn recv(&mut self) {
        let got = match self {
            ReloadTrigger::Sighup(Some(s)) => s.recv().await.is_some(),
            ReloadTrigger::Channel(rx) => rx.recv().await.is_some(),
            ReloadTrigger::Never | ReloadTrigger::Sighup(None) => false,
        };
        if !got {
            std::future::pending::<()>().await;
        }
    }
}

/// Reload counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ReloadStats {
    pub requests: u64,
    pub applied: u64,
    pub unchanged: u64,
    /// Structural changes: refused, running config kept.
    pub refused: u64,
    /// Files that did not read or validate, or values the supervisor rejected.
    pub invalid: u64,
}

/// The service part of the run summary.
#[derive(Debug, Clone, Serialize)]
pub struct ServiceSummary {
    /// Half of `WATCHDOG_USEC`, the ping interval (None: no watchdog asked for).
    pub watchdog_ping_interval_s: Option<f64>,
    pub watchdog_pings: u64,
    /// Wall time from the loop's start to READY=1.
    pub ready_after_s: Option<f64>,
    pub reloads: ReloadStats,
    /// The tunables in force at the end (None when run without a config).
    pub tunables: Option<Tunables>,
    /// Command authentication: keys and the persisted freshness (None: no command key).
    pub command_auth: Option<FreshnessStats>,
    /// The mission state file (None: not kept).
    pub mission_state: Option<MissionStateStats>,
}

/// The hooks the control loop calls.
pub struct Service {
    notifier: Box<dyn Notifier>,
    lifecycle: Lifecycle,
    reload: Option<Box<dyn Reload>>,
    trigger: ReloadTrigger,
    hang_after: Option<Duration>,
    tunables: Option<Tunables>,
    stats: ReloadStats,
    started: Option<Instant>,
    buf: Vec<Notice>,
    freshness: Option<FreshnessKeeper>,
    mission: Option<MissionKeeper>,
}

impl Default for Service {
    fn default() -> Self {
        Self::none()
    }
}

impl Service {
    /// Nothing to notify, nothing to reload.
    pub fn none() -> Self {
        Self::new(Box::new(NoNotifier), Lifecycle::new("benthic", None))
    }

    pub fn new(notifier: Box<dyn Notifier>, lifecycle: Lifecycle) -> Self {
        Self {
            notifier,
            lifecycle,
            reload: None,
            trigger: ReloadTrigger::Never,
            hang_after: None,
            tunables: None,
            stats: ReloadStats::default(),
            started: None,
            buf: Vec::with_capacity(4),
            freshness: None,
            mission: None,
        }
    }

    /// Persists the mission's progress (`benthic run` with a state directory).
    pub fn with_mission_keeper(mut self, keeper: MissionKeeper) -> Self {
        self.mission = Some(keeper);
        self
    }

    /// Persists the command freshness after every tick (`benthic run` with a command key).
    pub fn with_freshness(mut self, keeper: FreshnessKeeper) -> Self {
        self.freshness = Some(keeper);
        self
    }

    /// Reloads through `reload` when `trigger` fires; `tunables` are the ones running now.
    pub fn with_reload(
        mut self,
        reload: Option<Box<dyn Reload>>,
        trigger: ReloadTrigger,
        tunables: Option<Tunables>,
    ) -> Self {
        self.reload = reload;
        self.trigger = trigger;
        self.tunables = tunables;
        self
    }

    /// Fault injection: hang the tick at or after this clock time.
    pub fn with_hang_after(mut self, at: Option<Duration>) -> Self {
        self.hang_after = at;
        self
    }

    /// As `benthic run` under systemd: sd_notify when `$NOTIFY_SOCKET` is set, the watchdog from
    /// `WATCHDOG_USEC`, reloads of `config` (path and the command-line overrides) on SIGHUP.
    pub fn systemd(
        cfg: &DeployConfig,
        config: Option<(PathBuf, Overrides)>,
        time_scale: f64,
        hang_after: Option<Duration>,
    ) -> Self {
        let notifier: Box<dyn Notifier> = if SdNotifier::available() {
            Box::new(SdNotifier::default())
        } else {
            Box::new(NoNotifier)
        };
        let watchdog = SdNotifier::watchdog_timeout();
        if let Some(w) = watchdog {
            tracing::info!(
                watchdog_s = w.as_secs_f64(),
                "systemd watchdog: WATCHDOG=1 from the control tick every half of it"
            );
            let period = cfg.mission.period().div_f64(time_scale.max(1e-3));
            if w < period * 3 {
                tracing::warn!(
                    watchdog_s = w.as_secs_f64(),
                    period_s = period.as_secs_f64(),
                    "WatchdogSec is below 3 control periods: one late tick can get the service killed"
                );
            }
        }
        let tunables = config.as_ref().map(|_| Tunables::of(cfg));
        let reload = config.map(|(path, overrides)| {
            Box::new(ConfigReloader::new(path, overrides, cfg.clone())) as Box<dyn Reload>
        });
        Self::new(notifier, Lifecycle::new(&cfg.vehicle.name, watchdog))
            .with_reload(reload, ReloadTrigger::Sighup(None), tunables)
            .with_hang_after(hang_after)
    }

    pub(crate) fn start(&mut self) {
        self.trigger.install();
        self.started = Some(Instant::now());
    }

    pub(crate) fn trigger(&mut self) -> &mut ReloadTrigger {
        &mut self.trigger
    }

    fn wall(&self) -> Duration {
        self.started.map_or(Duration::ZERO, |s| s.elapsed())
    }

    /// At the start of a tick at clock time `now`.
    pub(crate) fn before_tick(&mut self, now: Duration) {
        if self.hang_after.is_some_and(|h| now >= h) {
            tracing::error!(
                clock_s = now.as_secs_f64(),
                "fault injection: the control tick hangs now (--inject-hang-after-s)"
            );
            loop {
                std::thread::sleep(Duration::from_secs(3600));
            }
        }
    }

    /// After the tick's frames are on the bus: READY, WATCHDOG and STATUS as due.
    pub(crate) fn after_tick(&mut self, now: Duration, core: &RuntimeCore, out: &StepOutput) {
        if let Some(k) = self.freshness.as_mut() {
            k.after_tick(core.supervisor().command_verifier());
        }
        if let Some(k) = self.mission.as_mut() {
            k.after_tick(now, core.supervisor());
        }
        let wall = self.wall();
        let ready = core.supervisor().sensors_ready();
        self.buf.clear();
        self.lifecycle
            .on_tick(wall, ready, out.mode, out.cycle, out.faults, &mut self.buf);
        if self.buf.contains(&Notice::Ready) {
            tracing::info!(
                after_s = wall.as_secs_f64(),
                "sensors complete, controller ready: READY=1"
            );
        }
        self.notifier.send(&self.buf);
    }

    /// A reload request, between two ticks.
    pub(crate) fn on_reload(&mut self, core: &mut RuntimeCore) {
        self.stats.requests += 1;
        let Some(r) = self.reload.as_mut() else {
            tracing::warn!("SIGHUP: started without --config, nothing to reload");
            return;
        };
        match r.check() {
            ReloadOutcome::Invalid(e) => {
                self.stats.invalid += 1;
                tracing::error!("reload refused, running configuration kept: {e}");
            }
            ReloadOutcome::Plan(ReloadPlan::Unchanged) => {
                self.stats.unchanged += 1;
                tracing::info!("reload: no change");
            }
            ReloadOutcome::Plan(ReloadPlan::Refused {
                structural,
                tunable,
            }) => {
                self.stats.refused += 1;
                tracing::error!(
                    structural = %describe(&structural),
                    tunable_not_applied = %describe(&tunable),
                    "reload refused: structural change needs a restart; running configuration kept"
                );
            }
            ReloadOutcome::Plan(ReloadPlan::Apply { changes, tunables }) => {
                match core.supervisor_mut().retune(
                    &tunables.mpc,
                    &tunables.estimator,
                    &tunables.safety,
                ) {
                    Ok(()) => {
                        r.commit();
                        self.stats.applied += 1;
                        tracing::info!(changes = %describe(&changes), "reload applied");
                        self.tunables = Some(*tunables);
                    }
                    Err(e) => {
                        self.stats.invalid += 1;
                        tracing::error!(error = %e, "reload refused by the supervisor; running configuration kept");
                    }
                }
            }
        }
    }

    /// Shutdown: a disabled zero setpoint on the bus, then STOPPING=1.
    pub(crate) fn on_stop<O: BusOpener>(
        &mut self,
        core: &mut RuntimeCore,
        link: &mut Link<O>,
        now: Duration,
        rec: &mut dyn Recorder,
    ) {
        let outcome = link.send(core.stop_frame());
        if let Some(k) = self.freshness.as_mut() {
            k.after_tick(core.supervisor().command_verifier());
            k.finish();
        }
        if let Some(k) = self.mission.as_mut() {
            k.finish(now, core.supervisor());
        }
        // An event, not a /can/tx frame: replay compares /can/tx with the ticks it re-runs, and
        // the shutdown frame is not a tick's output.
        let message = if outcome.reaches_bus() {
            "shutdown: disabled zero setpoint sent".to_string()
        } else {
            format!(
                "shutdown: disabled zero setpoint not sent ({})",
                outcome.as_str()
            )
        };
        rec.event(now, Level::Info, &message);
        // The recording is closed after the last frame and before STOPPING=1 (`finish` is
        // idempotent: the caller's own finish returns the same summary).
        if let Err(e) = rec.finish() {
            tracing::error!(error = %e, "recording could not be finished");
        }
        let sup = core.supervisor();
        let (mode, cycle) = (sup.mode(), sup.cycle());
        let faults = sup
            .stop_reason()
            .map_or(crate::wire::values::FaultBits::NONE, |r| r.fault_bit());
        self.buf.clear();
        self.lifecycle.on_stop(mode, cycle, faults, &mut self.buf);
        self.notifier.send(&self.buf);
    }

    pub(crate) fn summary(&self) -> ServiceSummary {
        ServiceSummary {
            watchdog_ping_interval_s: self.lifecycle.ping_interval().map(|d| d.as_secs_f64()),
            watchdog_pings: self.lifecycle.pings(),
            ready_after_s: self.lifecycle.ready_at().map(|d| d.as_secs_f64()),
            reloads: self.stats,
            tunables: self.tunables.clone(),
            command_auth: self.freshness.as_ref().map(FreshnessKeeper::stats),
            mission_state: self.mission.as_ref().map(MissionKeeper::stats),
        }
    }
}

#[cfg(test)]
#[path = "service_tests.rs"]
mod tests;
