//! Configuration of the truth plant: one section per effect that separates it from the nominal model.
//!
//! The defaults switch every effect on (the point of the simulator is to differ from the
//! controller's model); [`TruthConfig::all_off`] gives the nominal plant for tests and ablations.

use super::{SimError, check};
use serde::{Deserialize, Serialize};

/// All effects of the truth plant.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TruthConfig {
    /// Base wheel-speed → track-speed curve of the real tracks, before the per-track factor.
    pub speed_curve: SpeedCurve,
    pub actuator: ActuatorConfig,
    pub track_factor: TrackFactorConfig,
    pub sinkage: SinkageConfig,
    pub skid: SkidConfig,
    pub current: CurrentConfig,
}

/// The real tracks' speed curve v = f_true(ω).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SpeedCurve {
    /// The paper's chassis-test polynomial (the truth model (src/sim/mod.rs)): tracks run 8–10 % faster than r·ω.
    #[default]
    Paper,
    /// Exactly r·ω, as the controller's nominal model.
    Nominal,
}

/// Drive motor + gearbox: first-order lag toward the command, with rate and range limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActuatorConfig {
    pub enabled: bool,
    /// Time constant of the wheel-speed response (0 = no lag, rate limit only).
    pub tau_s: f64,
    /// Largest wheel angular acceleration. 2 rad/s² takes the 11 t vehicle from rest to
    /// 1.5 m/s in about 2.5 s (≈ 0.6 m/s²), plausible for hydraulic track drives.
    pub rate_limit_rad_s2: f64,
    /// Lowest and highest achievable wheel speed (±6 rad/s ≈ ±1.8 m/s nominal, above the
    /// 1.5 m/s top speed so the limit only bites on saturated commands).
    pub min_rad_s: f64,
    pub max_rad_s: f64,
}

impl Default for ActuatorConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            tau_s: 0.3,
            rate_limit_rad_s2: 2.0,
            min_rad_s: -6.0,
            max_rad_s: 6.0,
        }
    }
}

/// Per-track multiplier on the calibrated track response, so the shipped calibration is close
/// but not exact (worn sprockets, different track tension).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackFactorConfig {
    pub enabled: bool,
    pub left: f64,
    pub right: f64,
}

impl Default for TrackFactorConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            left: 0.98,
            right: 1.01,
        }
    }
}

/// Sinkage / subsidence: the effective drive radius shrinks by a spatially patchy fraction,
/// smooth value noise over a square grid of `patch_length_m`, sampled under each track.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SinkageConfig {
    pub enabled: bool,
    /// Speed loss on the firmest patches.
    pub min_fraction: f64,
    /// Speed loss on the softest patches.
    pub max_fraction: f64,
    /// Grid spacing of the noise lattice: the typical size of a soft or firm patch.
    pub patch_length_m: f64,
}

impl Default for SinkageConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            min_fraction: 0.0,
            max_fraction: 0.05,
            patch_length_m: 20.0,
        }
    }
}

/// Skid steering (instantaneous-centre-of-rotation model, Martínez et al. 2005).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SkidConfig {
    pub enabled: bool,
    /// χ: yaw rate = (v_r − v_l)/(χ·B). Martínez et al. report 1.2–1.6 on soft ground; the
    /// validator allows 1.0 (no skid) to 2.0 for ablations.
    pub steering_efficiency: f64,
    /// k in the body-frame side-slip velocity v_y = −k·v·φ̇ (outward in a turn, as the
    /// centrifugal load pushes the vehicle). k·v is the distance the ICR sits ahead of the
    /// body centre: 0.5 s puts it 0.5 m ahead at 1 m/s.
    pub side_slip_gain_s: f64,
}

impl Default for SkidConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            steering_efficiency: 1.4,
            side_slip_gain_s: 0.5,
        }
    }
}

/// Ocean current near the bed: constant drift plus a first-order Gauss–Markov part.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CurrentConfig {
    pub enabled: bool,
    /// Speed of the constant part.
    pub drift_mps: f64,
    /// Direction the water flows toward, counter-clockwise from east (90 = north, lateral to
    /// east-west lanes).
    pub direction_deg: f64,
    /// Correlation time of the Gauss–Markov part (each of east/north independently).
    pub gauss_markov_tau_s: f64,
    /// Stationary standard deviation of each Gauss–Markov component.
    pub gauss_markov_sigma_mps: f64,
    /// Fraction of the current velocity transmitted to the vehicle pressed on the bed by its
    /// submerged weight: 0 = tracks hold it perfectly, 1 = it moves with the water (worst case,
    /// the lumped disturbance the paper's adaptive KF is meant to absorb). It acts through the
    /// tracks' slip: in full from 0.5 m/s of track speed, in proportion below, none at rest.
    pub coupling: f64,
}

impl Default for CurrentConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            drift_mps: 0.05,
            direction_deg: 90.0,
            gauss_markov_tau_s: 300.0,
            gauss_markov_sigma_mps: 0.02,
            coupling: 1.0,
        }
    }
}

impl TruthConfig {
    /// Every effect switched off: with [`super::NominalTrack`] the plant is the nominal model.
    pub fn all_off() -> Self {
        let mut c = Self {
            speed_curve: SpeedCurve::Nominal,
            ..Self::default()
        };
        c.actuator.enabled = false;
        c.track_factor.enabled = false;
        c.sinkage.enabled = false;
        c.skid.enabled = false;
        c.current.enabled = false;
        c
    }

    /// Checks every field (also of disabled sections, so switching one on cannot surprise).
    pub fn validate(&self) -> Result<(), SimError> {
        let a = &self.actuator;
        check("truth.actuator.tau_s", a.tau_s, 0.0, 10.0, "0..=10 s")?;
        check(
            "truth.actuator.rate_limit_rad_s2",
            a.rate_limit_rad_s2,
            1e-3,
            1000.0,
            "0.001..=1000 rad/s²",
        )?;
        check(
            "truth.actuator.min_rad_s",
            a.min_rad_s,
            -100.0,
            0.0,
            "-100..=0 rad/s",
        )?;
        check(
            "truth.actuator.max_rad_s",
            a.max_rad_s,
            0.0,
            100.0,
            "0..=100 rad/s",
        )?;
        if a.max_rad_s - a.min_rad_s < 1e-6 {
            return Err(SimError::OutOfRange {
                field: "truth.actuator.max_rad_s",
                value: a.max_rad_s,
                allowed: "above truth.actuator.min_rad_s",
            });
        }
        let t = &self.track_factor;
        check("truth.track_factor.left", t.left, 0.5, 1.5, "0.5..=1.5")?;
        check("truth.track_factor.right", t.right, 0.5, 1.5, "0.5..=1.5")?;
        let s = &self.sinkage;
        check(
            "truth.sinkage.min_fraction",
            s.min_fraction,
            0.0,
            0.5,
            "0..=0.5",
        )?;
        check(
            "truth.sinkage.max_fraction",
            s.max_fraction,
            s.min_fraction.clamp(0.0, 0.5),
            0.5,
            "truth.sinkage.min_fraction..=0.5",
        )?;
        check(
            "truth.sinkage.patch_length_m",
            s.patch_length_m,
            0.5,
            1e4,
            "0.5..=10000 m",
        )?;
        let k = &self.skid;
        check(
            "truth.skid.steering_efficiency",
            k.steering_efficiency,
            1.0,
            2.0,
            "1.0..=2.0 (literature 1.2..=1.6)",
        )?;
        check(
            "truth.skid.side_slip_gain_s",
            k.side_slip_gain_s,
            0.0,
            5.0,
            "0..=5 s",
        )?;
        let c = &self.current;
        check(
            "truth.current.drift_mps",
            c.drift_mps,
            0.0,
            2.0,
            "0..=2 m/s",
        )?;
        check(
            "truth.current.direction_deg",
            c.direction_deg,
            -360.0,
            360.0,
            "-360..=360 deg",
        )?;
        check(
            "truth.current.gauss_markov_tau_s",
            c.gauss_markov_tau_s,
            1.0,
            1e6,
            "1..=1e6 s",
        )?;
        check(
            "truth.current.gauss_markov_sigma_mps",
            c.gauss_markov_sigma_mps,
            0.0,
            1.0,
            "0..=1 m/s",
        )?;
        check("truth.current.coupling", c.coupling, 0.0, 1.0, "0..=1")?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_all_off_disables_everything() {
        assert!(TruthConfig::default().validate().is_ok());
        let off = TruthConfig::all_off();
        assert!(off.validate().is_ok());
        assert!(!off.actuator.enabled && !off.track_factor.enabled && !off.sinkage.enabled);
        assert!(!off.skid.enabled && !off.current.enabled);
        assert_eq!(TruthConfig::default().skid.steering_efficiency, 1.4);
        assert_eq!(TruthConfig::default().current.direction_deg, 90.0);
    }

    #[test]
    fn validation_names_field_value_and_range() {
        let mut c = TruthConfig::default();
        c.skid.steering_efficiency = 2.5;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("truth.skid.steering_efficiency = 2.5"), "{e}");
        assert!(e.contains("1.0..=2.0"), "{e}");

        let mut c = TruthConfig::default();
        c.sinkage.min_fraction = 0.04;
        c.sinkage.max_fraction = 0.03;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("truth.sinkage.max_fraction = 0.03"), "{e}");

        let mut c = TruthConfig::default();
        c.actuator.tau_s = f64::NAN;
        assert!(c.validate().is_err());
    }

    #[test]
    fn toml_partial_sections_and_unknown_fields() {
        let c: TruthConfig =
            toml::from_str("[current]\ndrift_mps = 0.1\n[skid]\nenabled = false\n").unwrap();
        assert_eq!(c.current.drift_mps, 0.1);
        assert_eq!(c.current.gauss_markov_tau_s, 300.0);
        assert!(!c.skid.enabled);
        assert!(c.actuator.enabled);
        let e = toml::from_str::<TruthConfig>("[current]\ndrift = 0.1\n").unwrap_err();
        assert!(e.to_string().contains("drift"), "{e}");
    }
}
