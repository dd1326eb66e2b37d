//! Decoded inputs of the supervisor core, sensor samples and surface commands: the same types
//! whether they come from the simulator, SocketCAN or a replayed log (the frame layouts that
//! carry them are `wire`'s).
//!
//! Times are `Duration`s on the supervisor's monotonic clock (time since start of the run).

use serde::{Deserialize, Serialize};
use std::time::Duration;

/// Which drive track a frame belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Track {
    Left,
    Right,
}

/// One decoded sensor message.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SensorInput {
    /// Track encoder: measured drive-wheel angular speed and a free-running tick counter.
    Encoder {
        track: Track,
        wheel_speed_rad_s: f64,
        ticks: u32,
    },
    /// INS attitude: heading (counter-clockwise from east, rad) and yaw rate.
    InsAttitude {
        heading_rad: f64,
        yaw_rate_rad_s: f64,
        heading_sigma_rad: f64,
    },
    /// INS position in the local frame, valid at `valid_at`.
    InsPosition {
        east_m: f64,
        north_m: f64,
        sigma_m: f64,
        valid_at: Duration,
    },
    /// Acoustic (USBL) fix: describes the moment `valid_at`, arrives seconds later.
    UsblFix {
        east_m: f64,
        north_m: f64,
        sigma_m: f64,
        valid_at: Duration,
    },
}

/// A sensor input stamped with its arrival time at the supervisor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stamped {
    pub received_at: Duration,
    pub input: SensorInput,
}

/// Mode requested by the surface (`SurfaceCommand.ModeRequest`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ModeRequest {
    /// Keep the current mode.
    None = 0,
    Standby = 1,
    Track = 2,
    /// Stop in place; tracking can resume.
    Hold = 3,
    /// Controlled stop that ends the mission.
    Stop = 4,
    /// Continue the mission from its saved progress after a restart (elsewhere as `Track`).
    Resume = 5,
    /// Drop the saved progress and start the mission as new, joined from where the vehicle is
    /// as at a first start (from Standby or Done).
    Restart = 6,
}

impl ModeRequest {
    pub const ALL: [ModeRequest; 7] = [
        Self::None,
        Self::Standby,
        Self::Track,
        Self::Hold,
        Self::Stop,
        Self::Resume,
        Self::Restart,
    ];

    /// Its name in the DBC value table.
    pub fn dbc_name(self) -> &'static str {
        match self {
            Self::None => "None",
            Self::Standby => "Standby",
            Self::Track => "Track",
            Self::Hold => "Hold",
            Self::Stop => "Stop",
            Self::Resume => "Resume",
            Self::Restart => "Restart",
        }
    }

    pub fn from_raw(raw: i64) -> Option<Self> {
        Self::ALL.into_iter().find(|m| *m as i64 == raw)
    }
}

/// Operator command from the surface (`SurfaceCommand`), authenticated (`crate::auth`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceCommand {
    pub mode_request: ModeRequest,
    pub estop: bool,
    pub clear_estop: bool,
    /// Low 24 bits of the sender's freshness value.
    pub freshness_low: u32,
    /// Truncated AES-CMAC over the id, [`SurfaceCommand::command_byte`] and the freshness.
    pub mac: u32,
}

/// The byte the command MAC covers: ModeRequest in bits 0-3, EStop bit 4, ClearEStop bit 5
/// (the decoded values, so that what is authenticated is exactly what is acted on).
pub fn command_byte(mode_request: ModeRequest, estop: bool, clear_estop: bool) -> u8 {
    (mode_request as u8 & 0x0f) | (u8::from(estop) << 4) | (u8::from(clear_estop) << 5)
}

impl SurfaceCommand {
    pub fn command_byte(&self) -> u8 {
        command_byte(self.mode_request, self.estop, self.clear_estop)
    }

    /// What [`crate::auth::Verifier::check`] needs.
    pub fn authenticated(&self) -> crate::auth::Authenticated {
        crate::auth::Authenticated {
            command: self.command_byte(),
            freshness_low: self.freshness_low,
            mac: self.mac,
        }
    }
}
