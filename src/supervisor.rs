//! The supervisor core: one pure `step(now, inputs) -> outputs` wiring estimator → reference → MPC →
//! correction → setpoints, with the watchdogs, surface commands and mode machine deciding when to
//! start and how to stop. No I/O, no clock: every time is passed in.
//!
//! Route clock: cycle 0 is the tick that first enters Tracking (in `benthic sim` the first tick);
//! the clock pauses outside Tracking/Avoiding/Stopping, so a hold resumes where it stopped, and
//! the progress governor holds it while the vehicle lags behind (`supervisor/progress.rs`).

use crate::control::{
    ControlError, ControlOutput, Controller, Disturbance, InputLimits, MpcConfig, NmpcConfig,
    ReferenceWindow, SolveOutcome,
};
use crate::correction::{Calibration, CorrectionFlag};
use crate::estimate::{DisturbanceEstimate, EstimateError, EstimatorConfig, PoseFilter};
use crate::inputs::{Stamped, Track};
use crate::model::{BodyRates, Pose, VehicleParams, WheelSpeeds};
use crate::route::path::Reference;
use crate::route::replan::{ReplanOutcome, Replanner};
use crate::safety::FaultBits;
use crate::safety::{
    Mode, ModeMachine, SafetyConfig, SafetyError, StopKind, StopReason, TickEvents,
};
use serde::Serialize;
use std::time::Duration;
use thiserror::Error;

mod ack;
mod choice;
mod faults;
mod ingest;
pub mod progress;
mod rejoin;
pub use rejoin::JoinReport;
mod query;
pub mod resume;
mod retune;
mod watch;
pub use choice::ControllerChoice;
use choice::{build_controller, unreachable_window};
pub use faults::FailWindow;
pub use watch::{CommandCounters, StampedCommand};
use watch::{CommandGate, Watchdogs, hold_cycle};

/// Errors building a supervisor.
#[derive(Debug, Error)]
pub enum SupervisorError {
    #[error("controller: {0}")]
    Control(#[from] ControlError),
    #[error("estimator: {0}")]
    Estimate(#[from] EstimateError),
    #[error("reference has {have} samples, the horizon needs at least {need}")]
    ShortReference { have: usize, need: usize },
    #[error(transparent)]
    Safety(#[from] SafetyError),
    #[error(
        "safety.command_max_age_s = {value_s} is shorter than the control period {period_s} s; commands would expire before their tick"
    )]
    CommandAgeBelowPeriod { value_s: f64, period_s: f64 },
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
    /// Ticks on which the drive was found not following its setpoints (each one a stop).
    pub drive_unresponsive: u64,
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
    /// Active faults (the live watchdog conditions and the latched stop reason).
    pub faults: FaultBits,
    /// The drive may move (tracking or ramping down); false at rest, in a fault and on e-stop.
    pub drive_enabled: bool,
    /// Current and slip estimates (`mpc-akf-d` only).
    pub disturbance: Option<DisturbanceEstimate>,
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
    /// Route progress: the clock, paused outside driving and held by the progress governor.
    clock: progress::RouteClock,
    counters: InputCounters,
    watch: Watchdogs,
    ack: ack::DriveAck,
    gate: CommandGate,
    /// An undecodable EStop arrived since the last tick.
    pending_estop: bool,
    /// Cycles at which route segments end (for "finish the segment, then hold").
    segment_ends: Vec<usize>,
    link_hold_at: Option<usize>,
    /// Per-tick decrement of a fast stop, fixed when it starts.
    fast_step: Option<WheelSpeeds>,
    fast_stop_ticks: u32,
    /// `safety.no_progress_timeout_s`; `None` = not watched.
    no_progress_timeout: Option<Duration>,
    replan: Option<OnlineReplan>,
    /// Joining the route from a start beside it (`rejoin.rs`), what it did, and a refusal.
    join: Option<rejoin::JoinSetup>,
    joined: Option<rejoin::JoinReport>,
    join_blocked: bool,
    /// Mission progress for the state directory and the resume after a restart (`resume.rs`).
    mission: Option<resume::MissionTrack>,
    /// The safety settings a reload may not change (see `service.rs`).
    safety_start: crate::safety::StartPolicy,
}

/// Online re-planning state: the re-planner and what re-sampling its route needs.
struct OnlineReplan {
    replanner: Replanner,
    speed_mps: f64,
    pad: usize,
    blocked: bool,
}

/// The no-progress watchdog's limit; `None` when it is off.
fn no_progress_timeout(cfg: &SafetyConfig) -> Option<Duration> {
    (cfg.no_progress_timeout_s > 0.0).then(|| Duration::from_secs_f64(cfg.no_progress_timeout_s))
}

/// A safety table the supervisor can run with at `period`.
fn check_safety(cfg: &SafetyConfig, period: Duration) -> Result<(), SupervisorError> {
    cfg.validate()?;
    let period_s = period.as_secs_f64();
    if cfg.command_max_age_s < period_s {
        return Err(SupervisorError::CommandAgeBelowPeriod {
            value_s: cfg.command_max_age_s,
            period_s,
        });
    }
    Ok(())
}

impl Supervisor {
    /// `initial_wheels` are the nominal wheel speeds the vehicle is driving at (zero from rest).
    /// `safety` is required: there is no default table a construction path could forget to
    /// replace (`benthic sim` passes [`SafetyConfig::unattended`], `run` its config's).
    pub fn new(
        cfg: SupervisorConfig,
        reference: Reference,
        calibration: Calibration,
        initial_wheels: WheelSpeeds,
        safety: &SafetyConfig,
    ) -> Result<Self, SupervisorError> {
        let need = cfg.mpc.np + 1;
        if reference.len() < need {
            return Err(SupervisorError::ShortReference {
                have: reference.len(),
                need,
            });
        }
        check_safety(safety, cfg.period)?;
        let mpc = build_controller(&cfg)?;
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
            modes: ModeMachine::new(safety.start),
            clock: progress::RouteClock::default(),
            counters: InputCounters::default(),
            watch: Watchdogs::new(safety),
            ack: ack::DriveAck::new(safety),
            gate: CommandGate::new(safety),
            pending_estop: false,
            segment_ends: Vec::new(),
            link_hold_at: None,
            fast_step: None,
            fast_stop_ticks: safety.fast_stop_ticks,
            no_progress_timeout: no_progress_timeout(safety),
            replan: None,
            join: None,
            joined: None,
            join_blocked: false,
            mission: None,
            safety_start: safety.start,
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

    /// Joins `route` at the first start when the vehicle starts beside it (`[join]` of the
    /// scenario; `supervisor/rejoin.rs`), sampling the joined route at `speed_mps`.
    pub fn with_join(
        mut self,
        cfg: crate::route::join::JoinConfig,
        route: crate::route::path::Path,
        speed_mps: f64,
    ) -> Self {
        self.join = Some(rejoin::JoinSetup {
            cfg,
            route,
            speed_mps,
        });
        self
    }

    fn replan_tick(&mut self, pose: &Pose) {
        let Some(rp) = self.replan.as_mut() else {
            return;
        };
        match rp.replanner.update(pose) {
            ReplanOutcome::Unchanged => {}
            ReplanOutcome::Replanned { .. } => {
                if let Some(m) = self.mission.as_mut() {
                    m.count_detour();
                }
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

    /// Authenticates surface commands with `verifier` (a key ring and the freshness persisted
    /// by the last run) on the contract's command identifier `command_id`. Without it, only
    /// EStop is honoured: every other command is refused (`no_key`).
    pub fn with_command_auth(mut self, verifier: crate::auth::Verifier, command_id: u16) -> Self {
        self.gate.set_verifier(verifier, command_id);
        self
    }

    /// An EStop seen on a command frame the codec could not decode: honoured at the next tick.
    pub fn undecodable_estop(&mut self) {
        self.gate.undecodable_estop();
        self.pending_estop = true;
    }

    /// Cycles at which the route's segments end, ascending: a surface-link loss finishes the
    /// segment being driven and holds at the next of these.
    pub fn with_segment_ends(mut self, mut cycles: Vec<usize>) -> Self {
        cycles.sort_unstable();
        self.segment_ends = cycles;
        self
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

    /// One control tick at time `now`: ingest the inputs received since the last tick (in arrival
    /// order), then estimate, control and correct. No surface commands: see [`Self::step_with`].
    pub fn step(&mut self, now: Duration, inputs: &[Stamped]) -> StepOutput {
        self.step_with(now, inputs, &[])
    }

    /// [`Self::step`] with the surface commands received since the last tick (arrival order).
    pub fn step_with(
        &mut self,
        now: Duration,
        inputs: &[Stamped],
        commands: &[StampedCommand],
    ) -> StepOutput {
        for s in inputs {
            self.ingest(s);
        }
        let mut command = self.gate.fold(now, commands, &mut self.watch);
        command.estop |= std::mem::take(&mut self.pending_estop);
        if let Err(e) = self.try_initialise(now) {
            tracing::warn!(error = %e, "estimator could not start");
        }
        let pose = self.current_pose(now);
        let (watch, newly_lost) = self.watch.check(now);
        if newly_lost {
            self.gate.link_lost();
            self.link_hold_at = Some(hold_cycle(&self.segment_ends, self.clock.cycle()));
        } else if !watch.link_lost {
            self.link_hold_at = None;
        }
        let estimate_invalid = pose.is_some_and(|p| !p.is_finite());
        let ready = pose.is_some()
            && watch.encoders_seen
            && watch.attitude_seen
            && !watch.encoder_timeout
            && !watch.ins_timeout
            && !watch.position_lost;
        self.mission_gate(&mut command, pose.as_ref(), ready);
        let before = self.modes.mode();
        let drive_unresponsive = self
            .ack
            .check(now, before.is_driving(), self.latest.wheel_rad_s);
        self.counters.drive_unresponsive = self.ack.trips;
        // Phase 1: commands, watchdogs and the start condition.
        let mut mode = self.modes.update(TickEvents {
            pose_available: ready,
            estimate_invalid,
            encoder_timeout: watch.encoder_timeout,
            ins_timeout: watch.ins_timeout,
            position_lost: watch.position_lost,
            drive_unresponsive,
            link_hold_due: self.link_hold_at.is_some_and(|c| self.clock.cycle() >= c),
            command,
            ..TickEvents::default()
        });
        if mode.is_driving() && !before.is_driving() {
            self.join_at_start(pose.as_ref());
            self.clock.restart(now, self.cfg.period);
        }
        if matches!(mode, Mode::Tracking | Mode::Avoiding | Mode::Stopping) {
            let (reference, lag) = (&self.reference, self.cfg.mpc.progress_hold_lag_m);
            let (period, speed) = (self.cfg.period, self.odometry.speed_mps);
            self.clock.advance(now, period, |k| {
                let (a, b) = (reference.pose(k.saturating_sub(1)), reference.pose(k));
                let planned_mps = a.distance_to(&b) / period.as_secs_f64();
                progress::behind(pose.as_ref(), &b, lag, speed < 0.5 * planned_mps)
            });
        }
        self.track_progress(pose.as_ref(), mode.is_driving());
        let cycle = self.clock.cycle();
        let reference_pose = self.reference.pose(cycle);
        if let Some(p) = pose.filter(|p| p.is_finite()) {
            self.replan_tick(&p);
        }

        // Phase 2: route end and the controller.
        let mut events = TickEvents {
            route_blocked: self.join_blocked || self.replan.as_ref().is_some_and(|r| r.blocked),
            pose_available: pose.is_some(),
            route_complete: cycle >= self.reference.cycles(),
            no_progress: self
                .no_progress_timeout
                .is_some_and(|t| self.clock.stalled_for(now) > t),
            ..TickEvents::default()
        };
        let control = match (mode.is_driving(), events.route_complete, pose) {
            (true, false, Some(p)) if p.is_finite() => Some(self.run_mpc(cycle, &p, &mut events)),
            _ => None,
        };
        if mode.is_driving() {
            mode = self.modes.update(events);
        }
        let reason = self.modes.reason();
        let nominal = match (mode, &control) {
            (Mode::Tracking | Mode::Avoiding, Some(c)) => c.command,
            // Before the first start the vehicle may already be rolling (a flying start):
            // keep u_prev so that the first MPC move starts from it.
            (Mode::Standby, _) if !self.modes.started() => WheelSpeeds::ZERO,
            (Mode::Stopping, _) => self.stop_step(reason),
            (Mode::Tracking | Mode::Avoiding, None) => self.ramp_down(),
            _ => {
                self.u_prev = WheelSpeeds::ZERO;
                WheelSpeeds::ZERO
            }
        };
        if matches!(mode, Mode::Stopping) && nominal == WheelSpeeds::ZERO {
            mode = self.modes.update(TickEvents {
                at_rest: true,
                ..events
            });
        }
        if mode != Mode::Stopping {
            self.fast_step = None;
        }
        if self.modes.started() || mode != Mode::Standby {
            self.u_prev = nominal;
        }
        let (l, fl) = self.correct(Track::Left, nominal.left_rad_s);
        let (r, fr) = self.correct(Track::Right, nominal.right_rad_s);
        let clamped = [fl, fr]
            .iter()
            .any(|f| matches!(f, CorrectionFlag::Clamped));
        if clamped {
            self.counters.corrections_clamped += 1;
        }
        let mut faults = self
            .modes
            .reason()
            .map_or(FaultBits::NONE, StopReason::fault_bit);
        for (on, bit) in [
            (self.modes.estop_latched(), FaultBits::ESTOP),
            (watch.link_lost, FaultBits::COMMAND_TIMEOUT),
            (watch.encoder_timeout, FaultBits::ENCODER_TIMEOUT),
            (watch.ins_timeout, FaultBits::INS_TIMEOUT),
            (watch.position_lost, FaultBits::POSITION_STALE),
            (estimate_invalid, FaultBits::ESTIMATOR_INCONSISTENT),
            (clamped, FaultBits::SETPOINT_LIMITED),
            (
                control.as_ref().is_some_and(|c| {
                    matches!(
                        c.outcome,
                        SolveOutcome::Fallback(_) | SolveOutcome::Exhausted(_)
                    )
                }),
                FaultBits::SOLVER_FALLBACK,
            ),
            (
                pose.is_some_and(|p| {
                    p.along_cross_error(&reference_pose).1.abs() > self.cfg.mpc.corridor_m
                }) && mode.is_driving(),
                FaultBits::DEVIATION_LIMIT,
            ),
        ] {
            if on {
                faults |= bit;
            }
        }
        self.ack.sent(mode.is_driving().then_some([l, r]));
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
            faults,
            drive_enabled: matches!(mode, Mode::Tracking | Mode::Avoiding | Mode::Stopping),
            disturbance: self.filter.as_ref().and_then(PoseFilter::disturbance),
        }
    }

    /// The next setpoint of a stop in progress.
    fn stop_step(&mut self, reason: Option<StopReason>) -> WheelSpeeds {
        match reason.map(StopReason::kind) {
            Some(StopKind::Immediate) => WheelSpeeds::ZERO,
            Some(StopKind::Fast) => {
                let n = f64::from(self.fast_stop_ticks);
                let u = self.u_prev;
                let d = self.cfg.limits.du_max_rad_s;
                let step = *self.fast_step.get_or_insert(WheelSpeeds::new(
                    (u.left_rad_s.abs() / n).max(d),
                    (u.right_rad_s.abs() / n).max(d),
                ));
                let toward_zero = |v: f64, s: f64| {
                    if v.is_finite() {
                        v - v.clamp(-s, s)
                    } else {
                        0.0
                    }
                };
                WheelSpeeds::new(
                    toward_zero(u.left_rad_s, step.left_rad_s),
                    toward_zero(u.right_rad_s, step.right_rad_s),
                )
            }
            _ => self.ramp_down(),
        }
    }

    fn run_mpc(&mut self, cycle: usize, pose: &Pose, events: &mut TickEvents) -> ControlOutput {
        if let Some(d) = self.filter.as_ref().and_then(PoseFilter::disturbance) {
            self.mpc.set_disturbance(Disturbance {
                current_east_mps: d.current_east_mps,
                current_north_mps: d.current_north_mps,
                slip_left: d.slip_left,
                slip_right: d.slip_right,
                yaw_efficiency: d.yaw_efficiency,
            });
        }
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

#[cfg(test)]
mod tests;
