//! `benthic sim`'s runs: the one in-process loop (`node::inproc`) with the samples handed over
//! directly, and the per-cycle records, tracking, timing and clearance figures the tables,
//! CSV files and plots are made of. A wall clock is injected only to measure compute times.

use crate::correction::Calibration;
use crate::metrics::{Deviation, TimingStats, TrackingMetrics};
use crate::model::{Pose, WheelSpeeds};
use crate::node::clock::Clock;
use crate::node::core::RuntimeCore;
use crate::node::inproc::{Book, Bus, InProcLoop};
use crate::node::mission::{Mission, MissionError, StartMode};
use crate::node::observe::NoObserver;
use crate::node::vehicle::{VehicleConfig, VehicleSim};
use crate::safety::{Mode, SafetyConfig};
use crate::scenario::{Scenario, ScenarioError};
use crate::sim::SimError;
use crate::supervisor::{ControllerChoice, InputCounters, SupervisorError};
use crate::wire::dbc::{Codec, DbcError};
use serde::Serialize;
use std::time::Duration;
use thiserror::Error;

/// Plant integration substep: 100 Hz, twice the fastest sensor rate.
pub const SUBSTEP: Duration = Duration::from_millis(10);

#[derive(Debug, Error)]
pub enum RunError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Supervisor(#[from] SupervisorError),
    #[error("simulator: {0}")]
    Sim(#[from] SimError),
    #[error(transparent)]
    Mission(#[from] MissionError),
    #[error(transparent)]
    Dbc(#[from] DbcError),
    #[error("control period {period:?} is not a whole number of {SUBSTEP:?} substeps")]
    Period { period: Duration },
}

/// One control cycle of a run, for CSV and plots.
#[derive(Debug, Clone, Serialize)]
pub struct CycleRecord {
    pub cycle: usize,
    pub t_s: f64,
    pub truth: Pose,
    pub reference: Pose,
    pub estimate: Option<Pose>,
    pub deviation: Deviation,
    pub nominal: WheelSpeeds,
    pub setpoints: WheelSpeeds,
    pub wheels_true: WheelSpeeds,
    pub mode: Mode,
    pub step_time_s: f64,
    pub iterations: u32,
    /// The estimator's current and slip (`mpc-akf-d`).
    pub disturbance: Option<crate::estimate::DisturbanceEstimate>,
    /// The truth's current velocity [east, north] (m/s).
    pub current_true_mps: [f64; 2],
}

/// The result of one closed-loop run.
#[derive(Debug, Clone, Serialize)]
pub struct RunResult {
    pub controller: ControllerChoice,
    pub correction: bool,
    pub cycles: usize,
    pub tracking: TrackingMetrics,
    /// The control tick (`Supervisor::step_with`): advance the estimator to the tick, watchdogs,
    /// modes and the controller.
    pub timing: TimingStats,
    /// Sensor inputs into the estimator as they arrive (between ticks), summed per cycle.
    pub ingest: TimingStats,
    pub counters: InputCounters,
    pub final_mode: Mode,
    pub iterations_median: f64,
    /// Smallest distance from the vehicle footprint to any obstacle's true boundary over the run
    /// (every substep); negative means a collision. `None` without obstacles.
    pub min_clearance_m: Option<f64>,
    #[serde(skip)]
    pub records: Vec<CycleRecord>,
}

/// Runs `scenario` with one controller configuration: the in-process loop
/// ([`crate::node::inproc`]) with the samples handed over directly, the truth model driving
/// at the reference's initial wheel speeds from time 0 (as the peers set it up), an
/// unattended supervisor (auto-start, no surface link). `calibration` is what the controller
/// believes; the truth model uses its own curve (by default the paper's polynomial times
/// per-track factors).
pub fn run_closed_loop(
    scenario: &Scenario,
    controller: ControllerChoice,
    correction: bool,
    calibration: &Calibration,
    clock: &dyn Clock,
) -> Result<RunResult, RunError> {
    let period = scenario.period;
    let n_sub = (period.as_nanos() / SUBSTEP.as_nanos()) as usize;
    if n_sub == 0 || SUBSTEP * n_sub as u32 != period {
        return Err(RunError::Period { period });
    }
    let mission = Mission::new(scenario.clone(), None, StartMode::Flying)?;
    let sup = mission.supervisor(
        controller,
        correction,
        calibration,
        &SafetyConfig::unattended(),
        1.0,
    )?;
    let launch = mission.launch_setpoints(calibration, correction);
    let codec = Codec::embedded()?;
    let cfg = VehicleConfig {
        launch_at_start: true,
        ..VehicleConfig::default()
    };
    let vehicle = VehicleSim::new(codec.clone(), mission, launch, cfg)?;
    let mut lp = InProcLoop::new(RuntimeCore::new(codec, sup), vehicle).with_bus(Bus::Direct);
    let mut book = Book::new(clock, scenario.cycles);
    // Ticks 0..=N: the last only closes the books.
    while lp.ticks() <= scenario.cycles as u64 {
        lp.step_booked(&mut NoObserver, Some(&mut book));
    }
    let sup = lp.core().supervisor();
    // Samples k = 1..=N, as the peers measure: the state the k-th command produced.
    let devs: Vec<Deviation> = book.records[1..].iter().map(|r| r.deviation).collect();
    let mut iterations = book.iterations.clone();
    iterations.sort_by(f64::total_cmp);
    Ok(RunResult {
        controller,
        correction,
        cycles: scenario.cycles,
        tracking: TrackingMetrics::from_deviations(&devs),
        timing: TimingStats::from_samples(&book.step_s),
        ingest: TimingStats::from_samples(&book.ingest_s),
        counters: sup.counters(),
        final_mode: book.records.last().map_or(Mode::Standby, |r| r.mode),
        iterations_median: crate::metrics::percentile_sorted(&iterations, 50.0),
        min_clearance_m: lp.min_clearance_m(),
        records: book.records,
    })
}
