//! Supervisor modes, safety configuration and the fail-safe transitions between them (pure:
//! events in, mode out). The watchdog clocks live in the supervisor, which turns ages into the
//! boolean events this machine consumes.
//!
//! Stops come in three strengths, chosen by the [`StopReason`]:
//! - **ramp**: setpoints step to zero at the MPC's wheel-rate limit (route end, operator hold or
//!   stop, surface-link loss, position outage, blocked route, solver or estimator failure);
//! - **fast**: zero within `fast_stop_ticks` (≤ 2) control periods (encoder or INS silence: the
//!   supervisor is blind, so the rate limit is not worth the distance it costs);
//! - **immediate**: zero at the next tick, drive disabled (e-stop).
//!
//! Surface mode requests are levels (the surface repeats its command every 100 ms): each accepted
//! command re-applies its request. An e-stop latches until a command with `ClearEStop` (and
//! `EStop` released) arrives; if one tick carries both an assertion and a clear, the assertion
//! wins. A latched fault is left only by an explicit `Standby` request, after which tracking needs
//! a `Track` request (auto-start applies to the first start only). After a restart with a saved
//! mission, only `Resume` or `Restart` starts (`supervisor/resume.rs`); `Restart` also leaves Done.

use crate::inputs::ModeRequest;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Operating mode of the supervisor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Not driving: waiting for a first pose and the start condition, or held after a hold stop.
    Standby,
    /// Following the route with the MPC.
    Tracking,
    /// Following a re-planned detour (entered by the re-planner; tracked like `Tracking`).
    Avoiding,
    /// Controlled stop in progress (ramp, fast or, for the e-stop, none at all).
    Stopping,
    /// Mission ended (route complete or operator stop); vehicle held at zero setpoints.
    Done,
    /// Stopped because of a fault or an e-stop; latched until reset by command.
    Fault,
}

impl Mode {
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Standby => "standby",
            Mode::Tracking => "tracking",
            Mode::Avoiding => "avoiding",
            Mode::Stopping => "stopping",
            Mode::Done => "done",
            Mode::Fault => "fault",
        }
    }

    /// Tracking a route (the MPC is in charge).
    pub fn is_driving(self) -> bool {
        matches!(self, Mode::Tracking | Mode::Avoiding)
    }
}

/// Active faults (`SupervisorStatus.Faults`, 12 bits); each bit is named in the DBC value table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct FaultBits(u16);

impl FaultBits {
    pub const NONE: Self = Self(0);
    pub const ESTOP: Self = Self(1 << 0);
    pub const COMMAND_TIMEOUT: Self = Self(1 << 1);
    pub const ENCODER_TIMEOUT: Self = Self(1 << 2);
    pub const INS_TIMEOUT: Self = Self(1 << 3);
    pub const POSITION_STALE: Self = Self(1 << 4);
    pub const SOLVER_FALLBACK: Self = Self(1 << 5);
    pub const DEVIATION_LIMIT: Self = Self(1 << 6);
    pub const SETPOINT_LIMITED: Self = Self(1 << 7);
    pub const FRAME_REJECTS: Self = Self(1 << 8);
    pub const ESTIMATOR_INCONSISTENT: Self = Self(1 << 9);
    pub const ROUTE_BLOCKED: Self = Self(1 << 10);
    pub const INTERNAL: Self = Self(1 << 11);
    /// Every defined bit; others cannot be encoded.
    pub const ALL: Self = Self(0x0FFF);

    /// The single bits and their DBC value-table names.
    pub const NAMED: [(FaultBits, &'static str); 12] = [
        (Self::ESTOP, "EStop"),
        (Self::COMMAND_TIMEOUT, "CommandTimeout"),
        (Self::ENCODER_TIMEOUT, "EncoderTimeout"),
        (Self::INS_TIMEOUT, "InsTimeout"),
        (Self::POSITION_STALE, "PositionStale"),
        (Self::SOLVER_FALLBACK, "SolverFallback"),
        (Self::DEVIATION_LIMIT, "DeviationLimit"),
        (Self::SETPOINT_LIMITED, "SetpointLimited"),
        (Self::FRAME_REJECTS, "FrameRejects"),
        (Self::ESTIMATOR_INCONSISTENT, "EstimatorInconsistent"),
        (Self::ROUTE_BLOCKED, "RouteBlocked"),
        (Self::INTERNAL, "Internal"),
    ];

    pub const fn from_bits(bits: u16) -> Self {
        Self(bits)
    }
    pub const fn bits(self) -> u16 {
        self.0
    }
    pub const fn contains(self, other: Self) -> bool {
        self.0 & other.0 == other.0
    }
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }
}

impl std::ops::BitOr for FaultBits {
    type Output = Self;
    fn bitor(self, rhs: Self) -> Self {
        Self(self.0 | rhs.0)
    }
}

impl std::ops::BitOrAssign for FaultBits {
    fn bitor_assign(&mut self, rhs: Self) {
        self.0 |= rhs.0;
    }
}

/// Why the vehicle is stopping or stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    RouteComplete,
    /// The MPC failed K times in a row (or had no plan to fall back on).
    SolverExhausted,
    /// The pose estimate became non-finite.
    EstimateInvalid,
    /// An obstacle lies on the route and no detour could be planned around it.
    RouteBlocked,
    /// A track encoder fell silent beyond `encoder_timeout_s`.
    EncoderTimeout,
    /// The INS attitude fell silent beyond `ins_timeout_s`.
    InsTimeout,
    /// No position fix for longer than `dead_reckoning_s`.
    PositionLost,
    /// The drive did not follow its setpoints: a measured wheel speed off the commanded one by
    /// more than `drive_ack_tolerance_rad_s` for `drive_ack_timeout_s`.
    DriveUnresponsive,
    /// No valid surface command for `link_timeout_s`; the current segment was finished first.
    LinkLost,
    /// The route made no progress for `no_progress_timeout_s` while tracking: the progress
    /// governor held every sample (the vehicle stuck, its tracks spinning or stopped).
    NoProgress,
    /// Operator `Hold` (or `Standby`) request while driving.
    Hold,
    /// Operator `Stop` request.
    OperatorStop,
    EStop,
}

/// How hard a stop brakes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopKind {
    Ramp,
    Fast,
    Immediate,
}

impl StopReason {
    pub fn kind(self) -> StopKind {
        match self {
            Self::EncoderTimeout | Self::InsTimeout | Self::DriveUnresponsive => StopKind::Fast,
            Self::EStop => StopKind::Immediate,
            _ => StopKind::Ramp,
        }
    }

    /// The mode a finished stop rests in.
    pub fn end_mode(self) -> Mode {
        match self {
            Self::RouteComplete | Self::OperatorStop => Mode::Done,
            Self::Hold | Self::LinkLost => Mode::Standby,
            _ => Mode::Fault,
        }
    }

    /// Its bit in `SupervisorStatus.Faults` (none for the ordinary ends of a mission).
    pub fn fault_bit(self) -> FaultBits {
        match self {
            Self::SolverExhausted => FaultBits::SOLVER_FALLBACK,
            Self::EstimateInvalid => FaultBits::ESTIMATOR_INCONSISTENT,
            Self::RouteBlocked => FaultBits::ROUTE_BLOCKED,
            Self::EncoderTimeout => FaultBits::ENCODER_TIMEOUT,
            Self::InsTimeout => FaultBits::INS_TIMEOUT,
            // The 12-bit Faults signal has no spare bit: reported as Internal, named in the log
            // and the run's JSON.
            Self::DriveUnresponsive | Self::NoProgress => FaultBits::INTERNAL,
            Self::PositionLost => FaultBits::POSITION_STALE,
            Self::LinkLost => FaultBits::COMMAND_TIMEOUT,
            Self::EStop => FaultBits::ESTOP,
            Self::RouteComplete | Self::Hold | Self::OperatorStop => FaultBits::NONE,
        }
    }
}

/// When the supervisor leaves the initial Standby.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StartPolicy {
    /// As soon as a pose is available and the sensors are fresh (`benthic sim`, bench tests).
    Auto,
    /// Only on a surface `Track` request (the vehicle).
    Command,
}

/// Errors in a [`SafetyConfig`].
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SafetyError {
    #[error("{field} = {value} is out of range; allowed {allowed}")]
    OutOfRange {
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
}

/// Watchdog timeouts and command handling of the supervisor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    pub start: StartPolicy,
    /// Silence of either track encoder (50 Hz) that triggers a fast stop: 10 frame periods, so a
    /// few lost frames never stop the vehicle but a dead sensor does within 0.2 s.
    pub encoder_timeout_s: f64,
    /// Silence of the INS attitude (50 Hz) that triggers a fast stop.
    pub ins_timeout_s: f64,
    /// How long the estimator may dead-reckon without any position fix (INS or USBL) before a
    /// ramp stop. 30 s at 1 m/s is ~0.3 m of odometry drift at 1 %, inside the 0.6 m corridor;
    /// it also spans several missed 6 s USBL fixes.
    pub dead_reckoning_s: f64,
    /// Surface-link loss (no accepted command) after which the current route segment is
    /// finished and the vehicle holds. Acoustic links drop out for tens of seconds, hence
    /// minutes. 0 disables the watchdog (runs without a surface, e.g. `benthic sim`).
    pub link_timeout_s: f64,
    /// Commands older than this at the tick that would apply them are rejected as stale.
    pub command_max_age_s: f64,
    /// Control periods over which a fast stop reaches zero (1 or 2).
    pub fast_stop_ticks: u32,
    /// Setpoint acknowledgement: while driving, a measured wheel speed (track encoder) this far
    /// from the commanded setpoint ...
    pub drive_ack_tolerance_rad_s: f64,
    /// ... for this long means the drive is not following: fast stop, Fault. 0 = not watched.
    pub drive_ack_timeout_s: f64,
    /// A route the progress governor has held at one sample this long while tracking (a vehicle
    /// that does not get on: stuck, tracks spinning) is given up: ramp stop, Fault
    /// (`no_progress`). 30 s is 30 m of planned travel at 1 m/s and far beyond any drive-side
    /// stop the drive-ack watchdog lets pass. 0 = not watched.
    pub no_progress_timeout_s: f64,
}

impl Default for SafetyConfig {
    /// The vehicle's defaults: start on command, surface link watched.
    fn default() -> Self {
        Self {
            start: StartPolicy::Command,
            encoder_timeout_s: 0.2,
            ins_timeout_s: 0.2,
            dead_reckoning_s: 30.0,
            link_timeout_s: 300.0,
            command_max_age_s: 2.0,
            fast_stop_ticks: 2,
            drive_ack_tolerance_rad_s: 2.0,
            drive_ack_timeout_s: 1.0,
            no_progress_timeout_s: 30.0,
        }
    }
}

impl SafetyConfig {
    /// No surface: auto-start and no link watchdog; everything else as the vehicle. This is
    /// what [`crate::supervisor::Supervisor::new`] uses, so `benthic sim` needs no commands.
    pub fn unattended() -> Self {
        Self {
            start: StartPolicy::Auto,
            link_timeout_s: 0.0,
            ..Self::default()
        }
    }

    pub fn validate(&self) -> Result<(), SafetyError> {
        let check = |field, value: f64, lo: f64, hi: f64, allowed| {
            if value.is_finite() && (lo..=hi).contains(&value) {
                Ok(())
            } else {
                Err(SafetyError::OutOfRange {
                    field,
                    value,
                    allowed,
                })
            }
        };
        check(
            "safety.encoder_timeout_s",
            self.encoder_timeout_s,
            0.01,
            10.0,
            "0.01..=10 s",
        )?;
        check(
            "safety.ins_timeout_s",
            self.ins_timeout_s,
            0.01,
            10.0,
            "0.01..=10 s",
        )?;
        check(
            "safety.dead_reckoning_s",
            self.dead_reckoning_s,
            0.1,
            3600.0,
            "0.1..=3600 s",
        )?;
        if self.link_timeout_s != 0.0 {
            check(
                "safety.link_timeout_s",
                self.link_timeout_s,
                0.5,
                86_400.0,
                "0 (off) or 0.5..=86400 s",
            )?;
        }
        check(
            "safety.command_max_age_s",
            self.command_max_age_s,
            0.01,
            60.0,
            "0.01..=60 s",
        )?;
        check(
            "safety.fast_stop_ticks",
            f64::from(self.fast_stop_ticks),
            1.0,
            2.0,
            "1..=2",
        )?;
        check(
            "safety.drive_ack_tolerance_rad_s",
            self.drive_ack_tolerance_rad_s,
            0.1,
            30.0,
            "0.1..=30 rad/s",
        )?;
        if self.drive_ack_timeout_s != 0.0 {
            check(
                "safety.drive_ack_timeout_s",
                self.drive_ack_timeout_s,
                0.1,
                60.0,
                "0 (off) or 0.1..=60 s",
            )?;
        }
        if self.no_progress_timeout_s != 0.0 {
            check(
                "safety.no_progress_timeout_s",
                self.no_progress_timeout_s,
                1.0,
                3600.0,
                "0 (off) or 1..=3600 s",
            )?;
        }
        Ok(())
    }
}

/// Accepted surface commands of one tick, folded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CommandEvents {
    pub estop: bool,
    pub clear_estop: bool,
    /// The last non-`None` request of the tick.
    pub request: Option<ModeRequest>,
}

/// What the core observed this tick, as far as the mode machine cares.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TickEvents {
    /// A pose estimate exists and the encoders and INS are fresh.
    pub pose_available: bool,
    pub route_complete: bool,
    pub solver_exhausted: bool,
    pub estimate_invalid: bool,
    /// The re-planner found an obstacle on the route and no detour.
    pub route_blocked: bool,
    /// The stop ramp has reached zero setpoints.
    pub at_rest: bool,
    pub encoder_timeout: bool,
    pub ins_timeout: bool,
    pub position_lost: bool,
    /// The drive has not followed its setpoints for `drive_ack_timeout_s`.
    pub drive_unresponsive: bool,
    /// The surface link is lost and the segment being driven is finished.
    pub link_hold_due: bool,
    /// The route has not advanced for `no_progress_timeout_s` while tracking.
    pub no_progress: bool,
    pub command: CommandEvents,
}

/// The mode machine. Faults latch; a stop never silently turns back into tracking.
#[derive(Debug, Clone, PartialEq)]
pub struct ModeMachine {
    mode: Mode,
    reason: Option<StopReason>,
    estop: bool,
    start: StartPolicy,
    /// Auto-start is spent once the supervisor has started (a later start needs `Track`).
    started: bool,
    /// A mission saved before a restart awaits the surface's choice: only `Resume` or
    /// `Restart` starts (never `Track`, never auto-start).
    awaiting_choice: bool,
}

impl Default for ModeMachine {
    fn default() -> Self {
        Self::new(StartPolicy::Auto)
    }
}

impl ModeMachine {
    pub fn new(start: StartPolicy) -> Self {
        Self {
            mode: Mode::Standby,
            reason: None,
            estop: false,
            start,
            started: false,
            awaiting_choice: false,
        }
    }

    /// After a restart: a mission saved with the e-stop latched stays latched.
    pub fn restore_estop(&mut self) {
        self.estop = true;
        self.reason = Some(StopReason::EStop);
        self.mode = Mode::Fault;
    }

    /// After a restart: a mission saved as ended is `Done` (a `Restart` drives it again).
    pub fn restore_done(&mut self, reason: StopReason) {
        self.started = true;
        self.reason = Some(reason);
        self.mode = Mode::Done;
    }

    /// Whether a start needs `Resume` or `Restart` (a saved mission awaits the surface).
    pub fn await_choice(&mut self, awaiting: bool) {
        self.awaiting_choice = awaiting;
    }

    pub fn awaiting_choice(&self) -> bool {
        self.awaiting_choice
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn reason(&self) -> Option<StopReason> {
        self.reason
    }

    pub fn estop_latched(&self) -> bool {
        self.estop
    }

    /// Whether tracking has ever started.
    pub fn started(&self) -> bool {
        self.started
    }

    /// Tracking ⇄ Avoiding, for the re-planner; ignored in every other mode.
    pub fn set_avoiding(&mut self, avoiding: bool) -> Mode {
        self.mode = match (self.mode, avoiding) {
            (Mode::Tracking, true) => Mode::Avoiding,
            (Mode::Avoiding, false) => Mode::Tracking,
            (m, _) => m,
        };
        self.mode
    }

    fn stop(&mut self, reason: StopReason) {
        if reason.fault_bit().is_empty() {
            tracing::info!(reason = ?reason, from = self.mode.as_str(), "supervisor stopping");
        } else {
            tracing::warn!(reason = ?reason, from = self.mode.as_str(), "supervisor stopping");
        }
        self.reason = Some(reason);
        self.mode = Mode::Stopping;
    }

    /// Applies this tick's events and returns the mode to act in.
    pub fn update(&mut self, ev: TickEvents) -> Mode {
        let c = ev.command;
        if c.estop {
            if !self.estop {
                tracing::error!(from = self.mode.as_str(), "e-stop asserted");
            }
            self.estop = true;
            if self.mode != Mode::Fault {
                self.reason = Some(StopReason::EStop);
            }
            self.mode = Mode::Fault;
        } else if c.clear_estop && self.estop {
            tracing::warn!("e-stop cleared by command");
            self.estop = false;
            if self.reason == Some(StopReason::EStop) {
                self.mode = Mode::Standby;
                self.reason = None;
            }
        }
        if self.estop {
            return self.mode;
        }
        let fast = if ev.encoder_timeout {
            Some(StopReason::EncoderTimeout)
        } else if ev.ins_timeout {
            Some(StopReason::InsTimeout)
        } else if ev.drive_unresponsive && self.mode.is_driving() {
            Some(StopReason::DriveUnresponsive)
        } else {
            None
        };
        match self.mode {
            Mode::Fault => {
                if c.request == Some(ModeRequest::Standby) {
                    tracing::warn!(reason = ?self.reason, "fault reset by command");
                    self.mode = Mode::Standby;
                    self.reason = None;
                }
            }
            Mode::Done => {
                if c.request == Some(ModeRequest::Restart) {
                    tracing::info!("mission restart requested: standby at the route's start");
                    self.mode = Mode::Standby;
                    self.reason = None;
                }
            }
            Mode::Standby => {
                let chosen = matches!(c.request, Some(ModeRequest::Resume | ModeRequest::Restart));
                let start = chosen
                    || (!self.awaiting_choice
                        && (c.request == Some(ModeRequest::Track)
                            || (self.start == StartPolicy::Auto && !self.started)));
                if c.request == Some(ModeRequest::Stop) {
                    self.reason = Some(StopReason::OperatorStop);
                    self.mode = Mode::Done;
                } else if start && ev.pose_available {
                    self.started = true;
                    self.reason = None;
                    self.mode = Mode::Tracking;
                }
            }
            Mode::Tracking | Mode::Avoiding => {
                let stop = fast
                    .or(ev.estimate_invalid.then_some(StopReason::EstimateInvalid))
                    .or(ev.route_blocked.then_some(StopReason::RouteBlocked))
                    .or(ev.solver_exhausted.then_some(StopReason::SolverExhausted))
                    .or(ev.position_lost.then_some(StopReason::PositionLost))
                    .or(ev.no_progress.then_some(StopReason::NoProgress))
                    .or(match c.request {
                        Some(ModeRequest::Stop) => Some(StopReason::OperatorStop),
                        Some(ModeRequest::Hold | ModeRequest::Standby) => Some(StopReason::Hold),
                        _ => None,
                    })
                    .or(ev.route_complete.then_some(StopReason::RouteComplete))
                    .or(ev.link_hold_due.then_some(StopReason::LinkLost));
                if let Some(r) = stop {
                    self.stop(r);
                }
            }
            Mode::Stopping => {
                // Losing a sensor during a ramp stop makes it a fast (fault) stop.
                if let Some(r) = fast
                    && self.reason.map(StopReason::kind) != Some(StopKind::Fast)
                {
                    self.stop(r);
                } else if c.request == Some(ModeRequest::Stop)
                    && matches!(self.reason, Some(StopReason::Hold | StopReason::LinkLost))
                {
                    self.reason = Some(StopReason::OperatorStop);
                }
                if ev.at_rest {
                    let end = self.reason.map_or(Mode::Fault, StopReason::end_mode);
                    self.mode = end;
                    if end == Mode::Standby {
                        self.reason = None;
                    }
                }
            }
        }
        self.mode
    }
}

#[cfg(test)]
#[path = "safety_tests.rs"]
mod tests;
