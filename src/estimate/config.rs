//! Configuration of the pose estimator (process noise, initial uncertainty, Sage–Husa forgetting,
//! per-channel noise bounds and gates, delayed-fix history) with defaults and validation.

use super::EstimateError;
use super::adaptive::ChannelParams;
use serde::{Deserialize, Serialize};

/// Pose-filter settings. Process noise is a random walk whose variance grows with time and with
/// distance travelled / angle turned: corrected odometry is good but not exact (slip, sinkage,
/// skid-steer efficiency, current drift).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// Along-track position variance per metre travelled: (10 cm)² per m, a ~10 % track-speed
    /// error (uncalibrated tracks run 8–10 % fast; sinkage takes up to 5 %).
    pub along_track_var_m2_per_m: f64,
    /// Cross-track position variance per metre travelled (side slip in turns).
    pub cross_track_var_m2_per_m: f64,
    /// Position variance per second regardless of motion: (5 cm)²/s, the ocean-current drift of
    /// a vehicle on the bed (the truth model (src/sim/mod.rs): 0.05 m/s), which odometry cannot see.
    pub position_var_m2_per_s: f64,
    /// Heading variance per second (gyro-free heading from tracks drifts even when straight).
    pub heading_var_rad2_per_s: f64,
    /// Heading variance per radian turned: the skid-steering efficiency χ ∈ [1.2, 1.6] makes the
    /// odometric yaw rate uncertain by tens of percent; (0.2 rad)² per rad.
    pub heading_var_rad2_per_rad: f64,
    /// Initial 1-σ of east and north.
    pub initial_sigma_position_m: f64,
    /// Initial 1-σ of the heading.
    pub initial_sigma_heading_rad: f64,
    /// Sage–Husa forgetting factor b (Eq. 19); the paper's range is 0.95..=0.99.
    pub forgetting_factor: f64,
    /// Weight of the stated R in samples when the AKF starts (0 = Eq. 19 from k = 1, where the
    /// first residual replaces the stated R outright).
    pub adaptation_prior_samples: u32,
    pub heading: HeadingChannelConfig,
    pub ins_position: PositionChannelConfig,
    pub usbl: PositionChannelConfig,
    /// How far back a delayed fix may reach (USBL fixes arrive 3–7 s late).
    pub history_s: f64,
    /// Fixed number of stored events (odometry steps and measurements); the effective history is
    /// the shorter of `history_s` and what fits (50 Hz odometry + 50 Hz heading ≈ 100 events/s).
    pub history_capacity: usize,
    /// Disturbance states (current, per-track slip), used by the `-d` controllers only.
    pub disturbance: DisturbanceConfig,
}

/// The disturbance states of the offset-free filter: each a first-order Gauss–Markov process
/// (correlation time τ, stationary σ), see `motion.rs`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DisturbanceConfig {
    /// Correlation time of the current estimate: long against a lane (the bed current changes
    /// over tens of minutes), short enough to follow a change within a few lanes.
    pub current_tau_s: f64,
    /// Stationary 1-σ of each current component: the prior on how strong it may be (the truth model (src/sim/mod.rs):
    /// ~0.05 m/s at the bed). Larger makes the estimate noisier without tracking better.
    pub current_sigma_mps: f64,
    pub slip_tau_s: f64,
    /// Stationary 1-σ of each track's residual slip fraction after the calibration: a few
    /// percent (worn sprockets, sinkage up to 5 %); the calibration has taken the rest.
    pub slip_sigma: f64,
    pub yaw_efficiency_tau_s: f64,
    /// Stationary 1-σ of the skid-steering efficiency e_φ (yaw rate = (1 + e_φ)·track-speed
    /// difference / B); soft sediment has χ = 1.2–1.6, i.e. e_φ ≈ −0.17..−0.38.
    pub yaw_efficiency_sigma: f64,
    /// Replaces `position_var_m2_per_s` when the current is estimated: what the drift model
    /// leaves unexplained (the current's fast fluctuation, side slip).
    pub residual_position_var_m2_per_s: f64,
}

impl Default for DisturbanceConfig {
    fn default() -> Self {
        Self {
            current_tau_s: 1800.0,
            current_sigma_mps: 0.05,
            slip_tau_s: 600.0,
            slip_sigma: 0.03,
            yaw_efficiency_tau_s: 1800.0,
            yaw_efficiency_sigma: 0.3,
            residual_position_var_m2_per_s: 2.5e-4,
        }
    }
}

impl DisturbanceConfig {
    pub fn validate(&self) -> Result<(), EstimateError> {
        check(
            "disturbance.current_tau_s",
            self.current_tau_s,
            1.0,
            1e6,
            "1..=1e6 s",
        )?;
        check(
            "disturbance.current_sigma_mps",
            self.current_sigma_mps,
            1e-4,
            2.0,
            "1e-4..=2 m/s",
        )?;
        check(
            "disturbance.slip_tau_s",
            self.slip_tau_s,
            1.0,
            1e6,
            "1..=1e6 s",
        )?;
        check(
            "disturbance.slip_sigma",
            self.slip_sigma,
            1e-4,
            0.5,
            "1e-4..=0.5",
        )?;
        check(
            "disturbance.yaw_efficiency_tau_s",
            self.yaw_efficiency_tau_s,
            1.0,
            1e6,
            "1..=1e6 s",
        )?;
        check(
            "disturbance.yaw_efficiency_sigma",
            self.yaw_efficiency_sigma,
            1e-4,
            0.6,
            "1e-4..=0.6",
        )?;
        check(
            "disturbance.residual_position_var_m2_per_s",
            self.residual_position_var_m2_per_s,
            0.0,
            1.0,
            "0.0..=1.0 m²/s",
        )
    }
}

/// Noise bounds and gate of the INS heading channel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadingChannelConfig {
    pub sigma_floor_rad: f64,
    /// Upper bound of the adapted sigma (AKF).
    pub sigma_ceiling_rad: f64,
    /// χ²(1 dof) gate on the NIS; 10.83 is the 99.9 % quantile.
    pub gate_nis: f64,
    /// Accept the next sample after this many consecutive rejections (0 = never).
    pub reacquire_after_rejections: u32,
}

/// Noise bounds and gate of a 2-D position channel (INS position or USBL). All fields are
/// required when the table is given (the two channels have different defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PositionChannelConfig {
    pub sigma_floor_m: f64,
    /// Upper bound of the adapted sigma (AKF).
    pub sigma_ceiling_m: f64,
    /// χ²(2 dof) gate on the NIS; 13.82 is the 99.9 % quantile.
    pub gate_nis: f64,
    /// Accept the next fix after this many consecutive rejections (0 = never).
    pub reacquire_after_rejections: u32,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            along_track_var_m2_per_m: 0.01,
            cross_track_var_m2_per_m: 0.01,
            position_var_m2_per_s: 0.0025,
            heading_var_rad2_per_s: 1e-6,
            heading_var_rad2_per_rad: 0.04,
            initial_sigma_position_m: 1.0,
            initial_sigma_heading_rad: 0.05,
            forgetting_factor: 0.97,
            adaptation_prior_samples: 10,
            heading: HeadingChannelConfig {
                sigma_floor_rad: 1e-4,
                sigma_ceiling_rad: 0.2,
                gate_nis: 10.83,
                // 1 s of 50 Hz heading.
                reacquire_after_rejections: 50,
            },
            ins_position: PositionChannelConfig {
                sigma_floor_m: 0.01,
                sigma_ceiling_m: 10.0,
                gate_nis: 13.82,
                // 10 s of 1 Hz fixes.
                reacquire_after_rejections: 10,
            },
            usbl: PositionChannelConfig {
                sigma_floor_m: 0.1,
                sigma_ceiling_m: 100.0,
                gate_nis: 13.82,
                // ~30 s of fixes every ~6 s: a genuine 10 m outlier rarely comes five in a row.
                reacquire_after_rejections: 5,
            },
            history_s: 15.0,
            history_capacity: 2048,
            disturbance: DisturbanceConfig::default(),
        }
    }
}

fn check(
    field: &'static str,
    value: f64,
    lo: f64,
    hi: f64,
    allowed: &'static str,
) -> Result<(), EstimateError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(EstimateError::OutOfRange {
            field,
            value,
            allowed,
        })
    }
}

impl EstimatorConfig {
    /// Checks every field; the error names the field, its value and the allowed range.
    pub fn validate(&self) -> Result<(), EstimateError> {
        check(
            "along_track_var_m2_per_m",
            self.along_track_var_m2_per_m,
            0.0,
            1.0,
            "0.0..=1.0 m²/m",
        )?;
        check(
            "cross_track_var_m2_per_m",
            self.cross_track_var_m2_per_m,
            0.0,
            1.0,
            "0.0..=1.0 m²/m",
        )?;
        check(
            "position_var_m2_per_s",
            self.position_var_m2_per_s,
            0.0,
            1.0,
            "0.0..=1.0 m²/s",
        )?;
        check(
            "heading_var_rad2_per_s",
            self.heading_var_rad2_per_s,
            0.0,
            1.0,
            "0.0..=1.0 rad²/s",
        )?;
        check(
            "heading_var_rad2_per_rad",
            self.heading_var_rad2_per_rad,
            0.0,
            1.0,
            "0.0..=1.0 rad²/rad",
        )?;
        check(
            "initial_sigma_position_m",
            self.initial_sigma_position_m,
            1e-3,
            1e4,
            "1e-3..=1e4 m",
        )?;
        check(
            "initial_sigma_heading_rad",
            self.initial_sigma_heading_rad,
            1e-4,
            4.0,
            "1e-4..=4.0 rad",
        )?;
        check(
            "forgetting_factor",
            self.forgetting_factor,
            0.95,
            0.99,
            "0.95..=0.99",
        )?;
        check(
            "adaptation_prior_samples",
            f64::from(self.adaptation_prior_samples),
            0.0,
            1000.0,
            "0..=1000",
        )?;
        let h = &self.heading;
        check(
            "heading.sigma_floor_rad",
            h.sigma_floor_rad,
            1e-7,
            1.0,
            "1e-7..=1.0 rad",
        )?;
        if !(h.sigma_ceiling_rad.is_finite()
            && h.sigma_ceiling_rad >= h.sigma_floor_rad
            && h.sigma_ceiling_rad <= 4.0)
        {
            return Err(EstimateError::OutOfRange {
                field: "heading.sigma_ceiling_rad",
                value: h.sigma_ceiling_rad,
                allowed: "heading.sigma_floor_rad..=4.0 rad",
            });
        }
        check("heading.gate_nis", h.gate_nis, 1.0, 1e4, "1.0..=1e4")?;
        check(
            "heading.reacquire_after_rejections",
            f64::from(h.reacquire_after_rejections),
            0.0,
            1e6,
            "0..=1000000",
        )?;
        validate_position(&self.ins_position, PositionFields::INS)?;
        validate_position(&self.usbl, PositionFields::USBL)?;
        check("history_s", self.history_s, 0.0, 600.0, "0.0..=600.0 s")?;
        if !(16..=1_000_000).contains(&self.history_capacity) {
            return Err(EstimateError::OutOfRange {
                field: "history_capacity",
                value: self.history_capacity as f64,
                allowed: "16..=1000000",
            });
        }
        self.disturbance.validate()
    }

    pub(crate) fn heading_params(&self) -> ChannelParams {
        ChannelParams {
            sigma_floor: self.heading.sigma_floor_rad,
            sigma_ceiling: self.heading.sigma_ceiling_rad,
            gate_nis: self.heading.gate_nis,
            reacquire_after_rejections: self.heading.reacquire_after_rejections,
            forgetting_factor: self.forgetting_factor,
            prior_samples: self.adaptation_prior_samples,
        }
    }

    pub(crate) fn position_params(&self, c: &PositionChannelConfig) -> ChannelParams {
        ChannelParams {
            sigma_floor: c.sigma_floor_m,
            sigma_ceiling: c.sigma_ceiling_m,
            gate_nis: c.gate_nis,
            reacquire_after_rejections: c.reacquire_after_rejections,
            forgetting_factor: self.forgetting_factor,
            prior_samples: self.adaptation_prior_samples,
        }
    }
}

/// Field names of one position channel, so errors say which table is wrong.
struct PositionFields {
    floor: &'static str,
    ceiling: &'static str,
    ceiling_allowed: &'static str,
    gate: &'static str,
    reacquire: &'static str,
}

impl PositionFields {
    const INS: Self = Self {
        floor: "ins_position.sigma_floor_m",
        ceiling: "ins_position.sigma_ceiling_m",
        ceiling_allowed: "ins_position.sigma_floor_m..=1e4 m",
        gate: "ins_position.gate_nis",
        reacquire: "ins_position.reacquire_after_rejections",
    };
    const USBL: Self = Self {
        floor: "usbl.sigma_floor_m",
        ceiling: "usbl.sigma_ceiling_m",
        ceiling_allowed: "usbl.sigma_floor_m..=1e4 m",
        gate: "usbl.gate_nis",
        reacquire: "usbl.reacquire_after_rejections",
    };
}

fn validate_position(c: &PositionChannelConfig, f: PositionFields) -> Result<(), EstimateError> {
    check(f.floor, c.sigma_floor_m, 1e-6, 1e3, "1e-6..=1e3 m")?;
    if !(c.sigma_ceiling_m.is_finite()
        && c.sigma_ceiling_m >= c.sigma_floor_m
        && c.sigma_ceiling_m <= 1e4)
    {
        return Err(EstimateError::OutOfRange {
            field: f.ceiling,
            value: c.sigma_ceiling_m,
            allowed: f.ceiling_allowed,
        });
    }
    check(f.gate, c.gate_nis, 1.0, 1e4, "1.0..=1e4")?;
    check(
        f.reacquire,
        f64::from(c.reacquire_after_rejections),
        0.0,
        1e6,
        "0..=1000000",
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_round_trips_through_toml() {
        let c = EstimatorConfig::default();
        assert_eq!(c.validate(), Ok(()));
        let text = toml::to_string(&c).unwrap();
        let back: EstimatorConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, c);
        // Missing fields take the defaults.
        let partial: EstimatorConfig = toml::from_str("forgetting_factor = 0.95").unwrap();
        assert_eq!(partial.forgetting_factor, 0.95);
        assert_eq!(partial.usbl, c.usbl);
    }

    #[test]
    fn unknown_and_partial_channel_tables_are_rejected() {
        assert!(toml::from_str::<EstimatorConfig>("forgeting_factor = 0.97").is_err());
        // A position table must be complete: the two channels have different defaults.
        assert!(toml::from_str::<EstimatorConfig>("[usbl]\ngate_nis = 12.0").is_err());
    }

    #[test]
    fn validation_names_field_value_and_range() {
        let c = EstimatorConfig {
            forgetting_factor: 1.2,
            ..Default::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert_eq!(
            e,
            "estimator.forgetting_factor = 1.2 is out of range; allowed 0.95..=0.99"
        );
        let mut c = EstimatorConfig::default();
        c.usbl.sigma_ceiling_m = 0.01;
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("usbl.sigma_ceiling_m = 0.01") && e.contains("usbl.sigma_floor_m..="),
            "{e}"
        );
        let c = EstimatorConfig {
            heading_var_rad2_per_rad: f64::NAN,
            ..Default::default()
        };
        assert!(matches!(
            c.validate(),
            Err(EstimateError::OutOfRange {
                field: "heading_var_rad2_per_rad",
                ..
            })
        ));
        let c = EstimatorConfig {
            history_capacity: 3,
            ..Default::default()
        };
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("history_capacity = 3")
        );
    }
}
