//! Decoded sensor inputs and actuator outputs of the supervisor core: the same types whether they come
//! from the simulator, SocketCAN or a replayed log.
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
