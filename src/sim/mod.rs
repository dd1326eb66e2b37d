//! Truth model of `benthic sim` (the stand-in for the paper's RecurDyn co-simulation): plant, sensors and their errors.
//!
//! The plant ([`plant::Plant`]) deliberately differs from the controller's nominal kinematics
//! (`model.rs`) in these ways: actuator lag, per-track speed factor, patchy sinkage,
//! skid steering with side slip and an ocean current. The sensors ([`sensors::Sensors`]) turn the
//! true state into the same decoded, stamped inputs the CAN driver produces.
//!
//! Every random effect draws from its own ChaCha8 stream derived from one seed
//! (the run seed with a per-effect ChaCha stream number), so switching one effect off never changes the draws of another.

pub mod actuator;
pub mod chassis;
pub mod current;
pub mod plant;
pub mod sensor_config;
pub mod sensors;
pub mod sinkage;
pub mod truth;

pub use chassis::{ChassisRow, ChassisTestConfig, chassis_test};
pub use plant::{NominalTrack, Plant, PlantFaults, PlantState, TrackResponse, WheelAngles};
pub use sensor_config::{
    AttitudeConfig, EncoderConfig, InsPositionConfig, SensorConfig, SensorProfileKind, UsblConfig,
};
pub use sensors::{SensorCounters, Sensors};
pub use truth::{
    ActuatorConfig, CurrentConfig, SinkageConfig, SkidConfig, SpeedCurve, TrackFactorConfig,
    TruthConfig,
};

use crate::model::ModelError;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use thiserror::Error;

/// Errors from building the truth model or its sensors.
#[derive(Debug, Error, PartialEq)]
pub enum SimError {
    #[error("{field} = {value} is out of range; allowed {allowed}")]
    OutOfRange {
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
    #[error("initial {what} is not finite")]
    NonFiniteInitial { what: &'static str },
    #[error(transparent)]
    Vehicle(#[from] ModelError),
}

/// One independent random stream per effect. The numbers are part of the reproducibility
/// contract: changing them changes every recorded run for a given seed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub(crate) enum Stream {
    Current = 1,
    Sinkage = 2,
    EncoderLeft = 16,
    EncoderRight = 17,
    Attitude = 18,
    InsPosition = 19,
    Usbl = 20,
    ChassisLeft = 32,
    ChassisRight = 33,
}

/// The generator of `stream` for a run seeded with `seed`.
pub(crate) fn stream_rng(seed: u64, stream: Stream) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream as u64);
    rng
}

/// Range check used by every `validate` of this module.
pub(crate) fn check(
    field: &'static str,
    value: f64,
    lo: f64,
    hi: f64,
    allowed: &'static str,
) -> Result<(), SimError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(SimError::OutOfRange {
            field,
            value,
            allowed,
        })
    }
}

/// Counts a rejected input and warns on the 1st, 2nd, 4th, 8th, … occurrence, so a controller
/// stuck producing NaN cannot flood the log at the substep rate.
pub(crate) fn count_and_warn(counter: &mut u64, what: &str) {
    *counter = counter.saturating_add(1);
    if counter.is_power_of_two() {
        tracing::warn!(count = *counter, "sim: {what}");
    }
}

/// The truth model's track response is a calibration curve (the paper's polynomial) — the same
/// type the controller believes in, scaled per track by the truth model's own factors.
impl TrackResponse for crate::correction::TrackCurve {
    fn track_speed_mps(&self, wheel_rad_s: f64) -> f64 {
        crate::correction::TrackCurve::track_speed_mps(self, wheel_rad_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngCore;

    #[test]
    fn streams_are_independent_and_reproducible() {
        let a1 = stream_rng(7, Stream::Current).next_u64();
        let a2 = stream_rng(7, Stream::Current).next_u64();
        let b = stream_rng(7, Stream::Sinkage).next_u64();
        let c = stream_rng(8, Stream::Current).next_u64();
        assert_eq!(a1, a2);
        assert_ne!(a1, b);
        assert_ne!(a1, c);
    }

    #[test]
    fn check_names_field_and_range() {
        let e = check("truth.x", f64::NAN, 0.0, 1.0, "0..=1").unwrap_err();
        assert!(e.to_string().contains("truth.x = NaN"), "{e}");
        assert!(check("truth.x", 1.0, 0.0, 1.0, "0..=1").is_ok());
    }
}
