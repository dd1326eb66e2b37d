//! The one closed loop on virtual time: the vehicle node (the truth model) and the runtime
//! core of `benthic run`, in one process with a fixed event order and no clock. `benthic sim`
//! runs it with the samples handed over as they are ([`Bus::Direct`]: the paper loop, whose
//! figures are the paper's tables), `sim --record`, the replay bench and the fuzzer with every
//! sample and setpoint through the CAN frame codec ([`Bus::Frames`]: what `run` and
//! `vehicle-sim` exchange over SocketCAN). Only the bus differs: the same supervisor core, the
//! same vehicle node, the same order, the same deviation measurement.
//!
//! Each 10 ms step at time t: the vehicle integrates to t and its samples (frames) are received
//! by the core at t; then, if a tick is due, the core ticks at t and its setpoint (and status)
//! reach the vehicle at t (anything the vehicle answers is received by the core in the next
//! step).

use crate::inputs::Stamped;
use crate::metrics::{Deviation, TrackingMetrics, footprint_clearance};
use crate::model::WheelSpeeds;
use crate::node::clock::Clock;
use crate::node::core::{RuntimeCore, Tick};
use crate::node::observe::Observer;
use crate::node::runner::{CycleRecord, SUBSTEP};
use crate::node::vehicle::{VehicleConfig, VehicleSim};
use crate::safety::{Mode, StopReason};
use crate::wire::frame::RawFrame;
use serde::Serialize;
use std::time::Duration;

/// Ticks sent in `Done` before the loop ends (as `benthic run --exit-on-done`).
const DONE_TICKS: u32 = 3;

/// How the vehicle node and the core exchange samples and setpoints.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bus {
    /// Encoded into CAN frames and decoded again, as over SocketCAN.
    Frames,
    /// Handed over as they are (no quantisation by the DBC's scaling).
    Direct,
}

pub struct InProcLoop {
    core: RuntimeCore,
    sim: VehicleSim,
    bus: Bus,
    now: Duration,
    next_tick: Duration,
    period: Duration,
    to_core: Vec<RawFrame>,
    back: Vec<RawFrame>,
    samples: Vec<Stamped>,
    /// Foreign frames for the next step (fault injection, fuzzing).
    injected: Vec<RawFrame>,
    done_ticks: u32,
    ticks: u64,
    max_ticks: u64,
    /// Truth against the supervisor's reference (the re-planned one after a detour) of the
    /// cycle each tick reports, cycles 1..=N: as `benthic sim` has always measured.
    devs: Vec<Option<Deviation>>,
    /// Smallest distance from the footprint to an obstacle's true boundary after every
    /// substep; negative is a collision. `None` without obstacles.
    min_clearance_m: Option<f64>,
    /// The supervisor process is gone ([`Self::kill_core`]): the vehicle runs on alone.
    core_down: bool,
}

/// The per-cycle figures of `benthic sim` (time series, compute times, clearance), kept when a
/// step is given one; `clock` times the core (wall time for `sim`, a manual clock in tests).
pub struct Book<'c> {
    clock: &'c dyn Clock,
    pub records: Vec<CycleRecord>,
    /// Per tick before the last: the tick's compute time, the sensor ingestion since the
    /// previous tick, the controller's iterations.
    pub step_s: Vec<f64>,
    pub ingest_s: Vec<f64>,
    pub iterations: Vec<f64>,
    ingest_acc_s: f64,
    /// Ticks the book closes with (the last one only closes the books: its command would act
    /// after the run).
    last_tick: u64,
}

impl<'c> Book<'c> {
    pub fn new(clock: &'c dyn Clock, cycles: usize) -> Self {
        Self {
            clock,
            records: Vec::with_capacity(cycles + 1),
            step_s: Vec::with_capacity(cycles + 1),
            ingest_s: Vec::with_capacity(cycles + 1),
            iterations: Vec::with_capacity(cycles + 1),
            ingest_acc_s: 0.0,
            last_tick: cycles as u64,
        }
    }
}

/// What `benthic sim --record` reports.
#[derive(Debug, Clone, Serialize)]
pub struct InProcSummary {
    pub scenario: String,
    pub controller: &'static str,
    pub correction: bool,
    pub cycles: usize,
    pub ticks: u64,
    pub clock_s: f64,
    pub final_mode: Mode,
    pub stop_reason: Option<StopReason>,
    /// Cycles 1..=N compared (truth against the reference of the same cycle).
    pub cycles_compared: usize,
    pub tracking: TrackingMetrics,
    pub min_clearance_m: Option<f64>,
}

impl InProcLoop {
    /// The loop over the frame codec ([`Bus::Frames`]).
    pub fn new(core: RuntimeCore, sim: VehicleSim) -> Self {
        let period = core.supervisor().config().period;
        let cycles = sim.mission().scenario.cycles as u64;
        Self {
            core,
            sim,
            bus: Bus::Frames,
            now: Duration::ZERO,
            next_tick: Duration::ZERO,
            period,
            to_core: Vec::with_capacity(64),
            back: Vec::with_capacity(64),
            samples: Vec::with_capacity(64),
            injected: Vec::new(),
            done_ticks: 0,
            ticks: 0,
            // Room for the start (pose acquisition) and the final stop.
            max_ticks: cycles * 2 + 200,
            devs: vec![None; cycles as usize + 1],
            min_clearance_m: None,
            core_down: false,
        }
    }

    /// The supervisor dies (a SIGKILL, a power cut of the vehicle computer): from the next step
    /// the vehicle gets no setpoints (its drive stops on its own watchdog) and what it sends
    /// reaches no one, until [`Self::restart_core`].
    pub fn kill_core(&mut self) {
        self.core_down = true;
    }

    /// A new supervisor process takes over the bus now; it ticks from the next step.
    pub fn restart_core(&mut self, core: RuntimeCore) {
        self.core = core;
        self.core_down = false;
        self.next_tick = self.now;
    }

    /// See the field: the smallest footprint clearance so far (`None` without obstacles).
    pub fn min_clearance_m(&self) -> Option<f64> {
        self.min_clearance_m
    }

    pub fn with_bus(mut self, bus: Bus) -> Self {
        self.bus = bus;
        self
    }

    /// Builds the loop from a recipe as both processes would, over the frame codec, with the
    /// truth model already driving at time 0 for a flying start (the unattended supervisor of
    /// an in-process run tracks from its first tick).
    pub fn from_recipe(
        recipe: &crate::node::recipe::RunRecipe,
    ) -> Result<Self, crate::node::recipe::RecipeError> {
        let core = recipe.core()?;
        let m = recipe.mission()?;
        let launch = m.launch_setpoints(&recipe.calibration()?, recipe.correction);
        let codec = crate::wire::dbc::Codec::embedded()?;
        let cfg = VehicleConfig {
            launch_at_start: true,
            ..VehicleConfig::default()
        };
        let sim = VehicleSim::new(codec, m, launch, cfg).map_err(|e| {
            crate::node::recipe::RecipeError::Field {
                field: "scenario",
                value: e.to_string(),
                allowed: "a scenario the truth model accepts",
            }
        })?;
        Ok(Self::new(core, sim))
    }

    pub fn now(&self) -> Duration {
        self.now
    }

    pub fn core(&self) -> &RuntimeCore {
        &self.core
    }

    pub fn sim(&self) -> &VehicleSim {
        &self.sim
    }

    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// True once the run is over (Done for a few ticks, or the tick budget spent).
    pub fn finished(&self) -> bool {
        self.done_ticks >= DONE_TICKS || self.ticks >= self.max_ticks
    }

    /// Frames another node puts on the bus: received by the core in the next step, after the
    /// vehicle's ([`Bus::Frames`] only).
    pub fn inject(&mut self, frames: &[RawFrame]) {
        self.injected.extend_from_slice(frames);
    }

    pub fn core_mut(&mut self) -> &mut RuntimeCore {
        &mut self.core
    }

    /// One 10 ms step (see the module doc).
    pub fn step(&mut self, obs: &mut dyn Observer) {
        self.step_booked(obs, None);
    }

    /// [`Self::step`], returning the tick when one was due.
    pub fn step_tick(&mut self, obs: &mut dyn Observer) -> Option<Tick> {
        self.step_booked(obs, None)
    }

    /// [`Self::step`], keeping `book`'s figures; the tick when one was due.
    pub fn step_booked(
        &mut self,
        obs: &mut dyn Observer,
        mut book: Option<&mut Book<'_>>,
    ) -> Option<Tick> {
        let now = self.now;
        let before = self.sim.plant_time();
        match self.bus {
            Bus::Frames => {
                self.sim.advance(now, &mut self.to_core);
                self.to_core.append(&mut self.injected);
            }
            Bus::Direct => self.sim.advance_samples(now, &mut self.samples),
        }
        if self.core_down {
            self.to_core.clear();
            self.samples.clear();
            if self.sim.plant_time() > before {
                self.clearance();
            }
            self.now += SUBSTEP;
            return None;
        }
        // Ingestion is timed apart from the truth model: what the vehicle computer does.
        let t0 = book.as_ref().map(|b| b.clock.now());
        for f in self.to_core.drain(..) {
            obs.rx(&f, now);
            self.core.on_frame(&f, now);
        }
        for s in self.samples.drain(..) {
            self.core.on_input(&s);
        }
        if let (Some(b), Some(t0)) = (book.as_deref_mut(), t0) {
            b.ingest_acc_s += b.clock.now().saturating_sub(t0).as_secs_f64();
        }
        if self.sim.plant_time() > before {
            self.clearance();
        }
        let mut ticked = None;
        if now >= self.next_tick {
            let t1 = book.as_ref().map(|b| b.clock.now());
            let t = self.core.tick(now);
            let step_s = match (book.as_ref(), t1) {
                (Some(b), Some(t1)) => b.clock.now().saturating_sub(t1).as_secs_f64(),
                _ => 0.0,
            };
            obs.tick(now, &t, self.core.supervisor());
            match self.bus {
                Bus::Frames => {
                    obs.tx(&t.setpoint, now);
                    self.sim.on_frame(&t.setpoint, now, &mut self.back);
                    for s in t.status.into_iter().chain(t.progress) {
                        obs.tx(&s, now);
                        self.sim.on_frame(&s, now, &mut self.back);
                    }
                    self.to_core.append(&mut self.back);
                }
                Bus::Direct => {
                    let c = t.command;
                    self.sim.apply_setpoint(
                        WheelSpeeds::new(c.left_rad_s, c.right_rad_s),
                        c.enable,
                        now,
                        &mut self.samples,
                    );
                }
            }
            obs.truth(now, &self.sim.plant().state().pose);
            self.measure(&t);
            if let Some(b) = book {
                self.book_tick(b, &t, step_s, now);
            }
            self.ticks += 1;
            self.next_tick += self.period;
            if t.out.mode == Mode::Done {
                self.done_ticks += 1;
            }
            ticked = Some(t);
        }
        self.now += SUBSTEP;
        ticked
    }

    /// The deviation of the cycle `t` reports, once per cycle, while the truth model moves.
    fn measure(&mut self, t: &Tick) {
        let cycle = t.out.cycle;
        if self.sim.moving() && cycle >= 1 && cycle < self.devs.len() && self.devs[cycle].is_none()
        {
            let truth = self.sim.plant().state().pose;
            let reference = self.core.supervisor().reference().pose(cycle);
            self.devs[cycle] = Some(Deviation::of(&truth, &reference));
        }
    }

    fn clearance(&mut self) {
        let s = &self.sim.mission().scenario;
        let p = self.sim.plant().state().pose;
        for o in &s.obstacles {
            let c = footprint_clearance(
                &p,
                s.vehicle.length_m,
                s.vehicle.width_m,
                (o.centre_x_m, o.centre_y_m),
                o.radius_m,
            );
            self.min_clearance_m = Some(self.min_clearance_m.map_or(c, |m: f64| m.min(c)));
        }
    }

    fn book_tick(&self, b: &mut Book<'_>, t: &Tick, step_s: f64, now: Duration) {
        let state = self.sim.plant().state();
        let truth = state.pose;
        let cycle = t.out.cycle;
        let reference = self.core.supervisor().reference().pose(cycle);
        let iterations = t.out.control.as_ref().map_or(0, |c| c.iterations);
        if self.ticks < b.last_tick {
            b.step_s.push(step_s);
            b.ingest_s.push(std::mem::take(&mut b.ingest_acc_s));
            b.iterations.push(f64::from(iterations));
        }
        b.records.push(CycleRecord {
            cycle,
            t_s: now.as_secs_f64(),
            truth,
            reference,
            estimate: t.out.estimate,
            deviation: Deviation::of(&truth, &reference),
            nominal: t.out.nominal,
            setpoints: t.out.setpoints,
            wheels_true: state.wheels,
            mode: t.out.mode,
            step_time_s: step_s,
            iterations,
            disturbance: t.out.disturbance,
            current_true_mps: [state.current_east_mps, state.current_north_mps],
        });
    }

    /// Deviations of cycles 1..=N measured so far.
    pub fn deviations(&self) -> Vec<Deviation> {
        self.devs.iter().skip(1).flatten().copied().collect()
    }

    /// Runs to the end.
    pub fn run(&mut self, obs: &mut dyn Observer) {
        while !self.finished() {
            self.step(obs);
        }
    }

    pub fn summary(&self, correction: bool) -> InProcSummary {
        let m = self.sim.mission();
        let sup = self.core.supervisor();
        InProcSummary {
            scenario: m.scenario.name.clone(),
            controller: sup.config().controller.as_str(),
            correction,
            cycles: m.scenario.cycles,
            ticks: self.ticks,
            clock_s: self.now.as_secs_f64(),
            final_mode: sup.mode(),
            stop_reason: sup.stop_reason(),
            cycles_compared: self.deviations().len(),
            tracking: TrackingMetrics::from_deviations(&self.deviations()),
            min_clearance_m: self.min_clearance_m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::node::observe::NoObserver;
    use crate::node::recipe::RunRecipe;
    use crate::safety::SafetyConfig;
    use crate::supervisor::ControllerChoice;

    #[test]
    fn the_frame_loop_measures_what_the_direct_loop_measures() {
        let mut r = RunRecipe::builtin("case1", ControllerChoice::MpcKf);
        r.safety = SafetyConfig::unattended();
        let mut l = InProcLoop::from_recipe(&r).expect("loop");
        l.run(&mut NoObserver);
        let s = l.summary(true);
        assert_eq!(s.final_mode, Mode::Done);
        assert_eq!(s.cycles_compared, 100);
        let direct = crate::node::runner::run_closed_loop(
            &r.scenario().expect("scenario"),
            ControllerChoice::MpcKf,
            true,
            &crate::correction::Calibration::paper_2024(),
            &crate::node::clock::ManualClock::default(),
        )
        .expect("runs");
        // Only the bus differs: the DBC's quantisation of samples and setpoints.
        let (f, d) = (s.tracking, direct.tracking);
        assert!(
            (f.max_m - d.max_m).abs() <= 0.01 * d.max_m,
            "{f:?} vs {d:?}"
        );
        assert!(
            (f.rms_m - d.rms_m).abs() <= 0.01 * d.rms_m,
            "{f:?} vs {d:?}"
        );
    }
}

#[cfg(test)]
#[path = "restart_tests.rs"]
mod restart_tests;
