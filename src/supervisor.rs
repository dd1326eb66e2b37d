//! The supervisor core: one pure `step(now, inputs) -> outputs` wiring estimator → reference → MPC →
//! correction → setpoints, with the mode machine deciding when to stop. No I/O, no clock.

use crate::control::mpc::LtvMpc;
use crate::control::{
    ControlError, ControlOutput, Controller, InputLimits, MpcConfig, Nmpc, NmpcConfig, NmpcRti,
    ReferenceWindow, SolveOutcome,
};
use crate::correction::{Calibration, CorrectionFlag};
use crate::estimate::{
    EstimateError, EstimatorConfig, EstimatorKind, PoseFilter, PositionSource, UpdateOutcome,
};
use crate::inputs::{SensorInput, Stamped, Track};
use crate::model::{BodyRates, Pose, VehicleParams, WheelSpeeds, wrap_angle};
use crate::route::path::Reference;
use crate::route::replan::{ReplanOutcome, Replanner};
use crate::safety::{Mode, ModeMachine, StopReason, TickEvents};
use serde::{Deserialize, Serialize};
use std::time::Duration;
use thiserror::Error;

/// Which pose source feeds the MPC (the paper's three configurations).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum ControllerChoice {
    /// MPC on the raw measurements: the latest INS position fix, dead-reckoned with the wheel
    /// odometry since it arrived, and the latest INS heading (no filtering).
    #[serde(rename = "mpc")]
    Mpc,
    /// MPC on a Kalman-filtered pose.
    #[serde(rename = "mpc-kf")]
    MpcKf,
    /// MPC on an adaptive-Kalman-filtered pose.
    #[serde(rename = "mpc-akf")]
    MpcAkf,
    /// Nonlinear MPC (SQP to convergence) on the raw measurements, the paper's NMPC row.
    #[serde(rename = "nmpc")]
    Nmpc,
    /// Real-time-iteration NMPC: one SQP step per cycle, warm-started by shifting.
    #[serde(rename = "nmpc-rti")]
    NmpcRti,
}

impl ControllerChoice {
    pub const ALL: [ControllerChoice; 5] = [
        Self::Mpc,
        Self::MpcKf,
        Self::MpcAkf,
        Self::Nmpc,
        Self::NmpcRti,
    ];
    /// The paper's three LTV-MPC configurations (Table 2).
    pub const PAPER: [ControllerChoice; 3] = [Self::Mpc, Self::MpcKf, Self::MpcAkf];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Mpc => "mpc",
            Self::MpcKf => "mpc-kf",
            Self::MpcAkf => "mpc-akf",
            Self::Nmpc => "nmpc",
            Self::NmpcRti => "nmpc-rti",
        }
    }

    /// Display name as in the paper's Table 2.
    pub fn label(self) -> &'static str {
        match self {
            Self::Mpc => "MPC",
            Self::MpcKf => "MPC+KF",
            Self::MpcAkf => "MPC+AKF",
            Self::Nmpc => "NMPC",
            Self::NmpcRti => "NMPC-RTI",
        }
    }

    pub fn estimator(self) -> Option<EstimatorKind> {
        match self {
            Self::Mpc | Self::Nmpc | Self::NmpcRti => None,
            Self::MpcKf => Some(EstimatorKind::Kalman),
            Self::MpcAkf => Some(EstimatorKind::Adaptive),
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.as_str() == s)
    }
}

/// Errors building a supervisor.
#[derive(Debug, Error)]
pub enum SupervisorError {
    #[error("controller: {0}")]
    Control(#[from] ControlError),
    #[error("estimator: {0}")]
    Estimate(#[from] EstimateError),
    #[error("reference has {have} samples, the horizon needs at least {need}")]
    ShortReference { have: usize, need: usize },
}

/// Everything the supervisor needs to know, validated by its producers.
#[derive(Debug, Clone)]
pub struct SupervisorConfig {
    pub vehicle: VehicleParams,
    pub period: Duration,
    pub controller: ControllerChoice,
    /// Map MPC wheel speeds through f⁻¹ (and odometry through f); off = nominal r·ω everywhere.
    pub correction: bool,
    pub mpc: MpcConfig,
    pub nmpc: NmpcConfig,
    pub limits: InputLimits,
    pub estimator: EstimatorConfig,
}

/// Counters of inputs the core refused, for status frames and logs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct InputCounters {
    pub accepted: u64,
    pub rejected_invalid: u64,
    pub rejected_outlier: u64,
    pub rejected_too_old: u64,
    pub solver_fallbacks: u64,
    pub solver_exhausted: u64,
    pub corrections_clamped: u64,
}

/// What one tick produced.
#[derive(Debug, Clone)]
pub struct StepOutput {
    pub cycle: usize,
    pub mode: Mode,
    pub stop_reason: Option<StopReason>,
    /// Motor setpoints actually commanded (after correction), rad/s.
    pub setpoints: WheelSpeeds,
    /// The MPC's nominal wheel speeds (before correction), rad/s.
    pub nominal: WheelSpeeds,
    pub estimate: Option<Pose>,
    pub reference: Pose,
    pub control: Option<ControlOutput>,
    pub correction_flags: [CorrectionFlag; 2],
}

#[derive(Debug, Clone, Copy, Default)]
struct Latest {
    heading_rad: Option<f64>,
    position: Option<(f64, f64)>,
    wheel_rad_s: [Option<f64>; 2],
}

/// The supervisor core.
pub struct Supervisor {
    cfg: SupervisorConfig,
    reference: Reference,
    mpc: Box<dyn Controller + Send>,
    filter: Option<PoseFilter>,
    calibration: Calibration,
    latest: Latest,
    /// Continuous version of the INS heading (the INS reports it wrapped).
    unwrapped_heading: Option<f64>,
    /// Time up to which `latest.position` has been dead-reckoned (raw pass-through only).
    reckoned_to: Duration,
    /// Body rates from the latest encoder frames, held until the next ones.
    odometry: BodyRates,
    u_prev: WheelSpeeds,
    modes: ModeMachine,
    start: Option<Duration>,
    counters: InputCounters,
    replan: Option<OnlineReplan>,
}

/// Online re-planning state: the re-planner and what re-sampling its route needs.
struct OnlineReplan {
    replanner: Replanner,
    speed_mps: f64,
    pad: usize,
    blocked: bool,
}

impl Supervisor {
    /// `initial_wheels` are the nominal wheel speeds the vehicle is driving at (zero from rest).
    pub fn new(
        cfg: SupervisorConfig,
        reference: Reference,
        calibration: Calibration,
        initial_wheels: WheelSpeeds,
    ) -> Result<Self, SupervisorError> {
        let need = cfg.mpc.np + 1;
        if reference.len() < need {
            return Err(SupervisorError::ShortReference {
                have: reference.len(),
                need,
            });
        }
        let mpc: Box<dyn Controller + Send> = match cfg.controller {
            ControllerChoice::Nmpc => Box::new(Nmpc::new(
                cfg.vehicle,
                &cfg.mpc,
                &cfg.nmpc,
                cfg.limits,
                cfg.period,
            )?),
            ControllerChoice::NmpcRti => Box::new(NmpcRti::new(
                cfg.vehicle,
                &cfg.mpc,
                &cfg.nmpc,
                cfg.limits,
                cfg.period,
            )?),
            _ => Box::new(LtvMpc::new(cfg.vehicle, &cfg.mpc, cfg.limits, cfg.period)?),
        };
        Ok(Self {
            cfg,
            reference,
            mpc,
            filter: None,
            calibration,
            latest: Latest::default(),
            unwrapped_heading: None,
            reckoned_to: Duration::ZERO,
            odometry: BodyRates::default(),
            u_prev: initial_wheels,
            modes: ModeMachine::default(),
            start: None,
            counters: InputCounters::default(),
            replan: None,
        })
    }

    /// Enables online re-planning: obstacles enter the route as they come within the
    /// re-planner's look-ahead, and the reference is re-sampled from the new route. Detours only
    /// change the route beyond the horizon, so the samples already being tracked stay the same.
    pub fn with_replanner(mut self, replanner: Replanner, speed_mps: f64) -> Self {
        self.replan = Some(OnlineReplan {
            replanner,
            speed_mps,
            pad: self.reference.len().saturating_sub(self.reference.cycles()),
            blocked: false,
        });
        self
    }

    /// The route being followed, when re-planning is on.
    pub fn route(&self) -> Option<&crate::route::path::Path> {
        self.replan.as_ref().map(|r| r.replanner.path())
    }

    fn replan_tick(&mut self, pose: &Pose) {
        let Some(rp) = self.replan.as_mut() else {
            return;
        };
        match rp.replanner.update(pose) {
            ReplanOutcome::Unchanged => {}
            ReplanOutcome::Replanned { .. } => {
                match Reference::sample(
                    rp.replanner.path(),
                    &self.cfg.vehicle,
                    rp.speed_mps,
                    self.cfg.period.as_secs_f64(),
                    self.reference.cycles(),
                    rp.pad.saturating_sub(1),
                ) {
                    Ok(r) => self.reference = r,
                    Err(e) => {
                        tracing::error!(error = %e, "re-planned route cannot be sampled");
                        rp.blocked = true;
                    }
                }
            }
            ReplanOutcome::Refused(e) => {
                tracing::error!(error = %e, "obstacle ahead and no detour: stopping");
                rp.blocked = true;
            }
        }
    }

    pub fn counters(&self) -> InputCounters {
        self.counters
    }

    pub fn mode(&self) -> Mode {
        self.modes.mode()
    }

    pub fn reference(&self) -> &Reference {
        &self.reference
    }

    pub fn config(&self) -> &SupervisorConfig {
        &self.cfg
    }

    /// Motor setpoint for a desired nominal wheel speed of one track.
    pub fn correct(&self, track: Track, nominal_rad_s: f64) -> (f64, CorrectionFlag) {
        if !self.cfg.correction {
            return (nominal_rad_s, CorrectionFlag::InRange);
        }
        let curve = match track {
            Track::Left => &self.calibration.left,
            Track::Right => &self.calibration.right,
        };
        let c = curve.wheel_speed_for(self.cfg.vehicle.wheel_radius_m * nominal_rad_s);
        (c.wheel_speed_rad_s, c.flag)
    }

    fn track_speed(&self, track: Track, wheel_rad_s: f64) -> f64 {
        if !self.cfg.correction {
            return self.cfg.vehicle.wheel_radius_m * wheel_rad_s;
        }
        match track {
            Track::Left => self.calibration.left.track_speed_mps(wheel_rad_s),
            Track::Right => self.calibration.right.track_speed_mps(wheel_rad_s),
        }
    }

    fn ingest(&mut self, s: &Stamped) {
        let t = s.received_at;
        match s.input {
            SensorInput::Encoder {
                track,
                wheel_speed_rad_s,
                ..
            } => {
                if !wheel_speed_rad_s.is_finite() {
                    self.reject_invalid("encoder");
                    return;
                }
                match self.filter.as_mut() {
                    Some(f) => f.predict_to(t, self.odometry),
                    None => self.dead_reckon(t),
                }
                let i = match track {
                    Track::Left => 0,
                    Track::Right => 1,
                };
                self.latest.wheel_rad_s[i] = Some(wheel_speed_rad_s);
                if let [Some(l), Some(r)] = self.latest.wheel_rad_s {
                    let (vl, vr) = (
                        self.track_speed(Track::Left, l),
                        self.track_speed(Track::Right, r),
                    );
                    self.odometry = self.cfg.vehicle.body_rates_from_tracks(vl, vr);
                }
                self.counters.accepted += 1;
            }
            SensorInput::InsAttitude {
                heading_rad,
                heading_sigma_rad,
                ..
            } => {
                if !(heading_rad.is_finite() && heading_sigma_rad.is_finite()) {
                    self.reject_invalid("ins attitude");
                    return;
                }
                let h = match self.unwrapped_heading {
                    Some(prev) => prev + wrap_angle(heading_rad - prev),
                    None => heading_rad,
                };
                self.unwrapped_heading = Some(h);
                self.latest.heading_rad = Some(h);
                if let Some(f) = self.filter.as_mut() {
                    f.predict_to(t, self.odometry);
                    let out = f.update_heading(t, heading_rad, heading_sigma_rad);
                    self.count(out);
                } else {
                    self.counters.accepted += 1;
                }
            }
            SensorInput::InsPosition {
                east_m,
                north_m,
                sigma_m,
                valid_at,
            } => self.ingest_fix(t, PositionSource::Ins, valid_at, east_m, north_m, sigma_m),
            SensorInput::UsblFix {
                east_m,
                north_m,
                sigma_m,
                valid_at,
            } => self.ingest_fix(t, PositionSource::Usbl, valid_at, east_m, north_m, sigma_m),
        }
    }

    fn ingest_fix(
        &mut self,
        t: Duration,
        source: PositionSource,
        valid_at: Duration,
        east_m: f64,
        north_m: f64,
        sigma_m: f64,
    ) {
        if !(east_m.is_finite() && north_m.is_finite() && sigma_m.is_finite()) {
            self.reject_invalid("position fix");
            return;
        }
        // The raw pass-through (plain MPC) trusts only the INS position; USBL fixes are late
        // and metres off, so without a filter they would make things worse.
        if matches!(source, PositionSource::Ins) || self.latest.position.is_none() {
            self.latest.position = Some((east_m, north_m));
            self.reckoned_to = t;
        }
        if let Some(f) = self.filter.as_mut() {
            f.predict_to(t, self.odometry);
            let out = f.update_position(source, valid_at, east_m, north_m, sigma_m);
            self.count(out);
        } else {
            self.counters.accepted += 1;
        }
    }

    /// Advances the raw position with the held odometry (pass-through mode only), so a 10 Hz
    /// control loop on 1 Hz fixes does not act on a position up to a second old.
    fn dead_reckon(&mut self, t: Duration) {
        if t <= self.reckoned_to {
            return;
        }
        let dt_s = (t - self.reckoned_to).as_secs_f64();
        self.reckoned_to = t;
        if let (Some((x, y)), Some(h)) = (self.latest.position, self.latest.heading_rad) {
            let p = crate::model::euler_step_rates(Pose::new(x, y, h), self.odometry, dt_s);
            self.latest.position = Some((p.x_m, p.y_m));
        }
    }

    fn reject_invalid(&mut self, what: &'static str) {
        self.counters.rejected_invalid += 1;
        tracing::warn!(input = what, "non-finite sensor value rejected");
    }

    fn count(&mut self, out: UpdateOutcome) {
        match out {
            UpdateOutcome::Accepted { .. } => self.counters.accepted += 1,
            UpdateOutcome::RejectedOutlier { .. } => self.counters.rejected_outlier += 1,
            UpdateOutcome::TooOld => self.counters.rejected_too_old += 1,
            UpdateOutcome::Invalid => self.counters.rejected_invalid += 1,
        }
    }

    /// Starts the filter once heading and position are both known.
    fn try_initialise(&mut self, now: Duration) -> Result<(), SupervisorError> {
        if self.filter.is_some() {
            return Ok(());
        }
        let (Some(kind), Some(h), Some((x, y))) = (
            self.cfg.controller.estimator(),
            self.latest.heading_rad,
            self.latest.position,
        ) else {
            return Ok(());
        };
        self.filter = Some(PoseFilter::new(
            kind,
            &self.cfg.estimator,
            Pose::new(x, y, h),
            None,
            now,
        )?);
        Ok(())
    }

    fn current_pose(&mut self, now: Duration) -> Option<Pose> {
        match self.filter.as_mut() {
            Some(f) => {
                f.predict_to(now, self.odometry);
                Some(f.pose())
            }
            None if self.cfg.controller.estimator().is_none() => {
                self.dead_reckon(now);
                let (x, y) = self.latest.position?;
                Some(Pose::new(x, y, self.latest.heading_rad?))
            }
            None => None,
        }
    }

    /// One control tick at time `now`: ingest the inputs received since the last tick (in arrival
    /// order), then estimate, control and correct.
    pub fn step(&mut self, now: Duration, inputs: &[Stamped]) -> StepOutput {
        for s in inputs {
            self.ingest(s);
        }
        if let Err(e) = self.try_initialise(now) {
            tracing::warn!(error = %e, "estimator could not start");
        }
        let pose = self.current_pose(now);
        let start = *self.start.get_or_insert(now);
        let period_s = self.cfg.period.as_secs_f64();
        let cycle = ((now.saturating_sub(start)).as_secs_f64() / period_s).round() as usize;
        let reference_pose = self.reference.pose(cycle);

        if let Some(p) = pose.filter(|p| p.is_finite()) {
            self.replan_tick(&p);
        }
        let mut events = TickEvents {
            route_blocked: self.replan.as_ref().is_some_and(|r| r.blocked),
            pose_available: pose.is_some(),
            route_complete: cycle >= self.reference.cycles(),
            estimate_invalid: pose.is_some_and(|p| !p.is_finite()),
            ..TickEvents::default()
        };
        let control = match (
            self.modes.mode(),
            events.route_complete,
            pose.filter(|p| p.is_finite()),
        ) {
            (Mode::Standby | Mode::Tracking, false, Some(p)) => {
                Some(self.run_mpc(cycle, &p, &mut events))
            }
            _ => None,
        };
        let mut mode = self.modes.update(events);
        let nominal = match (mode, &control) {
            (Mode::Tracking, Some(c)) => c.command,
            (Mode::Standby, _) => WheelSpeeds::ZERO,
            _ => self.ramp_down(),
        };
        if matches!(mode, Mode::Stopping) && nominal == WheelSpeeds::ZERO {
            mode = self.modes.update(TickEvents {
                at_rest: true,
                ..events
            });
        }
        self.u_prev = nominal;
        let (l, fl) = self.correct(Track::Left, nominal.left_rad_s);
        let (r, fr) = self.correct(Track::Right, nominal.right_rad_s);
        if [fl, fr]
            .iter()
            .any(|f| matches!(f, CorrectionFlag::Clamped))
        {
            self.counters.corrections_clamped += 1;
        }
        StepOutput {
            cycle,
            mode,
            stop_reason: self.modes.reason(),
            setpoints: WheelSpeeds::new(l, r),
            nominal,
            estimate: pose,
            reference: reference_pose,
            control,
            correction_flags: [fl, fr],
        }
    }

    fn run_mpc(&mut self, cycle: usize, pose: &Pose, events: &mut TickEvents) -> ControlOutput {
        let out = match self.reference.window(cycle, self.cfg.mpc.np) {
            Some((poses, inputs)) => {
                self.mpc
                    .step(pose, self.u_prev, &ReferenceWindow { poses, inputs })
            }
            None => unreachable_window(self.mpc.as_mut(), pose, self.u_prev),
        };
        match out.outcome {
            SolveOutcome::Fallback(f) => {
                self.counters.solver_fallbacks += 1;
                tracing::warn!(failure = ?f, cycle, "MPC failed, shifted previous plan applied");
            }
            SolveOutcome::Exhausted(f) => {
                self.counters.solver_exhausted += 1;
                tracing::error!(failure = ?f, cycle, "MPC exhausted, controlled stop");
                events.solver_exhausted = true;
            }
            _ => {}
        }
        out
    }

    /// Steps the previous command toward zero by at most the rate limit.
    fn ramp_down(&self) -> WheelSpeeds {
        self.cfg.limits.decelerate(self.u_prev)
    }
}

/// The reference is padded past the route's end and tracking stops at the end, so a short window
/// means a logic error; answer it like a solver failure instead of panicking.
fn unreachable_window(mpc: &mut dyn Controller, pose: &Pose, u_prev: WheelSpeeds) -> ControlOutput {
    tracing::error!("reference window shorter than the horizon");
    mpc.step(
        pose,
        u_prev,
        &ReferenceWindow {
            poses: &[],
            inputs: &[],
        },
    )
}
