//! The closed loop of `benthic sim`: truth-model plant and sensors around the supervisor core, on a
//! simulated clock (no sleeping). A wall clock is injected only to measure the core's compute time.

use crate::correction::Calibration;
use crate::inputs::Stamped;
use crate::io::clock::Clock;
use crate::metrics::{Deviation, TimingStats, TrackingMetrics, footprint_clearance};
use crate::model::{Pose, WheelSpeeds};
use crate::route::replan::Replanner;
use crate::safety::Mode;
use crate::scenario::{Scenario, ScenarioError};
use crate::sim::plant::Plant;
use crate::sim::sensors::Sensors;
use crate::sim::{SimError, SpeedCurve};
use crate::supervisor::{
    ControllerChoice, InputCounters, Supervisor, SupervisorConfig, SupervisorError,
};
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
    #[error("re-planning: {0}")]
    Replan(String),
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

/// Runs `scenario` with one controller configuration. `calibration` is what the controller believes;
/// the truth model uses its own curve (by default the paper's polynomial times per-track factors).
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
    let reference = scenario.reference()?;
    let cfg = SupervisorConfig {
        vehicle: scenario.vehicle,
        period,
        controller,
        correction,
        mpc: scenario.mpc.clone(),
        nmpc: scenario.nmpc.clone(),
        limits: scenario.input_limits(),
        estimator: scenario.estimator,
    };
    let u_r0 = reference.input(0);
    let mut sup = Supervisor::new(cfg, reference, calibration.clone(), u_r0)?;
    if !scenario.obstacles.is_empty() {
        let replanner = Replanner::new(
            scenario.path.clone(),
            scenario.obstacles.clone(),
            scenario.replan,
        )
        .map_err(|e| RunError::Replan(e.to_string()))?;
        sup = sup.with_replanner(replanner, scenario.speed_mps);
    }
    let route_start = scenario.path.start();
    let off = scenario.initial_offset;
    let start = Pose::new(
        route_start.x_m + off.x_m,
        route_start.y_m + off.y_m,
        route_start.heading_rad + off.heading_rad,
    );
    // The vehicle is already driving at the reference speed, as in the peers' set-up.
    let (l0, _) = sup.correct(crate::inputs::Track::Left, u_r0.left_rad_s);
    let (r0, _) = sup.correct(crate::inputs::Track::Right, u_r0.right_rad_s);
    let truth_curves = match scenario.truth.speed_curve {
        SpeedCurve::Paper => Calibration::paper_2024(),
        SpeedCurve::Nominal => Calibration::nominal(scenario.vehicle.wheel_radius_m),
    };
    let mut plant = Plant::new(
        scenario.vehicle,
        &scenario.truth,
        Box::new(truth_curves.left.clone()),
        Box::new(truth_curves.right.clone()),
        start,
        WheelSpeeds::new(l0, r0),
        scenario.seed,
    )?;
    let mut sensors = Sensors::new(&scenario.sensors, scenario.vehicle, scenario.seed)?;

    let dt_s = SUBSTEP.as_secs_f64();
    let mut inbox: Vec<Stamped> = Vec::with_capacity(512);
    let mut now = Duration::ZERO;
    sensors.poll(now, plant.state(), &mut inbox);
    // Inputs go into the estimator as they arrive, as in `benthic run`; the tick then only
    // finishes the estimate and runs the controller. Timed apart, so that both are reported.
    let mut ingest_s = 0.0;
    let ingest = |sup: &mut Supervisor, inbox: &mut Vec<Stamped>, acc: &mut f64| {
        let t0 = clock.now();
        for s in inbox.drain(..) {
            sup.ingest(&s);
        }
        *acc += clock.now().saturating_sub(t0).as_secs_f64();
    };
    ingest(&mut sup, &mut inbox, &mut ingest_s);
    let mut ingest_times = Vec::with_capacity(scenario.cycles + 1);
    let mut records = Vec::with_capacity(scenario.cycles + 1);
    let mut step_times = Vec::with_capacity(scenario.cycles + 1);
    let mut iterations = Vec::with_capacity(scenario.cycles + 1);
    let mut final_mode = Mode::Standby;
    let mut min_clearance: Option<f64> = None;
    for cycle in 0..=scenario.cycles {
        let t0 = clock.now();
        let out = sup.step(now, &[]);
        let step_s = clock.now().saturating_sub(t0).as_secs_f64();
        let truth = plant.state().pose;
        let reference = sup.reference().pose(cycle);
        let iters = out.control.as_ref().map_or(0, |c| c.iterations);
        final_mode = out.mode;
        // Cycle `cycles` only closes the books: its command would act after the run.
        if cycle < scenario.cycles {
            step_times.push(step_s);
            ingest_times.push(std::mem::take(&mut ingest_s));
            iterations.push(f64::from(iters));
        }
        records.push(CycleRecord {
            cycle,
            t_s: now.as_secs_f64(),
            truth,
            reference,
            estimate: out.estimate,
            deviation: Deviation::of(&truth, &reference),
            nominal: out.nominal,
            setpoints: out.setpoints,
            wheels_true: plant.state().wheels,
            mode: out.mode,
            step_time_s: step_s,
            iterations: iters,
            disturbance: out.disturbance,
            current_true_mps: [
                plant.state().current_east_mps,
                plant.state().current_north_mps,
            ],
        });
        if cycle == scenario.cycles {
            break;
        }
        for _ in 0..n_sub {
            plant.step(out.setpoints, dt_s);
            now += SUBSTEP;
            sensors.poll(now, plant.state(), &mut inbox);
            ingest(&mut sup, &mut inbox, &mut ingest_s);
            let p = plant.state().pose;
            for o in &scenario.obstacles {
                let c = footprint_clearance(
                    &p,
                    scenario.vehicle.length_m,
                    scenario.vehicle.width_m,
                    (o.centre_x_m, o.centre_y_m),
                    o.radius_m,
                );
                min_clearance = Some(min_clearance.map_or(c, |m: f64| m.min(c)));
            }
        }
    }
    // Samples k = 1..=N, as the peers measure: the state the k-th command produced.
    let devs: Vec<Deviation> = records[1..].iter().map(|r| r.deviation).collect();
    iterations.sort_by(f64::total_cmp);
    Ok(RunResult {
        controller,
        correction,
        cycles: scenario.cycles,
        tracking: TrackingMetrics::from_deviations(&devs),
        timing: TimingStats::from_samples(&step_times),
        ingest: TimingStats::from_samples(&ingest_times),
        counters: sup.counters(),
        final_mode,
        iterations_median: crate::metrics::percentile_sorted(&iterations, 50.0),
        min_clearance_m: min_clearance,
        records,
    })
}

/// The truth model's track response is a calibration curve (the paper's polynomial) — the same
/// type the controller believes in, scaled per track by the truth model's own factors.
impl crate::sim::TrackResponse for crate::correction::TrackCurve {
    fn track_speed_mps(&self, wheel_rad_s: f64) -> f64 {
        crate::correction::TrackCurve::track_speed_mps(self, wheel_rad_s)
    }
}
