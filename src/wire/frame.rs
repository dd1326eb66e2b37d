//! Typed CAN frames of benthic's contract: [`RawFrame`] ↔ decoded sensor inputs, surface
//! commands, motor setpoints and status, on top of the DBC-driven [`Codec`]; and the
//! rolling-counter guard for the safety-relevant frames.
//!
//! Time of validity (InsPosition, UsblFix): the frame carries an **age**, the time from the
//! moment the data describes to the start of transmission, and the receiver sets
//! `valid_at = received_at − age` on its own clock. An age needs no clock shared between the INS
//! or USBL node and the supervisor (whose epoch is the start of its run and restarts with it); the
//! error it adds is the bus latency, under 1 ms at 500 kbit/s and this bus load, well below the
//! age's 10 ms / 20 ms resolution. A frame whose age reaches back before the supervisor's epoch is
//! dropped (`ValidBeforeEpoch`, counted apart from the rejections): `Duration` cannot be negative
//! and no estimator state exists then.
//!
//! Protection of MotorSetpoint: a 4-bit rolling counter and a CRC-8 (`crc.rs`) over the id and
//! payload. [`Codec::decode`] checks DLC, then CRC, then every signal's range; the counter needs
//! per-sender state, so the receiver keeps a [`CounterGuard`]. SurfaceCommand carries a
//! freshness value and a MAC instead, verified by the supervisor (`crate::auth`).

use crate::inputs::{SensorInput, Track};
use crate::wire::counter::check_counter;
pub use crate::wire::counter::{CounterGuard, CounterStats};
use crate::wire::crc::frame_crc;
use crate::wire::dbc::{Codec, MessageKind, MessageSpec};
use crate::wire::signal::ValueFault;
pub use crate::wire::values::{FaultBits, ModeRequest, StatusMode};
pub use command::{SurfaceCommand, command_byte};
pub use progress::{MissionProgress, ResumeState};
use std::fmt;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

mod command;
mod progress;

/// A classic CAN frame as the codec sees it; the socket layer converts to and from its own type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct RawFrame {
    /// 11-bit identifier.
    pub id: u16,
    /// Payload; bytes at `len..` are zero in encoded frames and ignored when decoding.
    pub data: [u8; 8],
    pub len: u8,
}

impl RawFrame {
    /// `None` if `id` is not an 11-bit id or `payload` is longer than 8 bytes.
    pub fn new(id: u16, payload: &[u8]) -> Option<Self> {
        if id > crate::wire::dbc::MAX_STANDARD_ID || payload.len() > 8 {
            return None;
        }
        let mut data = [0u8; 8];
        data[..payload.len()].copy_from_slice(payload);
        Some(Self {
            id,
            data,
            len: payload.len() as u8,
        })
    }

    /// The first `len` bytes (at most 8).
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len.min(8))]
    }
}

/// candump-style `ID#HEX`, e.g. `020#C409C40910AB`.
impl fmt::Display for RawFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:03X}#", self.id)?;
        for b in self.payload() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

/// Wheel-speed setpoints for both tracks (`MotorSetpoint`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorSetpoint {
    pub left_rad_s: f64,
    pub right_rad_s: f64,
    pub enable: bool,
    /// Rolling counter 0..=15; the sender advances it by one per frame.
    pub counter: u8,
}

/// Supervisor heartbeat (`SupervisorStatus`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupervisorStatus {
    pub mode: StatusMode,
    pub faults: FaultBits,
    pub lateral_deviation_m: f64,
    /// Encoded in 20 µs steps up to 1 310 700 µs: clamp before encoding if it can be longer.
    pub solve_time_us: u32,
    pub cycle: u16,
}

/// Everything `InsAttitude` carries; [`SensorInput::InsAttitude`] keeps only what the core uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Attitude {
    pub heading_rad: f64,
    pub yaw_rate_rad_s: f64,
    pub heading_sigma_rad: f64,
    pub roll_rad: f64,
    pub pitch_rad: f64,
}

/// One decoded frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decoded {
    Sensor(SensorInput),
    Command(SurfaceCommand),
    Setpoint(MotorSetpoint),
    Status(SupervisorStatus),
    Progress(MissionProgress),
}

/// Why a frame could not be encoded, decoded or accepted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    #[error("id {id:#05x} is not in the CAN contract")]
    UnknownId { id: u16 },
    #[error("{message}: DLC {got}, expected {expected}")]
    WrongDlc {
        message: &'static str,
        expected: u8,
        got: u8,
    },
    #[error("{message}.{signal} = {value} is out of range; allowed {min}..={max}")]
    OutOfRange {
        message: &'static str,
        signal: &'static str,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("{message}.{signal} = {value} is not a finite number")]
    NonFinite {
        message: &'static str,
        signal: &'static str,
        value: f64,
    },
    #[error("{message}.{signal}: raw value {raw} is not in the value table")]
    UnknownValue {
        message: &'static str,
        signal: &'static str,
        raw: i64,
    },
    #[error("{message}: CRC {got:#04x}, expected {expected:#04x}")]
    BadCrc {
        message: &'static str,
        expected: u8,
        got: u8,
    },
    #[error("frame is a {got}, expected a {expected}")]
    WrongMessage {
        expected: &'static str,
        got: &'static str,
    },
    #[error("{message}: valid_at {valid_at:?} is later than the send time {sent_at:?}")]
    ValidAfterSend {
        message: &'static str,
        valid_at: Duration,
        sent_at: Duration,
    },
    #[error(
        "{message}: age {age:?} reaches back before the supervisor's epoch (received at {received_at:?})"
    )]
    ValidBeforeEpoch {
        message: &'static str,
        age: Duration,
        received_at: Duration,
    },
    #[error("rolling counter {counter} is out of range; allowed 0..=15")]
    CounterOutOfRange { counter: u8 },
    #[error("rolling counter {counter} repeated")]
    CounterRepeated { counter: u8 },
    #[error("rolling counter went back from {last} to {got}")]
    CounterStale { last: u8, got: u8 },
    #[error("rolling counter jumped from {last} to {got}; at most {max_delta} steps allowed")]
    CounterJump { last: u8, got: u8, max_delta: u8 },
    #[error("counter_guard.max_delta = {max_delta} is out of range; allowed 1..=7")]
    BadMaxDelta { max_delta: u8 },
}

/// Reject counters of a [`Codec`] (shared by every user of it).
#[derive(Debug, Default)]
pub(crate) struct Counters {
    decoded: AtomicU64,
    unknown_id: AtomicU64,
    wrong_dlc: AtomicU64,
    bad_crc: AtomicU64,
    out_of_range: AtomicU64,
    other: AtomicU64,
    before_epoch: AtomicU64,
    encode_rejected: AtomicU64,
    /// One "rejected CAN frame" warning per interval: a babbling node must not flood the log.
    reject_log: crate::ratelimit::SharedRateLimiter,
}

/// Snapshot of [`Codec::stats`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CodecStats {
    pub decoded: u64,
    pub unknown_id: u64,
    pub wrong_dlc: u64,
    pub bad_crc: u64,
    /// Raw values outside the DBC range and raw values missing from a value table.
    pub out_of_range: u64,
    pub other: u64,
    /// Well-formed position fixes whose age reaches back before the supervisor's epoch (measured
    /// before this run started): returned as errors, counted apart from the rejections.
    pub before_epoch: u64,
    pub encode_rejected: u64,
}

fn bump(c: &AtomicU64) {
    c.fetch_add(1, Ordering::Relaxed);
}

fn flag(on: bool) -> f64 {
    if on { 1.0 } else { 0.0 }
}

fn secs_to_duration(s: f64) -> Option<Duration> {
    (s.is_finite() && (0.0..1e9).contains(&s))
        .then(|| Duration::from_nanos((s * 1e9).round() as u64))
}

impl Codec {
    /// Decodes one received frame: DLC, then CRC (protected messages), then every signal's
    /// range. Rejections are counted ([`Codec::stats`]) and logged.
    pub fn decode(&self, f: &RawFrame, received_at: Duration) -> Result<Decoded, FrameError> {
        let result = self.decode_inner(f, received_at);
        let c = &self.counters;
        match &result {
            Ok(_) => bump(&c.decoded),
            // Not a bad frame: a supervisor that starts on a bus whose INS and USBL already
            // send sees fixes older than itself.
            Err(FrameError::ValidBeforeEpoch { .. }) => bump(&c.before_epoch),
            Err(e) => {
                bump(match e {
                    FrameError::UnknownId { .. } => &c.unknown_id,
                    FrameError::WrongDlc { .. } => &c.wrong_dlc,
                    FrameError::BadCrc { .. } => &c.bad_crc,
                    FrameError::OutOfRange { .. } | FrameError::UnknownValue { .. } => {
                        &c.out_of_range
                    }
                    _ => &c.other,
                });
                if let Some(suppressed) = c.reject_log.check(received_at) {
                    tracing::warn!(frame = %f, error = %e, suppressed, "rejected CAN frame");
                }
            }
        }
        result
    }

    /// Full content of an `InsAttitude` frame, roll and pitch included.
    pub fn decode_attitude(&self, f: &RawFrame) -> Result<Attitude, FrameError> {
        let m = self.checked(f)?;
        if m.kind != MessageKind::InsAttitude {
            return Err(FrameError::WrongMessage {
                expected: MessageKind::InsAttitude.dbc_name(),
                got: m.kind.dbc_name(),
            });
        }
        let [heading, yaw, roll, pitch, sigma] = self.values(m, f)?;
        Ok(Attitude {
            heading_rad: heading,
            yaw_rate_rad_s: yaw,
            heading_sigma_rad: sigma,
            roll_rad: roll,
            pitch_rad: pitch,
        })
    }

    pub fn stats(&self) -> CodecStats {
        let c = &self.counters;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        CodecStats {
            decoded: get(&c.decoded),
            unknown_id: get(&c.unknown_id),
            wrong_dlc: get(&c.wrong_dlc),
            bad_crc: get(&c.bad_crc),
            out_of_range: get(&c.out_of_range),
            other: get(&c.other),
            before_epoch: get(&c.before_epoch),
            encode_rejected: get(&c.encode_rejected),
        }
    }

    /// `MotorSetpoint` with `s.counter` and the CRC filled in.
    pub fn encode_setpoint(&self, s: &MotorSetpoint) -> Result<RawFrame, FrameError> {
        let r = check_counter(s.counter).and_then(|()| {
            let values = [
                s.left_rad_s,
                s.right_rad_s,
                f64::from(s.counter),
                flag(s.enable),
                0.0,
            ];
            self.encode_values(MessageKind::MotorSetpoint, &values)
        });
        self.finish_encode(r)
    }

    pub fn encode_status(&self, s: &SupervisorStatus) -> Result<RawFrame, FrameError> {
        let values = [
            s.mode as i64 as f64,
            f64::from(s.faults.bits()),
            s.lateral_deviation_m,
            f64::from(s.solve_time_us),
            f64::from(s.cycle),
        ];
        self.finish_encode(self.encode_values(MessageKind::SupervisorStatus, &values))
    }

    /// `InsAttitude` with roll and pitch.
    pub fn encode_attitude(&self, a: &Attitude) -> Result<RawFrame, FrameError> {
        let values = [
            a.heading_rad,
            a.yaw_rate_rad_s,
            a.roll_rad,
            a.pitch_rad,
            a.heading_sigma_rad,
        ];
        self.finish_encode(self.encode_values(MessageKind::InsAttitude, &values))
    }

    /// The frame a sensor node sends for `s` at `sent_at` (same clock as `valid_at`); for the
    /// vehicle-sim side. Attitude frames carry zero roll and pitch (use [`Codec::encode_attitude`]
    /// for more).
    pub fn encode_sensor(
        &self,
        s: &SensorInput,
        sent_at: Duration,
    ) -> Result<RawFrame, FrameError> {
        let r = match *s {
            SensorInput::Encoder {
                track,
                wheel_speed_rad_s,
                ticks,
            } => {
                let kind = match track {
                    Track::Left => MessageKind::TrackEncoderLeft,
                    Track::Right => MessageKind::TrackEncoderRight,
                };
                self.encode_values(kind, &[wheel_speed_rad_s, f64::from(ticks)])
            }
            SensorInput::InsAttitude {
                heading_rad,
                yaw_rate_rad_s,
                heading_sigma_rad,
            } => {
                let values = [heading_rad, yaw_rate_rad_s, 0.0, 0.0, heading_sigma_rad];
                self.encode_values(MessageKind::InsAttitude, &values)
            }
            SensorInput::InsPosition {
                east_m,
                north_m,
                sigma_m,
                valid_at,
            } => self.encode_fix(
                MessageKind::InsPosition,
                east_m,
                north_m,
                sigma_m,
                valid_at,
                sent_at,
            ),
            SensorInput::UsblFix {
                east_m,
                north_m,
                sigma_m,
                valid_at,
            } => self.encode_fix(
                MessageKind::UsblFix,
                east_m,
                north_m,
                sigma_m,
                valid_at,
                sent_at,
            ),
        };
        self.finish_encode(r)
    }

    fn encode_fix(
        &self,
        kind: MessageKind,
        east_m: f64,
        north_m: f64,
        sigma_m: f64,
        valid_at: Duration,
        sent_at: Duration,
    ) -> Result<RawFrame, FrameError> {
        let age = sent_at
            .checked_sub(valid_at)
            .ok_or(FrameError::ValidAfterSend {
                message: kind.dbc_name(),
                valid_at,
                sent_at,
            })?;
        self.encode_values(kind, &[east_m, north_m, sigma_m, age.as_secs_f64()])
    }

    fn finish_encode(&self, r: Result<RawFrame, FrameError>) -> Result<RawFrame, FrameError> {
        if let Err(e) = &r {
            bump(&self.counters.encode_rejected);
            tracing::warn!(error = %e, "CAN frame not encoded");
        }
        r
    }

    /// Packs `values` (in [`MessageKind::signal_names`] order; the Crc slot is ignored) and
    /// fills the CRC of protected messages.
    fn encode_values(&self, kind: MessageKind, values: &[f64]) -> Result<RawFrame, FrameError> {
        let m = self.message(kind);
        debug_assert_eq!(values.len(), m.signals.len(), "{}", kind.dbc_name());
        let mut data = [0u8; 8];
        for (spec, &value) in m.signals.iter().zip(values) {
            if spec.name == "Crc" {
                continue;
            }
            let raw = spec.raw_from_physical(value).map_err(|fault| match fault {
                ValueFault::NonFinite => FrameError::NonFinite {
                    message: kind.dbc_name(),
                    signal: spec.name,
                    value,
                },
                ValueFault::OutOfRange => FrameError::OutOfRange {
                    message: kind.dbc_name(),
                    signal: spec.name,
                    value,
                    min: spec.min,
                    max: spec.max,
                },
            })?;
            spec.insert(&mut data, raw);
        }
        let dlc = usize::from(m.dlc);
        if let Some(i) = m.crc_byte {
            data[i] = frame_crc(m.id, &data[..dlc], i);
        }
        Ok(RawFrame {
            id: m.id,
            data,
            len: m.dlc,
        })
    }

    /// The frame's message, after the DLC and (protected messages) the CRC check.
    fn checked(&self, f: &RawFrame) -> Result<&MessageSpec, FrameError> {
        let kind = self
            .kind_of(f.id)
            .ok_or(FrameError::UnknownId { id: f.id })?;
        let m = self.message(kind);
        if f.len != m.dlc {
            return Err(FrameError::WrongDlc {
                message: kind.dbc_name(),
                expected: m.dlc,
                got: f.len,
            });
        }
        if let Some(i) = m.crc_byte {
            let expected = frame_crc(m.id, &f.data[..usize::from(m.dlc)], i);
            if f.data[i] != expected {
                return Err(FrameError::BadCrc {
                    message: kind.dbc_name(),
                    expected,
                    got: f.data[i],
                });
            }
        }
        Ok(m)
    }

    /// Physical values of every signal, in [`MessageKind::signal_names`] order.
    fn values<const N: usize>(
        &self,
        m: &MessageSpec,
        f: &RawFrame,
    ) -> Result<[f64; N], FrameError> {
        debug_assert_eq!(N, m.signals.len(), "{}", m.kind.dbc_name());
        let mut out = [0.0; N];
        for (slot, spec) in out.iter_mut().zip(&m.signals) {
            let raw = spec.extract(&f.data);
            *slot = spec
                .physical_from_raw(raw)
                .map_err(|_| FrameError::OutOfRange {
                    message: m.kind.dbc_name(),
                    signal: spec.name,
                    value: raw as f64 * spec.factor + spec.offset,
                    min: spec.min,
                    max: spec.max,
                })?;
        }
        Ok(out)
    }

    fn decode_inner(&self, f: &RawFrame, received_at: Duration) -> Result<Decoded, FrameError> {
        let m = self.checked(f)?;
        let name = m.kind.dbc_name();
        let unknown = |signal, raw: f64| FrameError::UnknownValue {
            message: name,
            signal,
            raw: raw as i64,
        };
        Ok(match m.kind {
            MessageKind::SurfaceCommand => {
                let [mode, estop, clear, freshness, mac] = self.values(m, f)?;
                Decoded::Command(SurfaceCommand {
                    mode_request: ModeRequest::from_raw(mode as i64)
                        .ok_or_else(|| unknown("ModeRequest", mode))?,
                    estop: estop != 0.0,
                    clear_estop: clear != 0.0,
                    freshness_low: freshness as u32,
                    mac: mac as u32,
                })
            }
            MessageKind::MotorSetpoint => {
                let [left, right, counter, enable, _crc] = self.values(m, f)?;
                Decoded::Setpoint(MotorSetpoint {
                    left_rad_s: left,
                    right_rad_s: right,
                    enable: enable != 0.0,
                    counter: counter as u8,
                })
            }
            MessageKind::TrackEncoderLeft | MessageKind::TrackEncoderRight => {
                let [speed, ticks] = self.values(m, f)?;
                let track = if m.kind == MessageKind::TrackEncoderLeft {
                    Track::Left
                } else {
                    Track::Right
                };
                Decoded::Sensor(SensorInput::Encoder {
                    track,
                    wheel_speed_rad_s: speed,
                    ticks: ticks as u32,
                })
            }
            MessageKind::InsAttitude => {
                let a = self.decode_attitude(f)?;
                Decoded::Sensor(SensorInput::InsAttitude {
                    heading_rad: a.heading_rad,
                    yaw_rate_rad_s: a.yaw_rate_rad_s,
                    heading_sigma_rad: a.heading_sigma_rad,
                })
            }
            MessageKind::InsPosition | MessageKind::UsblFix => {
                let [east_m, north_m, sigma_m, age_s] = self.values(m, f)?;
                let age = secs_to_duration(age_s).ok_or(FrameError::OutOfRange {
                    message: name,
                    signal: "Age",
                    value: age_s,
                    min: 0.0,
                    max: 1e9,
                })?;
                let valid_at =
                    received_at
                        .checked_sub(age)
                        .ok_or(FrameError::ValidBeforeEpoch {
                            message: name,
                            age,
                            received_at,
                        })?;
                Decoded::Sensor(if m.kind == MessageKind::InsPosition {
                    SensorInput::InsPosition {
                        east_m,
                        north_m,
                        sigma_m,
                        valid_at,
                    }
                } else {
                    SensorInput::UsblFix {
                        east_m,
                        north_m,
                        sigma_m,
                        valid_at,
                    }
                })
            }
            MessageKind::SupervisorStatus => {
                let [mode, faults, deviation, solve_us, cycle] = self.values(m, f)?;
                Decoded::Status(SupervisorStatus {
                    mode: StatusMode::from_raw(mode as i64).ok_or_else(|| unknown("Mode", mode))?,
                    faults: FaultBits::from_bits(faults as u16),
                    lateral_deviation_m: deviation,
                    solve_time_us: solve_us as u32,
                    cycle: cycle as u16,
                })
            }
            MessageKind::MissionProgress => {
                let [progress_m, route_length_m, resume, segments] = self.values(m, f)?;
                Decoded::Progress(MissionProgress {
                    progress_m,
                    route_length_m,
                    resume: ResumeState::from_raw(resume as i64)
                        .ok_or_else(|| unknown("ResumeState", resume))?,
                    segments_completed: segments as u16,
                })
            }
        })
    }
}

#[cfg(test)]
mod tests;
