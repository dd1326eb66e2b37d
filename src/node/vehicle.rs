//! `benthic vehicle-sim`: the truth model (Plant + Sensors of `src/sim`) as a CAN node. It
//! consumes `MotorSetpoint` frames (CRC by the codec, rolling counter checked, a drive watchdog
//! of 2.5 control periods like a real drive controller), honours an EStop on the bus itself
//! (the drive's own stop path, independent of the supervisor) and sends encoder, INS attitude,
//! INS position and USBL frames when the sensors produce them, integrating the plant at 100 Hz
//! on its own clock.
//!
//! Deviation (the closed-loop figure): truth-based, in this process, as `benthic sim` defines it
//! — the true position against the reference sample of the same cycle. The cycle is the one the
//! supervisor reports in each `SupervisorStatus`; the first status of cycle k (k = 1..=N) is
//! compared with the truth integrated up to its arrival.
//!
//! Flying start (default, as `benthic sim`): the truth stands still (zero wheel speeds) until the
//! first enabled setpoint arrives, then it is launched at the corrected reference wheel speeds of
//! cycle 0 with fresh sensors, so that the truth's time 0 is the supervisor's cycle 0.

use crate::correction::Calibration;
use crate::inputs::{SensorInput, Stamped};
use crate::metrics::{Deviation, TrackingMetrics};
use crate::model::WheelSpeeds;
use crate::node::inject::{self as faults, FaultKind, FaultSpec};
use crate::node::mission::{Mission, StartMode};
use crate::node::runner::SUBSTEP;
use crate::sim::plant::Plant;
use crate::sim::sensors::Sensors;
use crate::sim::{SimError, SpeedCurve};
use crate::wire::dbc::Codec;
use crate::wire::frame::{CounterGuard, Decoded, RawFrame, StatusMode};
use serde::Serialize;
use std::time::Duration;

/// Options of the vehicle node.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleConfig {
    /// The drive stops if no valid setpoint arrives for this many control periods.
    pub setpoint_timeout_periods: f64,
    /// Fault injection: stop sending encoder frames this long after the launch.
    pub silence_encoders_after: Option<Duration>,
    /// Fault injection (`--fault`), on the plant's clock (time since the launch).
    pub faults: Vec<FaultSpec>,
    /// A flying start already driving at time 0 (the in-process loops of `benthic sim`, whose
    /// unattended supervisor tracks from its first tick), instead of waiting for the first
    /// enabled setpoint (a separate supervisor process that may take a while to start).
    pub launch_at_start: bool,
}

impl Default for VehicleConfig {
    fn default() -> Self {
        Self {
            setpoint_timeout_periods: 2.5,
            silence_encoders_after: None,
            faults: Vec::new(),
            launch_at_start: false,
        }
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct VehicleStats {
    pub setpoints_accepted: u64,
    pub setpoints_rejected_counter: u64,
    pub setpoint_timeouts: u64,
    /// EStops the drive itself latched (any EStop on the command id, whatever its MAC).
    pub drive_estops: u64,
    pub statuses: u64,
    pub frames_built: u64,
    pub encoder_frames_suppressed: u64,
    pub encode_failures: u64,
    pub usbl_fixes: u64,
    pub skipped_samples: u64,
    /// Fault injection: frames withheld (attitude, fixes), USBL fixes displaced or delayed,
    /// substeps in which the drive ignored its setpoint, setpoints lost before the drive.
    pub fault_frames_suppressed: u64,
    pub fault_usbl_jumped: u64,
    pub fault_fixes_delayed: u64,
    pub fault_drive_stalled_substeps: u64,
    /// Setpoints (frames or direct) dropped before the drive by `setpoint-loss`.
    pub fault_setpoints_lost: u64,
}

/// The drive's resumption after a watchdog stop, and the tracking that followed it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Resumption {
    /// The last status cycle before the setpoint that resumed it.
    pub cycle: usize,
    /// Largest true deviation over the cycles after it (`compared` of them).
    pub max_m: f64,
    pub compared: usize,
}

pub struct VehicleSim {
    codec: Codec,
    mission: Mission,
    launch: WheelSpeeds,
    cfg: VehicleConfig,
    setpoint_timeout: Duration,
    plant: Plant,
    sensors: Sensors,
    /// Clock time of the plant's time 0 once it moves; `None` while a flying start waits.
    t0: Option<Duration>,
    /// Plant/sensor time reached.
    local: Duration,
    /// The sensors have been polled at local time 0.
    polled: bool,
    setpoint: WheelSpeeds,
    enabled: bool,
    guard: CounterGuard,
    last_setpoint_at: Option<Duration>,
    timed_out: bool,
    /// Status cycles at which the drive, stopped by its watchdog, got a setpoint again.
    resumed_at: Vec<usize>,
    /// The drive's own e-stop latch: tracks stopped whatever the setpoints say.
    estop_latched: bool,
    devs: Vec<Option<Deviation>>,
    cycle_high: usize,
    last_cycle16: Option<u16>,
    last_status: Option<StatusMode>,
    stats: VehicleStats,
    scratch: Vec<Stamped>,
    /// Delayed sensor inputs (`fix-delay`) and the clock time they are released at.
    delayed: Vec<(Duration, SensorInput)>,
}

fn plant_at(m: &Mission, wheels: WheelSpeeds) -> Result<Plant, SimError> {
    let s = &m.scenario;
    let truth = match s.truth.speed_curve {
        SpeedCurve::Paper => Calibration::paper_2024(),
        SpeedCurve::Nominal => Calibration::nominal(s.vehicle.wheel_radius_m),
    };
    Plant::new(
        s.vehicle,
        &s.truth,
        Box::new(truth.left.clone()),
        Box::new(truth.right.clone()),
        m.start_pose(),
        wheels,
        s.seed,
    )
}

impl VehicleSim {
    /// `launch` are the motor setpoints of a flying start (see [`Mission::launch_setpoints`]).
    pub fn new(
        codec: Codec,
        mission: Mission,
        launch: WheelSpeeds,
        cfg: VehicleConfig,
    ) -> Result<Self, SimError> {
        let s = &mission.scenario;
        let flying_now = mission.start == StartMode::Flying && cfg.launch_at_start;
        let plant = plant_at(
            &mission,
            if flying_now {
                launch
            } else {
                WheelSpeeds::ZERO
            },
        )?;
        let sensors = Sensors::new(&s.sensors, s.vehicle, s.seed)?;
        let t0 = match mission.start {
            StartMode::Rest => Some(Duration::ZERO),
            StartMode::Flying if flying_now => Some(Duration::ZERO),
            StartMode::Flying => None,
        };
        let n = s.cycles;
        let periods = if cfg.setpoint_timeout_periods.is_finite() {
            cfg.setpoint_timeout_periods.clamp(1.0, 100.0)
        } else {
            2.5
        };
        Ok(Self {
            codec,
            launch,
            setpoint_timeout: s.period.mul_f64(periods),
            cfg,
            plant,
            sensors,
            t0,
            local: Duration::ZERO,
            polled: false,
            setpoint: WheelSpeeds::ZERO,
            enabled: false,
            guard: CounterGuard::default(),
            last_setpoint_at: None,
            timed_out: false,
            resumed_at: Vec::new(),
            estop_latched: false,
            devs: vec![None; n + 1],
            cycle_high: 0,
            last_cycle16: None,
            last_status: None,
            stats: VehicleStats::default(),
            scratch: Vec::with_capacity(64),
            delayed: Vec::with_capacity(8),
            mission,
        })
    }

    pub fn launched_at(&self) -> Option<Duration> {
        match self.mission.start {
            StartMode::Flying => self.t0,
            StartMode::Rest => None,
        }
    }

    /// The truth model runs (from rest at once; a flying start once launched).
    pub fn moving(&self) -> bool {
        self.t0.is_some()
    }

    pub fn last_status(&self) -> Option<StatusMode> {
        self.last_status
    }

    pub fn stats(&self) -> VehicleStats {
        self.stats
    }

    pub fn codec(&self) -> &Codec {
        &self.codec
    }

    pub fn mission(&self) -> &Mission {
        &self.mission
    }

    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// Deviations of cycles 1..=N seen so far.
    pub fn deviations(&self) -> Vec<Deviation> {
        self.devs.iter().skip(1).flatten().copied().collect()
    }

    pub fn tracking(&self) -> TrackingMetrics {
        TrackingMetrics::from_deviations(&self.deviations())
    }

    /// Every time the drive resumed after its watchdog had stopped it: the largest deviation
    /// over the `window` cycles after (those compared so far).
    pub fn resumptions(&self, window: usize) -> Vec<Resumption> {
        self.resumed_at
            .iter()
            .map(|&cycle| {
                let end = (cycle + 1 + window).min(self.devs.len());
                let after = self.devs.get(cycle + 1..end).unwrap_or(&[]);
                Resumption {
                    cycle,
                    max_m: after
                        .iter()
                        .flatten()
                        .map(|d| d.position_m)
                        .fold(0.0, f64::max),
                    compared: after.iter().flatten().count(),
                }
            })
            .collect()
    }

    fn origin(&self) -> Duration {
        self.t0.unwrap_or_default()
    }

    /// Integrates the plant in 10 ms substeps up to `now` and appends the frames the sensors
    /// produced (stamped for sending at `now`).
    pub fn advance(&mut self, now: Duration, out: &mut Vec<RawFrame>) {
        self.advance_to(now, &mut Out::Frames(out));
    }

    /// As [`Self::advance`], handing the sensor samples over as they are, stamped with `now`:
    /// the in-process loop without the frame codec (`benthic sim`).
    pub fn advance_samples(&mut self, now: Duration, out: &mut Vec<Stamped>) {
        self.advance_to(now, &mut Out::Samples(out));
    }

    /// A setpoint handed over directly (no frame, no rolling counter): what the drive does with
    /// a valid `MotorSetpoint` frame received at `now`. A waiting flying start launches and
    /// appends its first samples to `out`.
    pub fn apply_setpoint(
        &mut self,
        setpoint: WheelSpeeds,
        enable: bool,
        now: Duration,
        out: &mut Vec<Stamped>,
    ) {
        self.accept_setpoint(setpoint, enable, now, &mut Out::Samples(out));
    }

    /// The plant's own time (since the launch).
    pub fn plant_time(&self) -> Duration {
        self.local
    }

    fn advance_to(&mut self, now: Duration, out: &mut Out<'_>) {
        if self.enabled
            && self
                .last_setpoint_at
                .is_some_and(|t| now.saturating_sub(t) > self.setpoint_timeout)
        {
            self.enabled = false;
            if !self.timed_out {
                self.timed_out = true;
                self.stats.setpoint_timeouts += 1;
                tracing::warn!("vehicle-sim: no valid setpoint, drive stopped");
            }
        }
        let target = now.saturating_sub(self.origin());
        let moving = self.t0.is_some();
        if !self.polled {
            self.polled = true;
            self.sensors
                .poll(Duration::ZERO, self.plant.state(), &mut self.scratch);
        }
        let u = if self.enabled && !self.estop_latched {
            self.setpoint
        } else {
            WheelSpeeds::ZERO
        };
        while self.local + SUBSTEP <= target {
            if moving {
                let stalled =
                    faults::active(&self.cfg.faults, FaultKind::DriveStall, self.local).is_some();
                if stalled {
                    self.stats.fault_drive_stalled_substeps += 1;
                }
                let u = if stalled { WheelSpeeds::ZERO } else { u };
                self.plant.step(u, SUBSTEP.as_secs_f64());
            }
            self.local += SUBSTEP;
            self.sensors
                .poll(self.local, self.plant.state(), &mut self.scratch);
        }
        self.flush(now, out);
    }

    fn flush(&mut self, now: Duration, out: &mut Out<'_>) {
        let origin = self.origin();
        let silence_from = self
            .cfg
            .silence_encoders_after
            .filter(|_| self.t0.is_some());
        let mut scratch = std::mem::take(&mut self.scratch);
        for s in scratch.drain(..) {
            if let SensorInput::Encoder { .. } = s.input
                && silence_from.is_some_and(|t| s.received_at >= t)
            {
                self.stats.encoder_frames_suppressed += 1;
                continue;
            }
            let Some(input) = self.inject(s, self.t0.is_some()) else {
                continue;
            };
            let input = shift(input, origin);
            if let Some(delay) = self.delay_of(&input, s.received_at) {
                self.stats.fault_fixes_delayed += 1;
                self.delayed.push((now + delay, input));
                continue;
            }
            self.encode(&input, now, out);
        }
        self.scratch = scratch;
        let mut i = 0;
        while i < self.delayed.len() {
            if self.delayed[i].0 <= now {
                let (_, input) = self.delayed.swap_remove(i);
                self.encode(&input, now, out);
            } else {
                i += 1;
            }
        }
        let c = self.sensors.counters();
        self.stats.usbl_fixes = c.usbl_fixes;
        self.stats.skipped_samples = c.skipped_samples;
    }

    fn encode(&mut self, input: &SensorInput, now: Duration, out: &mut Out<'_>) {
        match out {
            Out::Samples(v) => v.push(Stamped {
                received_at: now,
                input: *input,
            }),
            Out::Frames(v) => match self.codec.encode_sensor(input, now) {
                Ok(f) => {
                    self.stats.frames_built += 1;
                    v.push(f);
                }
                Err(_) => self.stats.encode_failures += 1,
            },
        }
    }

    /// Applies the silence and outlier faults to one sensor sample (plant time `s.received_at`):
    /// `None` if it is withheld.
    fn inject(&mut self, s: Stamped, launched: bool) -> Option<SensorInput> {
        if !launched || self.cfg.faults.is_empty() {
            return Some(s.input);
        }
        let on = |k| faults::active(&self.cfg.faults, k, s.received_at);
        let silenced = match s.input {
            SensorInput::Encoder { .. } => on(FaultKind::EncoderSilence).is_some(),
            SensorInput::InsAttitude { .. } => on(FaultKind::InsSilence).is_some(),
            SensorInput::InsPosition { .. } | SensorInput::UsblFix { .. } => {
                on(FaultKind::FixOutage).is_some()
            }
        };
        if silenced {
            self.stats.fault_frames_suppressed += 1;
            return None;
        }
        if let SensorInput::UsblFix {
            east_m,
            north_m,
            sigma_m,
            valid_at,
        } = s.input
            && let Some(j) = on(FaultKind::UsblJump)
        {
            let jump = j.value.unwrap_or(10.0);
            self.stats.fault_usbl_jumped += 1;
            return Some(SensorInput::UsblFix {
                east_m: east_m + jump,
                north_m,
                sigma_m,
                valid_at,
            });
        }
        Some(s.input)
    }

    /// The hold-back of a USBL fix produced at plant time `t` under `fix-delay`.
    fn delay_of(&self, input: &SensorInput, t: Duration) -> Option<Duration> {
        if !matches!(input, SensorInput::UsblFix { .. }) || self.t0.is_none() {
            return None;
        }
        let f = faults::active(&self.cfg.faults, FaultKind::FixDelay, t)?;
        Some(Duration::from_secs_f64(f.value.unwrap_or(3.0)))
    }

    fn launch(&mut self, now: Duration, out: &mut Out<'_>) {
        let s = &self.mission.scenario;
        match (
            plant_at(&self.mission, self.launch),
            Sensors::new(&s.sensors, s.vehicle, s.seed),
        ) {
            (Ok(p), Ok(sensors)) => {
                self.plant = p;
                self.sensors = sensors;
                self.t0 = Some(now);
                self.local = Duration::ZERO;
                self.polled = true;
                tracing::info!(
                    at_s = now.as_secs_f64(),
                    "vehicle-sim: launched (flying start)"
                );
                self.sensors
                    .poll(Duration::ZERO, self.plant.state(), &mut self.scratch);
                self.flush(now, out);
            }
            (Err(e), _) | (_, Err(e)) => tracing::error!(error = %e, "vehicle-sim: launch failed"),
        }
    }

    /// Whether the drive's own e-stop is latched.
    pub fn estop_latched(&self) -> bool {
        self.estop_latched
    }

    /// The drive's own e-stop path: any EStop on the command id stops the tracks at once and
    /// latches, whatever its MAC or length (the drive holds no key; a forged stop is a nuisance,
    /// a refused one a disaster). A ClearEStop releases this latch only; the supervisor's own
    /// latch, which needs an authenticated ClearEStop, keeps the setpoints disabled until then.
    fn on_command(&mut self, f: &RawFrame, now: Duration, out: &mut Vec<RawFrame>) {
        if self.codec.estop_asserted(f) {
            if !self.estop_latched {
                self.advance(now, out);
                self.estop_latched = true;
                self.stats.drive_estops += 1;
                tracing::warn!("vehicle-sim: EStop on the bus: drive stopped and latched");
            }
            return;
        }
        if self.estop_latched
            && let Ok(Decoded::Command(c)) = self.codec.decode(f, now)
            && c.clear_estop
        {
            self.advance(now, out);
            self.estop_latched = false;
            tracing::info!("vehicle-sim: ClearEStop: drive latch released");
        }
    }

    /// A frame received at `now` (after [`Self::advance`] to `now`).
    pub fn on_frame(&mut self, f: &RawFrame, now: Duration, out: &mut Vec<RawFrame>) {
        if f.id == self.codec.command_id() {
            self.on_command(f, now, out);
            return;
        }
        if self.codec.kind_of(f.id).is_none() {
            return;
        }
        match self.codec.decode(f, now) {
            Ok(Decoded::Setpoint(sp)) => {
                if self.guard.check(sp.counter).is_err() {
                    self.stats.setpoints_rejected_counter += 1;
                    return;
                }
                self.accept_setpoint(
                    WheelSpeeds::new(sp.left_rad_s, sp.right_rad_s),
                    sp.enable,
                    now,
                    &mut Out::Frames(out),
                );
            }
            Ok(Decoded::Status(st)) => {
                self.stats.statuses += 1;
                self.last_status = Some(st.mode);
                let cycle = self.unwrap_cycle(st.cycle);
                if self.t0.is_some() && cycle >= 1 && cycle < self.devs.len() {
                    self.advance(now, out);
                    if self.devs[cycle].is_none() {
                        let truth = self.plant.state().pose;
                        let reference = self.mission.reference.pose(cycle);
                        self.devs[cycle] = Some(Deviation::of(&truth, &reference));
                    }
                }
            }
            _ => {}
        }
    }

    /// A valid setpoint received at `now`: launches a waiting flying start, then drives.
    fn accept_setpoint(
        &mut self,
        setpoint: WheelSpeeds,
        enable: bool,
        now: Duration,
        out: &mut Out<'_>,
    ) {
        if self.t0.is_some()
            && faults::active(&self.cfg.faults, FaultKind::SetpointLoss, self.local).is_some()
        {
            self.stats.fault_setpoints_lost += 1;
            return;
        }
        self.stats.setpoints_accepted += 1;
        self.last_setpoint_at = Some(now);
        if self.timed_out {
            self.resumed_at
                .push(self.cycle_high + self.last_cycle16.map_or(0, usize::from));
        }
        self.timed_out = false;
        if enable && self.t0.is_none() {
            self.advance_to(now, out);
            self.launch(now, out);
        }
        self.advance_to(now, out);
        self.enabled = enable;
        self.setpoint = setpoint;
    }

    fn unwrap_cycle(&mut self, c: u16) -> usize {
        if let Some(last) = self.last_cycle16
            && c < last
            && last - c > 32_768
        {
            self.cycle_high += 65_536;
        }
        self.last_cycle16 = Some(c);
        self.cycle_high + usize::from(c)
    }
}

/// Where the sensor samples of a step go: encoded onto the bus, or handed over as they are.
enum Out<'a> {
    Frames(&'a mut Vec<RawFrame>),
    Samples(&'a mut Vec<Stamped>),
}

/// The input with its time of validity moved by `origin` (plant time → clock time).
fn shift(input: SensorInput, origin: Duration) -> SensorInput {
    match input {
        SensorInput::InsPosition {
            east_m,
            north_m,
            sigma_m,
            valid_at,
        } => SensorInput::InsPosition {
            east_m,
            north_m,
            sigma_m,
            valid_at: valid_at + origin,
        },
        SensorInput::UsblFix {
            east_m,
            north_m,
            sigma_m,
            valid_at,
        } => SensorInput::UsblFix {
            east_m,
            north_m,
            sigma_m,
            valid_at: valid_at + origin,
        },
        other => other,
    }
}

#[cfg(test)]
#[path = "vehicle_tests.rs"]
mod tests;
