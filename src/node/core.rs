//! The synchronous heart of `benthic run`: received frames → decoded supervisor inputs, and one
//! control tick → the pure `Supervisor::step_with` → motor-setpoint and status frames. No
//! sockets and no clock: the async loop (`supervise.rs`) and the tests feed it times and frames.

use crate::inputs::{SensorInput, Stamped};
use crate::node::clock::Clock;
use crate::safety::Mode;
use crate::supervisor::{StampedCommand, StepOutput, Supervisor};
use crate::wire::dbc::Codec;
use crate::wire::frame::{
    Decoded, FaultBits, FrameError, MissionProgress, MotorSetpoint, RawFrame, ResumeState,
    StatusMode, SupervisorStatus,
};
use serde::Serialize;
use std::time::Duration;

/// DBC range of `MotorSetpoint.*Setpoint` (rad/s).
const SETPOINT_LIMIT_RAD_S: f64 = 30.0;
/// DBC range of `SupervisorStatus.LateralDeviation` (m).
const DEVIATION_LIMIT_M: f64 = 32.767;
/// DBC range of `SupervisorStatus.SolveTime` (µs).
const SOLVE_TIME_LIMIT_US: u32 = 1_310_700;

/// Frame counters of the runtime core (the codec counts its own rejections).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct CoreStats {
    pub frames: u64,
    pub sensor_inputs: u64,
    pub commands: u64,
    /// Ids outside the contract (not even handed to the codec).
    pub unknown_id: u64,
    /// Rejected by the codec (DLC, CRC, range, value table, an age after the send).
    pub rejected: u64,
    /// Position fixes measured before this supervisor started (their age reaches back before
    /// its epoch): well-formed, older than any estimator state, dropped. A supervisor that
    /// starts or restarts on a bus whose INS and USBL already send sees them; they are not
    /// bad input.
    pub before_epoch: u64,
    /// Setpoint or status frames sent by another node: a second supervisor on the bus.
    pub foreign_supervisor: u64,
    pub encode_failures: u64,
    pub ticks: u64,
    /// Ticks whose time was before the previous tick's (a clock that is not monotonic): held
    /// at the previous tick's time.
    pub clock_backwards: u64,
}

/// What one tick produced.
#[derive(Debug, Clone)]
pub struct Tick {
    pub setpoint: RawFrame,
    /// What `setpoint` carries (limited to the DBC range, a disabled zero for anything the
    /// encoder refused): the command a drive acts on.
    pub command: MotorSetpoint,
    /// `None` only if the status could not be encoded (counted in `encode_failures`).
    pub status: Option<RawFrame>,
    /// `MissionProgress`, once a second and when the resume state changes, from a supervisor
    /// that keeps its mission ([`Supervisor::with_mission`]).
    pub progress: Option<RawFrame>,
    pub out: StepOutput,
    /// Arrival of the newest encoder frame this tick consumed (for the latency figure).
    pub newest_encoder_at: Option<Duration>,
    pub inputs: usize,
}

pub struct RuntimeCore {
    codec: Codec,
    sup: Supervisor,
    commands: Vec<StampedCommand>,
    /// Sensor inputs ingested since the last tick, and the newest encoder arrival among them.
    sensor_inputs_since_tick: usize,
    newest_encoder_at: Option<Duration>,
    counter: u8,
    stats: CoreStats,
    rejects_seen: u64,
    /// Time of the last tick: the estimator has been advanced to it.
    last_tick: Duration,
    /// Measures the control step for the status frame's `SolveTime` (the runtime injects a
    /// wall clock); `None` in the virtual-time loops and replay, where it reports 0.
    compute_clock: Option<Box<dyn Clock + Send>>,
    /// The resume state the last `MissionProgress` carried, and ticks until the next one is due.
    progress_sent: Option<ResumeState>,
    progress_in: u64,
}

fn count_and_warn(counter: &mut u64, what: &str) {
    *counter = counter.saturating_add(1);
    if counter.is_power_of_two() {
        tracing::warn!(count = *counter, "{what}");
    }
}

impl RuntimeCore {
    pub fn new(codec: Codec, sup: Supervisor) -> Self {
        Self {
            codec,
            sup,
            sensor_inputs_since_tick: 0,
            newest_encoder_at: None,
            commands: Vec::with_capacity(8),
            counter: 0,
            stats: CoreStats::default(),
            rejects_seen: 0,
            last_tick: Duration::ZERO,
            compute_clock: None,
            progress_sent: None,
            progress_in: 0,
        }
    }

    /// The clock the control step is timed with for `SupervisorStatus.SolveTime`: one meaning
    /// on every path (the wall time of `Supervisor::step_with`, controller included), 0 where
    /// none is injected.
    pub fn with_compute_clock(mut self, clock: Box<dyn Clock + Send>) -> Self {
        self.compute_clock = Some(clock);
        self
    }

    pub fn supervisor(&self) -> &Supervisor {
        &self.sup
    }

    pub fn codec(&self) -> &Codec {
        &self.codec
    }

    pub fn stats(&self) -> CoreStats {
        self.stats
    }

    /// Decodes a received frame stamped `at` (runtime clock): a sensor input goes into the
    /// estimator at once (so the tick's work is the controller only), a command is queued for
    /// the next tick.
    /// A kernel stamp can precede the last tick (the frame arrived while that tick computed);
    /// it is moved up to the tick, since the estimator has already been advanced to it.
    pub fn on_frame(&mut self, f: &RawFrame, at: Duration) {
        let at = at.max(self.last_tick);
        self.stats.frames += 1;
        if self.codec.kind_of(f.id).is_none() {
            count_and_warn(
                &mut self.stats.unknown_id,
                "CAN frames with unknown ids ignored",
            );
            return;
        }
        match self.codec.decode(f, at) {
            Ok(Decoded::Sensor(input)) => self.sensor_input(input, at),
            Ok(Decoded::Command(command)) => {
                self.stats.commands += 1;
                self.commands.push(StampedCommand {
                    received_at: at,
                    command,
                });
            }
            Ok(Decoded::Setpoint(_) | Decoded::Status(_) | Decoded::Progress(_)) => count_and_warn(
                &mut self.stats.foreign_supervisor,
                "setpoint/status frames from another node: is a second supervisor on the bus?",
            ),
            Err(FrameError::ValidBeforeEpoch { .. }) => self.stats.before_epoch += 1,
            Err(_) => {
                self.stats.rejected += 1;
                if self.codec.estop_asserted(f) {
                    self.sup.undecodable_estop();
                }
            }
        }
    }

    /// A decoded sensor sample received at `s.received_at` (the in-process loop of `benthic sim`
    /// hands the truth model's samples over without the frame codec).
    pub fn on_input(&mut self, s: &Stamped) {
        self.sensor_input(s.input, s.received_at.max(self.last_tick));
    }

    fn sensor_input(&mut self, input: SensorInput, at: Duration) {
        self.stats.sensor_inputs += 1;
        self.sensor_inputs_since_tick += 1;
        if matches!(input, SensorInput::Encoder { .. }) {
            self.newest_encoder_at = Some(at);
        }
        self.sup.ingest(&Stamped {
            received_at: at,
            input,
        });
    }

    /// One control tick at `now`: steps the supervisor (its inputs since the last tick are
    /// already in) and encodes the setpoint (rolling counter + CRC) and status frames.
    pub fn tick(&mut self, now: Duration) -> Tick {
        self.stats.ticks += 1;
        if now < self.last_tick {
            count_and_warn(
                &mut self.stats.clock_backwards,
                "tick time before the previous tick: held at the previous tick",
            );
        }
        let now = now.max(self.last_tick);
        self.last_tick = now;
        let newest_encoder_at = self.newest_encoder_at.take();
        let inputs = std::mem::take(&mut self.sensor_inputs_since_tick) + self.commands.len();
        let started = self.compute_clock.as_ref().map(|c| c.now());
        let out = self.sup.step_with(now, &[], &self.commands);
        let step_time = match (&self.compute_clock, started) {
            (Some(c), Some(t0)) => c.now().saturating_sub(t0),
            _ => Duration::ZERO,
        };
        self.commands.clear();
        let mut faults = out.faults;
        // Refused surface commands show as FrameRejects too: the surface sees them in the status.
        let rejects =
            self.stats.rejected + self.stats.unknown_id + self.sup.command_counters().refused();
        if rejects > self.rejects_seen {
            faults |= FaultBits::FRAME_REJECTS;
            self.rejects_seen = rejects;
        }
        let sp = &out.setpoints;
        let finite = sp.left_rad_s.is_finite() && sp.right_rad_s.is_finite();
        if !finite {
            faults |= FaultBits::INTERNAL;
            tracing::error!(setpoints = ?sp, "non-finite setpoint replaced by a disabled zero");
        }
        let clamp = |x: f64| x.clamp(-SETPOINT_LIMIT_RAD_S, SETPOINT_LIMIT_RAD_S);
        let msg = MotorSetpoint {
            left_rad_s: if finite { clamp(sp.left_rad_s) } else { 0.0 },
            right_rad_s: if finite { clamp(sp.right_rad_s) } else { 0.0 },
            enable: finite && out.drive_enabled,
            counter: self.counter,
        };
        self.counter = (self.counter + 1) % 16;
        let (setpoint, command) = match self.codec.encode_setpoint(&msg) {
            Ok(f) => (f, msg),
            Err(_) => {
                self.stats.encode_failures += 1;
                faults |= FaultBits::INTERNAL;
                let zero = MotorSetpoint {
                    left_rad_s: 0.0,
                    right_rad_s: 0.0,
                    enable: false,
                    counter: msg.counter,
                };
                (self.disabled_setpoint(msg.counter), zero)
            }
        };
        let lateral = out
            .estimate
            .map_or(0.0, |p| p.along_cross_error(&out.reference).1);
        let solve_us = u32::try_from(step_time.as_micros()).unwrap_or(u32::MAX);
        let status = SupervisorStatus {
            mode: StatusMode::of(out.mode),
            faults: FaultBits::from_bits(faults.bits() & FaultBits::ALL.bits()),
            lateral_deviation_m: if lateral.is_finite() {
                lateral.clamp(-DEVIATION_LIMIT_M, DEVIATION_LIMIT_M)
            } else {
                0.0
            },
            solve_time_us: solve_us.min(SOLVE_TIME_LIMIT_US),
            cycle: (out.cycle % 65_536) as u16,
        };
        let status = self.codec.encode_status(&status).ok();
        if status.is_none() {
            self.stats.encode_failures += 1;
        }
        let progress = self.progress_frame();
        Tick {
            setpoint,
            command,
            status,
            progress,
            out,
            newest_encoder_at,
            inputs,
        }
    }

    /// `MissionProgress` when one is due: once a second (in ticks of the control period) and
    /// at once when the resume state changes.
    fn progress_frame(&mut self) -> Option<RawFrame> {
        let v = self.sup.mission_progress()?;
        let resume = ResumeState::of(v.status);
        self.progress_in = self.progress_in.saturating_sub(1);
        if self.progress_in > 0 && self.progress_sent == Some(resume) {
            return None;
        }
        let period = self.sup.config().period.as_secs_f64();
        self.progress_in = (1.0 / period).round().max(1.0) as u64;
        self.progress_sent = Some(resume);
        let p = MissionProgress {
            progress_m: v.progress_m,
            route_length_m: v.route_length_m,
            resume,
            segments_completed: u16::try_from(v.segments_completed).unwrap_or(u16::MAX),
        }
        .limited();
        let f = self.codec.encode_progress(&p).ok();
        if f.is_none() {
            self.stats.encode_failures += 1;
        }
        f
    }

    /// Zero, drive disabled: the answer to anything the encoder refuses.
    fn disabled_setpoint(&self, counter: u8) -> RawFrame {
        let zero = MotorSetpoint {
            left_rad_s: 0.0,
            right_rad_s: 0.0,
            enable: false,
            counter,
        };
        self.codec.encode_setpoint(&zero).unwrap_or(RawFrame {
            id: 0x020,
            data: [0; 8],
            len: 6,
        })
    }

    pub fn mode(&self) -> Mode {
        self.sup.mode()
    }

    /// For retuning between ticks (a reload).
    pub fn supervisor_mut(&mut self) -> &mut Supervisor {
        &mut self.sup
    }

    /// The last frame at shutdown: zero, drive disabled, with the next rolling counter.
    pub fn stop_frame(&mut self) -> RawFrame {
        let f = self.disabled_setpoint(self.counter);
        self.counter = (self.counter + 1) % 16;
        f
    }
}

#[cfg(test)]
#[path = "fault_core_tests.rs"]
mod fault_tests;
#[cfg(test)]
#[path = "core_tests.rs"]
mod tests;
