//! The async loop of `benthic vehicle-sim`: a 100 Hz (clock time) integration tick that catches
//! the plant up to the clock and sends the sensor frames due, `select!`ed against the CAN link.

use crate::metrics::TrackingMetrics;
use crate::node::clock::Clock;
use crate::node::runner::SUBSTEP;
use crate::node::vehicle::{VehicleSim, VehicleStats};
use crate::record::{NoRecorder, Recorder, record_send};
use crate::runtime::link::{Link, LinkEvent, LinkStats};
use crate::runtime::socket::BusOpener;
use crate::runtime::stats::CodecCounts;
use crate::runtime::supervise::EndCause;
use crate::runtime::wall_clock::ScaledClock;
use crate::wire::frame::StatusMode;
use serde::Serialize;
use std::future::Future;
use std::time::Duration;
use tokio::time::MissedTickBehavior;

/// Loop settings of `benthic vehicle-sim`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SimulateConfig {
    /// End once a status frame reports `Done`.
    pub exit_on_done: bool,
    pub max_duration: Option<Duration>,
}

/// What `benthic vehicle-sim` prints at the end (JSON).
#[derive(Debug, Clone, Serialize)]
pub struct VehicleSummary {
    pub iface: String,
    pub scenario: String,
    pub ended_by: EndCause,
    pub period_s: f64,
    pub time_scale: f64,
    pub clock_s: f64,
    pub cycles: usize,
    /// Cycles 1..=N for which a status frame arrived (N when the run completed).
    pub cycles_compared: usize,
    /// Truth vs reference over those cycles (as `benthic sim`'s deviation figures).
    pub tracking: TrackingMetrics,
    /// Each resumption of the drive after its own watchdog stopped it (a CAN outage), with the
    /// largest deviation over the 30 cycles after it.
    pub resumptions: Vec<crate::node::vehicle::Resumption>,
    pub launched_at_s: Option<f64>,
    pub final_status_mode: Option<&'static str>,
    /// How late (wall) the node's integration wake-ups came against their schedule.
    pub wake: WakeLateness,
    pub vehicle: VehicleStats,
    pub codec: CodecCounts,
    pub link: LinkStats,
}

/// Lateness of the vehicle node's wake-ups: the node stands for the vehicle's own computers,
/// which nothing holds back, so a test reads here how far the machine (or the supervisor above
/// it on a one-CPU test guest) delayed what stands for the vehicle.
#[derive(Debug, Clone, Default, Serialize)]
pub struct WakeLateness {
    pub max_ms: f64,
    /// Wake-ups 50 ms or more late.
    pub over_50ms: u64,
    /// The first [`LATE_KEPT`] of them: (when it was due, wall clock s since the Unix epoch;
    /// ms late), so that a test can tell whether the node was held back at the moment it judges.
    pub late: Vec<(f64, f64)>,
}

/// Late wake-ups listed with their time in [`WakeLateness::late`].
pub const LATE_KEPT: usize = 256;

impl WakeLateness {
    fn record(&mut self, late: Duration) {
        let ms = late.as_secs_f64() * 1e3;
        self.max_ms = self.max_ms.max(ms);
        if ms >= 50.0 {
            self.over_50ms += 1;
            if self.late.len() < LATE_KEPT {
                // A wall clock read only for a wake-up this late (rare; a system call each).
                let due = std::time::SystemTime::now()
                    .checked_sub(late)
                    .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
                    .map_or(0.0, |d| d.as_secs_f64());
                self.late.push((due, ms));
            }
        }
    }
}

/// Runs the vehicle node until `shutdown`, a `Done` status (`exit_on_done`) or `max_duration`.
pub async fn simulate<O: BusOpener>(
    sim: &mut VehicleSim,
    link: &mut Link<O>,
    clock: &ScaledClock,
    cfg: &SimulateConfig,
    shutdown: impl Future<Output = ()>,
) -> VehicleSummary {
    simulate_recorded(sim, link, clock, cfg, shutdown, &mut NoRecorder).await
}

/// Link events taken in before one integration step (a late wake-up finds them queued).
const MAX_DRAIN: usize = 256;
/// A wake-up this late takes in the queued frames first.
const DRAIN_WHEN_LATE: Duration = Duration::from_millis(10);

/// One link event: a frame goes to the plant (and its answers onto the bus), anything else to
/// the recording.
fn on_event<O: BusOpener>(
    sim: &mut VehicleSim,
    link: &mut Link<O>,
    rec: &mut dyn Recorder,
    out: &mut Vec<crate::wire::frame::RawFrame>,
    now: Duration,
    ev: LinkEvent,
) {
    if let LinkEvent::Frame { frame, .. } = ev {
        rec.rx(&frame, now);
        sim.on_frame(&frame, now, out);
        for f in out.drain(..) {
            let outcome = link.send(f);
            record_send(rec, &f, now, outcome);
        }
    } else {
        rec.link(now, &ev);
    }
}

/// How often the truth pose is recorded (vehicle time).
const TRUTH_PERIOD: Duration = Duration::from_millis(100);

/// The vehicle node's shortest wake-up interval (wall).
const MIN_WAKE: Duration = Duration::from_millis(2);

/// As [`simulate`], handing every frame (and the truth at 10 Hz) to `rec`.
pub async fn simulate_recorded<O: BusOpener>(
    sim: &mut VehicleSim,
    link: &mut Link<O>,
    clock: &ScaledClock,
    cfg: &SimulateConfig,
    shutdown: impl Future<Output = ()>,
    rec: &mut dyn Recorder,
) -> VehicleSummary {
    // The truth is recorded at 10 Hz of the vehicle's clock, not every tenth wake-up: a stalled
    // machine skips wake-ups (the plant catches up), and the recording must not thin with them.
    // (u32 slots of 100 ms: 13 years of clock.)
    let mut next_truth = Duration::ZERO;
    // At high time scales the 10 ms substep is under 2 ms of wall time: the plant still
    // integrates every substep (`advance` catches up), but wakes no more often than every 2 ms,
    // since each wake-up costs clock reads (system calls in the emulated test guest).
    let mut ticker = tokio::time::interval(clock.to_wall(SUBSTEP).max(MIN_WAKE));
    ticker.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let mut out = Vec::with_capacity(64);
    let mut wake = WakeLateness::default();
    let mut ready = Vec::with_capacity(MAX_DRAIN);
    link.try_open();
    tokio::pin!(shutdown);
    let ended_by = loop {
        tokio::select! {
            biased;
            () = &mut shutdown => break EndCause::Signal,
            due = ticker.tick() => {
                let late = tokio::time::Instant::now().saturating_duration_since(due);
                wake.record(late);
                // Frames that arrived while the node was not running (a late wake-up) are the
                // drive's before the plant moves on: a real drive received them when they came,
                // and judging its setpoint watchdog first would stop it for a delay of ours.
                // On time, the select below takes them as they come (a drain on every wake-up
                // is a system call each, and doubled the node's CPU time in the soak).
                if late >= DRAIN_WHEN_LATE {
                    link.drain_ready(MAX_DRAIN, |ev| ready.push(ev));
                    for ev in ready.drain(..) {
                        on_event(sim, link, rec, &mut out, clock.now(), ev);
                    }
                }
                let now = clock.now();
                sim.advance(now, &mut out);
                for f in out.drain(..) {
                    let outcome = link.send(f);
                    record_send(rec, &f, now, outcome);
                }
                if now >= next_truth {
                    rec.truth(now, &sim.plant().state().pose);
                    // The first 100 ms boundary after now: one pose in every slot the node
                    // woke up in (a stall longer than a slot leaves the slots it covered out).
                    let slots = now.as_nanos() / TRUTH_PERIOD.as_nanos() + 1;
                    next_truth = TRUTH_PERIOD * slots as u32;
                }
                rec.poll(now);
                if cfg.exit_on_done && sim.last_status() == Some(StatusMode::Done) {
                    break EndCause::Done;
                }
                if cfg.max_duration.is_some_and(|m| now >= m) {
                    break EndCause::MaxDuration;
                }
            }
            ev = link.next() => on_event(sim, link, rec, &mut out, clock.now(), ev),
        }
    };
    let mission = sim.mission();
    VehicleSummary {
        iface: link.name().to_string(),
        scenario: mission.scenario.name.clone(),
        ended_by,
        period_s: mission.period().as_secs_f64(),
        time_scale: clock.scale(),
        clock_s: clock.now().as_secs_f64(),
        cycles: mission.scenario.cycles,
        cycles_compared: sim.deviations().len(),
        tracking: sim.tracking(),
        resumptions: sim.resumptions(30),
        launched_at_s: sim.launched_at().map(|d| d.as_secs_f64()),
        final_status_mode: sim.last_status().map(StatusMode::dbc_name),
        wake,
        vehicle: sim.stats(),
        codec: sim.codec().stats().into(),
        link: link.stats(),
    }
}
