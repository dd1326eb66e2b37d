//! The controller configurations `benthic sim`, `run` and the recordings name: which pose source
//! feeds which controller (the paper's MPC / MPC+KF / MPC+AKF, the offset-free MPC+AKF+d, NMPC).

use super::{SupervisorConfig, SupervisorError};
use crate::control::mpc::LtvMpc;
use crate::control::{ControlOutput, Controller, Nmpc, NmpcRti, ReferenceWindow};
use crate::estimate::EstimatorKind;
use crate::model::{Pose, WheelSpeeds};
use serde::{Deserialize, Serialize};

/// Which pose source feeds the MPC (the paper's three configurations).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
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
    /// Offset-free MPC: the AKF also estimates the ocean current and each track's slip, and the
    /// MPC predicts with them.
    #[serde(rename = "mpc-akf-d")]
    MpcAkfD,
}

impl ControllerChoice {
    pub const ALL: [ControllerChoice; 6] = [
        Self::Mpc,
        Self::MpcKf,
        Self::MpcAkf,
        Self::MpcAkfD,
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
            Self::MpcAkfD => "mpc-akf-d",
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
            Self::MpcAkfD => "MPC+AKF+d",
        }
    }

    pub fn estimator(self) -> Option<EstimatorKind> {
        match self {
            Self::Mpc | Self::Nmpc | Self::NmpcRti => None,
            Self::MpcKf => Some(EstimatorKind::Kalman),
            Self::MpcAkf | Self::MpcAkfD => Some(EstimatorKind::Adaptive),
        }
    }

    /// Whether the estimator carries disturbance states that the MPC predicts with.
    pub fn estimates_disturbance(self) -> bool {
        matches!(self, Self::MpcAkfD)
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.as_str() == s)
    }

    /// Every name [`Self::parse`] accepts, comma-separated, for error messages.
    pub fn names() -> String {
        Self::ALL.map(Self::as_str).join(", ")
    }
}

/// The controller `cfg` asks for (also used to rebuild it with new weights on a reload).
pub(super) fn build_controller(
    cfg: &SupervisorConfig,
) -> Result<Box<dyn Controller + Send>, SupervisorError> {
    Ok(match cfg.controller {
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
    })
}

/// The reference is padded past the route's end and tracking stops at the end, so a short window
/// means a logic error; answer it like a solver failure instead of panicking.
pub(super) fn unreachable_window(
    mpc: &mut dyn Controller,
    pose: &Pose,
    u_prev: WheelSpeeds,
) -> ControlOutput {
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
