//! The async loop of `benthic run`: one task, `select!`ing the fixed-rate control tick against
//! the self-healing CAN link. Each tick steps the [`RuntimeCore`] and sends the motor setpoint
//! (first: it has the lower id and the tighter deadline) and the status heartbeat; between ticks
//! frames are decoded and fed to the estimator as they arrive, stamped with the kernel's receive
//! time mapped onto the injected clock (or the clock's time of reading).
//!
//! Single-threaded on purpose: the core is one state machine, the MPC solve is short against the
//! period, and the kernel timestamps keep arrival times exact while the tick computes.

use crate::node::clock::Clock;
use crate::node::core::{CoreStats, RuntimeCore};
use crate::record::{NoRecorder, Recorder, record_send};
use crate::runtime::histogram::LatencyHistogram;
use crate::runtime::link::{Link, LinkConfig, LinkEvent, LinkStats};
use crate::runtime::service::{Service, ServiceSummary};
use crate::runtime::socket::BusOpener;
use crate::runtime::stats::{CodecCounts, DeadlineMonitor, DeadlineStats, Percentiles};
use crate::runtime::tick_profile::{TickBreakdown, TickMarks, TickProfiler, UsageProbe};
use crate::runtime::wall_clock::{KernelTimeMap, ScaledClock};
use crate::safety::{Mode, StopReason};
use crate::supervisor::{CommandCounters, InputCounters};
use serde::Serialize;
use std::collections::BTreeMap;
use std::future::Future;
use std::time::Duration;
use tokio::time::{Instant, MissedTickBehavior};

/// Loop settings of `benthic run`.
#[derive(Debug, Clone, PartialEq)]
pub struct RunConfig {
    /// Fraction of the (wall) control period by which the setpoint must be on the bus.
    pub deadline_fraction: f64,
    /// End the run a few ticks after the supervisor reached `Done` (tests, scripted runs).
    pub exit_on_done: bool,
    /// End the run after this much clock time.
    pub max_duration: Option<Duration>,
    pub link: LinkConfig,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            deadline_fraction: 0.8,
            exit_on_done: false,
            max_duration: None,
            link: LinkConfig::default(),
        }
    }
}

/// Ticks sent in `Done` before an `exit_on_done` run ends, so listeners see the final mode.
const DONE_TICKS: u32 = 3;
/// Frames taken in at the start of a tick at most (a flooded bus cannot starve the tick).
const MAX_DRAIN: usize = 512;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EndCause {
    Done,
    MaxDuration,
    Signal,
}

/// Latencies, wall time.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Latencies {
    /// Arrival of the newest encoder frame a tick used → that tick's setpoint handed to the
    /// socket. Includes the wait for the tick (up to an encoder period).
    pub encoder_to_setpoint: Percentiles,
    /// Tick due → setpoint handed to the socket (scheduling + step + encode).
    pub tick_to_setpoint: Percentiles,
    /// `Supervisor::step_with` plus frame encoding.
    pub step: Percentiles,
}

/// What `benthic run` prints at the end (JSON).
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    pub iface: String,
    pub ended_by: EndCause,
    pub ticks: u64,
    pub period_s: f64,
    pub time_scale: f64,
    pub clock_s: f64,
    pub final_mode: Mode,
    pub stop_reason: Option<StopReason>,
    pub cycle: usize,
    /// Ticks spent in each mode.
    pub mode_ticks: BTreeMap<&'static str, u64>,
    pub deadline: DeadlineStats,
    /// Where the worst tick's time went (`runtime/tick_profile.rs`); null before a tick.
    pub worst_tick: Option<TickBreakdown>,
    pub latency: Latencies,
    pub core: CoreStats,
    pub codec: CodecCounts,
    pub commands: CommandCounters,
    pub inputs: InputCounters,
    /// What the progress governor held back (`supervisor/progress.rs`).
    pub progress: crate::supervisor::progress::ProgressStats,
    /// The mission's progress and where it started from (null without a state directory).
    pub mission: Option<MissionSummary>,
    /// The pose filter's counters per measurement channel (`inputs` sums them); null before
    /// the filter started.
    pub estimator: Option<crate::estimate::FilterStats>,
    pub link: LinkStats,
    /// sd_notify, watchdog and reloads.
    pub service: ServiceSummary,
}

/// The mission part of the run summary.
#[derive(Debug, Clone, Serialize)]
pub struct MissionSummary {
    /// Planned route driven (m along it).
    pub progress_m: f64,
    pub resume: crate::supervisor::resume::ResumeReport,
}

impl MissionSummary {
    fn of(sup: &crate::supervisor::Supervisor) -> Option<Self> {
        Some(Self {
            progress_m: sup.route_progress_m()?,
            resume: sup.resume_report()?.clone(),
        })
    }
}

/// Runs the control loop until `shutdown` resolves, the run is done (`exit_on_done`) or
/// `max_duration` passes; no service manager, no reloads.
pub async fn supervise<O: BusOpener>(
    core: &mut RuntimeCore,
    link: &mut Link<O>,
    clock: &ScaledClock,
    cfg: &RunConfig,
    shutdown: impl Future<Output = ()>,
) -> RunSummary {
    supervise_with(
        core,
        link,
        clock,
        cfg,
        shutdown,
        &mut Service::none(),
        &mut NoRecorder,
    )
    .await
}

/// [`supervise`] with the service hooks (sd_notify from the tick, reloads between ticks) and a
/// recorder that sees every frame and tick (see `crate::record`).
pub async fn supervise_with<O: BusOpener>(
    core: &mut RuntimeCore,
    link: &mut Link<O>,
    clock: &ScaledClock,
    cfg: &RunConfig,
    shutdown: impl Future<Output = ()>,
    svc: &mut Service,
    rec: &mut dyn Recorder,
) -> RunSummary {
    let period = core.supervisor().config().period;
    let wall_period = clock.to_wall(period);
    let mut monitor = DeadlineMonitor::new(wall_period, cfg.deadline_fraction);
    let mut ticker = tokio::time::interval(wall_period);
    ticker.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let mut enc_lat = LatencyHistogram::new();
    let mut tick_lat = LatencyHistogram::new();
    let mut step_lat = LatencyHistogram::new();
    let mut mode_ticks: BTreeMap<&'static str, u64> = BTreeMap::new();
    let mut done_ticks = 0u32;
    let mut ticks = 0u64;
    let mut kmap = KernelTimeMap::new(clock, wall_period);
    let mut profile = TickProfiler::new(UsageProbe::of_this_thread());
    link.try_open();
    svc.start();
    tokio::pin!(shutdown);
    let ended_by = loop {
        tokio::select! {
            biased;
            () = &mut shutdown => break EndCause::Signal,
            due = ticker.tick() => {
                let started = Instant::now();
                profile.start();
                let now = clock.now();
                if cfg.max_duration.is_some_and(|m| now >= m) {
                    break EndCause::MaxDuration;
                }
                svc.before_tick(now);
                kmap.refresh(clock);
                let serviced = Instant::now();
                // Everything that arrived before the tick belongs to it.
                let frames = link.drain_ready(MAX_DRAIN, |ev| {
                    on_link_event(core, clock, &mut kmap, ev, rec, &mut profile)
                });
                let drained = Instant::now();
                let t = core.tick(now);
                let stepped = Instant::now();
                let setpoint_sent = link.send(t.setpoint);
                let sent_at = clock.now();
                let sent = Instant::now();
                let status_sent = t.status.map(|s| (s, link.send(s)));
                let progress_sent = t.progress.map(|s| (s, link.send(s)));
                rec.tick(now, &t, core.supervisor());
                record_send(rec, &t.setpoint, now, setpoint_sent);
                for (s, outcome) in status_sent.into_iter().chain(progress_sent) {
                    record_send(rec, &s, now, outcome);
                }
                svc.after_tick(now, core, &t.out);
                ticks += 1;
                let overran = monitor.record(started - due, sent - due);
                let marks = TickMarks {
                    due: due.into_std(),
                    started: started.into_std(),
                    serviced: serviced.into_std(),
                    drained: drained.into_std(),
                    frames,
                    stepped: stepped.into_std(),
                    sent: sent.into_std(),
                    finished: Instant::now().into_std(),
                };
                profile.finish(&marks, overran);
                tick_lat.record(sent - due);
                step_lat.record(stepped - started);
                if let Some(e) = t.newest_encoder_at {
                    enc_lat.record(clock.to_wall(sent_at.saturating_sub(e)));
                }
                *mode_ticks.entry(t.out.mode.as_str()).or_default() += 1;
                if t.out.mode == Mode::Done {
                    done_ticks += 1;
                }
                if cfg.exit_on_done && done_ticks >= DONE_TICKS {
                    break EndCause::Done;
                }
            }
            () = svc.trigger().recv() => svc.on_reload(core),
            ev = link.next() => on_link_event(core, clock, &mut kmap, ev, rec, &mut profile),
        }
    };
    svc.on_stop(core, link, clock.now(), rec);
    let sup = core.supervisor();
    RunSummary {
        iface: link.name().to_string(),
        ended_by,
        ticks,
        period_s: period.as_secs_f64(),
        time_scale: clock.scale(),
        clock_s: clock.now().as_secs_f64(),
        final_mode: sup.mode(),
        stop_reason: sup.stop_reason(),
        cycle: sup.cycle(),
        mode_ticks,
        deadline: monitor.stats(),
        worst_tick: profile.worst(),
        latency: Latencies {
            encoder_to_setpoint: enc_lat.percentiles(),
            tick_to_setpoint: tick_lat.percentiles(),
            step: step_lat.percentiles(),
        },
        core: core.stats(),
        codec: core.codec().stats().into(),
        commands: sup.command_counters(),
        inputs: sup.counters(),
        progress: sup.progress_stats(),
        mission: MissionSummary::of(sup),
        estimator: sup.filter_stats(),
        link: link.stats(),
        service: svc.summary(),
    }
}

fn on_link_event(
    core: &mut RuntimeCore,
    clock: &ScaledClock,
    kmap: &mut KernelTimeMap,
    ev: LinkEvent,
    rec: &mut dyn Recorder,
    profile: &mut TickProfiler,
) {
    match ev {
        LinkEvent::Frame { frame, kernel_time } => {
            let at = kernel_time.map_or_else(|| clock.now(), |k| kmap.to_clock(clock, k));
            if profile.timing_frames() {
                let t0 = Instant::now();
                rec.rx(&frame, at);
                let t1 = Instant::now();
                core.on_frame(&frame, at);
                profile.frame(t1 - t0, t1.elapsed());
            } else {
                rec.rx(&frame, at);
                core.on_frame(&frame, at);
            }
        }
        other => {
            if other == LinkEvent::Up {
                tracing::info!("CAN link up");
            }
            rec.link(clock.now(), &other);
        }
    }
}

#[cfg(test)]
#[path = "supervise_tests.rs"]
mod tests;
