//! The closed loop of `benthic run` + `benthic vehicle-sim` in one process, on virtual time:
//! the vehicle node and the runtime core exchange [`RawFrame`]s with a fixed event order and no
//! clock at all (used by `benthic sim --record` and the replay benchmark).
//!
//! Each 10 ms step at time t: the vehicle integrates to t and its frames are received by the
//! core at t; then, if a tick is due, the core ticks at t and its setpoint and status frames
//! reach the vehicle at t (its answers are received by the core in the next step).

use crate::io::frame::RawFrame;
use crate::metrics::TrackingMetrics;
use crate::record::Recorder;
use crate::runtime::core::RuntimeCore;
use crate::runtime::vehicle::{VehicleConfig, VehicleSim};
use crate::safety::{Mode, StopReason};
use crate::sim::runner::SUBSTEP;
use serde::Serialize;
use std::time::Duration;

/// Ticks sent in `Done` before the loop ends (as `benthic run --exit-on-done`).
const DONE_TICKS: u32 = 3;

pub struct InProcLoop {
    core: RuntimeCore,
    sim: VehicleSim,
    now: Duration,
    next_tick: Duration,
    period: Duration,
    to_core: Vec<RawFrame>,
    back: Vec<RawFrame>,
    /// Foreign frames for the next step (fault injection, fuzzing).
    injected: Vec<RawFrame>,
    done_ticks: u32,
    ticks: u64,
    max_ticks: u64,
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
}

impl InProcLoop {
    pub fn new(core: RuntimeCore, sim: VehicleSim) -> Self {
        let period = core.supervisor().config().period;
        let cycles = sim.mission().scenario.cycles as u64;
        Self {
            core,
            sim,
            now: Duration::ZERO,
            next_tick: Duration::ZERO,
            period,
            to_core: Vec::with_capacity(64),
            back: Vec::with_capacity(64),
            injected: Vec::new(),
            done_ticks: 0,
            ticks: 0,
            // Room for the start (pose acquisition) and the final stop.
            max_ticks: cycles * 2 + 200,
        }
    }

    /// Builds the loop from a mission as both processes would.
    pub fn from_recipe(
        recipe: &crate::record::recipe::RunRecipe,
    ) -> Result<Self, crate::record::recipe::RecipeError> {
        let core = recipe.core()?;
        let m = recipe.mission()?;
        let launch = m.launch_setpoints(&recipe.calibration()?, recipe.correction);
        let codec = crate::io::dbc::Codec::embedded()?;
        let sim = VehicleSim::new(codec, m, launch, VehicleConfig::default()).map_err(|e| {
            crate::record::recipe::RecipeError::Field {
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

    /// True once the run is over (Done for a few ticks, or the tick budget spent).
    pub fn finished(&self) -> bool {
        self.done_ticks >= DONE_TICKS || self.ticks >= self.max_ticks
    }

    /// Frames another node puts on the bus: received by the core in the next step, after the
    /// vehicle's.
    pub fn inject(&mut self, frames: &[RawFrame]) {
        self.injected.extend_from_slice(frames);
    }

    /// One 10 ms step (see the module doc).
    pub fn step(&mut self, rec: &mut dyn Recorder) {
        let now = self.now;
        self.sim.advance(now, &mut self.to_core);
        self.to_core.append(&mut self.injected);
        for f in self.to_core.drain(..) {
            rec.rx(&f, now);
            self.core.on_frame(&f, now);
        }
        if now >= self.next_tick {
            let t = self.core.tick(now);
            self.ticks += 1;
            rec.tick(now, &t, self.core.supervisor());
            rec.tx(&t.setpoint, now);
            self.sim.on_frame(&t.setpoint, now, &mut self.back);
            if let Some(s) = t.status {
                rec.tx(&s, now);
                self.sim.on_frame(&s, now, &mut self.back);
            }
            rec.truth(now, &self.sim.plant().state().pose);
            self.to_core.append(&mut self.back);
            self.next_tick += self.period;
            if t.out.mode == Mode::Done {
                self.done_ticks += 1;
            }
        }
        self.now += SUBSTEP;
    }

    /// Runs to the end.
    pub fn run(&mut self, rec: &mut dyn Recorder) {
        while !self.finished() {
            self.step(rec);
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
            cycles_compared: self.sim.deviations().len(),
            tracking: self.sim.tracking(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::NoRecorder;
    use crate::record::recipe::RunRecipe;
    use crate::safety::SafetyConfig;
    use crate::supervisor::ControllerChoice;

    #[test]
    fn case1_in_process_completes_within_the_vcan_figures() {
        let mut r = RunRecipe::builtin("case1", ControllerChoice::MpcKf);
        r.safety = SafetyConfig::unattended();
        let mut l = InProcLoop::from_recipe(&r).expect("loop");
        l.run(&mut NoRecorder);
        let s = l.summary(true);
        assert_eq!(s.final_mode, Mode::Done);
        assert_eq!(s.cycles_compared, 100);
        // vcan (docs/can.md): max 0.45–0.51 m, RMS 0.28–0.30 m; `benthic sim`: max 0.36 m.
        assert!(s.tracking.max_m < 0.55 && s.tracking.rms_m < 0.32, "{s:?}");
    }
}
