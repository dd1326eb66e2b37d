//! Pose estimation (paper §3.2, Eq. 13–20): shared error, kind and outcome types of the estimator module.
//!
//! - [`kalman`]: generic linear Kalman filter core on fixed-size matrices (Eq. 14–18, Joseph form).
//! - [`adaptive`]: Sage–Husa measurement-noise adaptation (Eq. 19–20) and the gated measurement
//!   channel that both the KF and the AKF use.
//! - [`PoseFilter`]: the vehicle's [x, y, φ] filter with odometry prediction, heading and position
//!   updates, and replay of delayed (USBL) fixes from a bounded history.

pub mod adaptive;
mod config;
mod history;
pub mod kalman;
pub mod motion;
mod pose;

pub use adaptive::{ChannelOutcome, ChannelParams, ChannelState, SageHusa, bound_covariance};
pub use config::{DisturbanceConfig, EstimatorConfig, HeadingChannelConfig, PositionChannelConfig};
pub use kalman::{Innovation, LinearKf, Posterior};
pub use pose::{DisturbanceEstimate, MeasurementNoise, PoseFilter, PositionSource};

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Errors of the estimator module.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum EstimateError {
    #[error("estimator.{field} = {value} is out of range; allowed {allowed}")]
    OutOfRange {
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
    #[error("estimator: {what} is not finite")]
    NonFinite { what: &'static str },
    #[error("estimator: innovation covariance ({dims}×{dims}) is not positive definite")]
    SingularInnovation { dims: usize },
    #[error("estimator: {what} is not positive definite")]
    NotPositiveDefinite { what: &'static str },
}

/// Which filter the pose estimator runs: the paper's KF (fixed R from the stated sigmas) or AKF
/// (Sage–Husa adapted R).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EstimatorKind {
    Kalman,
    Adaptive,
}

/// A measurement channel of the pose filter; each has its own noise model, gate and statistics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Channel {
    /// INS heading (1-D, rad).
    Heading,
    /// INS position (2-D east/north, m; accurate, frequent).
    InsPosition,
    /// Acoustic USBL fix (2-D east/north, m; metres of noise, seconds late).
    Usbl,
}

/// Result of offering one measurement to the pose filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UpdateOutcome {
    /// Applied; `nis` is the normalised innovation squared εᵀ S⁻¹ ε against the R in use.
    Accepted { nis: f64 },
    /// Failed the Mahalanobis gate; the state is unchanged (the AKF still learns from a capped sample).
    RejectedOutlier { nis: f64 },
    /// Describes a moment older than the stored history.
    TooOld,
    /// Non-finite value, non-positive sigma, or a numerically failed update; the state is unchanged.
    Invalid,
}

/// Counters of one measurement channel.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ChannelStats {
    /// Applied to the state (including forced re-acquisitions).
    pub accepted: u64,
    pub rejected_outliers: u64,
    /// Accepted despite failing the gate, after `reacquire_after_rejections` consecutive rejections.
    pub forced_accepts: u64,
    pub too_old: u64,
    pub invalid: u64,
    /// Applied in the past and re-propagated to the present (delayed fixes).
    pub delayed: u64,
}

impl ChannelStats {
    fn add(&mut self, o: &ChannelStats) {
        self.accepted += o.accepted;
        self.rejected_outliers += o.rejected_outliers;
        self.forced_accepts += o.forced_accepts;
        self.too_old += o.too_old;
        self.invalid += o.invalid;
        self.delayed += o.delayed;
    }
}

/// Counters of the pose filter (for status frames, recording and tests).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct FilterStats {
    pub heading: ChannelStats,
    pub ins_position: ChannelStats,
    pub usbl: ChannelStats,
    /// `predict_to` calls with a time earlier than the filter's time (ignored).
    pub stale_predicts: u64,
    /// `predict_to` calls with non-finite odometry (ignored).
    pub invalid_predicts: u64,
    /// History events re-applied while inserting delayed measurements.
    pub replayed_events: u64,
}

impl FilterStats {
    pub fn channel(&self, c: Channel) -> &ChannelStats {
        match c {
            Channel::Heading => &self.heading,
            Channel::InsPosition => &self.ins_position,
            Channel::Usbl => &self.usbl,
        }
    }

    fn channel_mut(&mut self, c: Channel) -> &mut ChannelStats {
        match c {
            Channel::Heading => &mut self.heading,
            Channel::InsPosition => &mut self.ins_position,
            Channel::Usbl => &mut self.usbl,
        }
    }

    /// Sum over all channels.
    pub fn total(&self) -> ChannelStats {
        let mut t = self.heading;
        t.add(&self.ins_position);
        t.add(&self.usbl);
        t
    }
}
