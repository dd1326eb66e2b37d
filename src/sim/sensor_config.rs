//! Sensor configuration: the `paper` and `abyssal` profiles and their per-field overrides.
//!
//! In a config file a `[sensors]` table names a profile and overrides single fields, e.g.
//! `profile = "abyssal"` and `[sensors.usbl] outlier_probability = 0.05`; every field not given
//! keeps the profile's value. Unknown fields are rejected.

use super::{SimError, check};
use serde::de::{Deserializer, Error as _};
use serde::{Deserialize, Serialize};

/// Which set of sensor characteristics to start from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SensorProfileKind {
    /// As the paper's co-simulation (and the Python peers): clean 1 Hz position fixes,
    /// σ 0.1 m, no latency or drift, heading σ 0.01 rad, no USBL.
    #[default]
    Paper,
    /// A realistic abyssal vehicle: INS position drifting with distance, USBL fixes that are
    /// late, metre-level noisy and sometimes wrong.
    Abyssal,
}

/// Track encoders (one per drive wheel).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderConfig {
    pub enabled: bool,
    pub rate_hz: f64,
    /// Counts per wheel revolution; the speed is the tick difference over the sample interval.
    pub ticks_per_rev: u32,
    /// White noise added to the reported speed on top of the quantisation.
    pub speed_sigma_rad_s: f64,
}

/// INS attitude: heading and yaw rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttitudeConfig {
    pub enabled: bool,
    pub rate_hz: f64,
    pub heading_sigma_rad: f64,
    /// Constant heading error (misalignment), reported σ does not include it.
    pub heading_bias_rad: f64,
    pub yaw_rate_sigma_rad_s: f64,
}

/// INS position: white noise plus a bias that grows with distance travelled and slowly rotates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InsPositionConfig {
    pub enabled: bool,
    pub rate_hz: f64,
    pub sigma_m: f64,
    /// Bias magnitude as a fraction of the distance travelled (0.002 = 0.2 %).
    pub drift_fraction: f64,
    /// Time for the bias direction to turn once (direction of turn and start angle are seeded).
    pub drift_rotation_period_s: f64,
}

/// USBL acoustic fixes from the support ship.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UsblConfig {
    pub enabled: bool,
    /// Mean time between fixes (one acoustic round trip at 4.5 km is already ≈ 6 s).
    pub interval_s: f64,
    /// Each interval is interval_s ± a uniform draw up to this.
    pub interval_jitter_s: f64,
    /// Arrival delay after the fix's valid time, uniform in [min, max].
    pub latency_min_s: f64,
    pub latency_max_s: f64,
    /// Water depth below the transducer; with the horizontal offset it gives the slant range.
    pub depth_m: f64,
    /// Horizontal position of the ship's transducer in the local frame.
    pub transducer_east_m: f64,
    pub transducer_north_m: f64,
    /// σ per horizontal axis as a fraction of the slant range (0.0015 → 6.75 m at 4500 m).
    pub range_sigma_fraction: f64,
    /// Probability that a fix is an outlier (multipath): a jump in a uniform direction.
    pub outlier_probability: f64,
    pub outlier_min_m: f64,
    pub outlier_max_m: f64,
}

/// All simulated sensors.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SensorConfig {
    /// The profile the values were built from (informational once loaded).
    pub profile: SensorProfileKind,
    pub encoder: EncoderConfig,
    pub attitude: AttitudeConfig,
    pub ins_position: InsPositionConfig,
    pub usbl: UsblConfig,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self::profile(SensorProfileKind::Paper)
    }
}

impl SensorConfig {
    /// The values of a profile (see [`SensorProfileKind`]).
    pub fn profile(kind: SensorProfileKind) -> Self {
        let usbl = UsblConfig {
            enabled: true,
            interval_s: 6.0,
            interval_jitter_s: 0.5,
            latency_min_s: 3.0,
            latency_max_s: 7.0,
            depth_m: 4500.0,
            transducer_east_m: 0.0,
            transducer_north_m: 0.0,
            range_sigma_fraction: 0.0015,
            outlier_probability: 0.02,
            outlier_min_m: 10.0,
            outlier_max_m: 30.0,
        };
        match kind {
            SensorProfileKind::Paper => Self {
                profile: kind,
                // Quantisation only: the paper's plant reports wheel speeds exactly.
                encoder: EncoderConfig {
                    enabled: true,
                    rate_hz: 50.0,
                    ticks_per_rev: 4096,
                    speed_sigma_rad_s: 0.0,
                },
                // 0.01 rad as the peers, so results compare side by side.
                attitude: AttitudeConfig {
                    enabled: true,
                    rate_hz: 50.0,
                    heading_sigma_rad: 0.01,
                    heading_bias_rad: 0.0,
                    yaw_rate_sigma_rad_s: 0.001,
                },
                ins_position: InsPositionConfig {
                    enabled: true,
                    rate_hz: 1.0,
                    sigma_m: 0.1,
                    drift_fraction: 0.0,
                    drift_rotation_period_s: 3600.0,
                },
                usbl: UsblConfig {
                    enabled: false,
                    ..usbl
                },
            },
            SensorProfileKind::Abyssal => Self {
                profile: kind,
                encoder: EncoderConfig {
                    enabled: true,
                    rate_hz: 50.0,
                    ticks_per_rev: 4096,
                    speed_sigma_rad_s: 0.01,
                },
                // Fibre-optic INS: 0.05° heading, gyro noise well below 0.01°/s.
                attitude: AttitudeConfig {
                    enabled: true,
                    rate_hz: 50.0,
                    heading_sigma_rad: 0.05f64.to_radians(),
                    heading_bias_rad: 0.0,
                    yaw_rate_sigma_rad_s: 1e-4,
                },
                ins_position: InsPositionConfig {
                    enabled: true,
                    rate_hz: 1.0,
                    sigma_m: 0.1,
                    drift_fraction: 0.002,
                    drift_rotation_period_s: 3600.0,
                },
                usbl,
            },
        }
    }

    /// Checks every field (also of disabled sensors).
    pub fn validate(&self) -> Result<(), SimError> {
        let e = &self.encoder;
        check(
            "sensors.encoder.rate_hz",
            e.rate_hz,
            0.1,
            1000.0,
            "0.1..=1000 Hz",
        )?;
        check(
            "sensors.encoder.ticks_per_rev",
            e.ticks_per_rev as f64,
            1.0,
            16_777_216.0,
            "1..=2^24",
        )?;
        check(
            "sensors.encoder.speed_sigma_rad_s",
            e.speed_sigma_rad_s,
            0.0,
            10.0,
            "0..=10 rad/s",
        )?;
        let a = &self.attitude;
        check(
            "sensors.attitude.rate_hz",
            a.rate_hz,
            0.1,
            1000.0,
            "0.1..=1000 Hz",
        )?;
        check(
            "sensors.attitude.heading_sigma_rad",
            a.heading_sigma_rad,
            0.0,
            1.0,
            "0..=1 rad",
        )?;
        check(
            "sensors.attitude.heading_bias_rad",
            a.heading_bias_rad,
            -1.0,
            1.0,
            "-1..=1 rad",
        )?;
        check(
            "sensors.attitude.yaw_rate_sigma_rad_s",
            a.yaw_rate_sigma_rad_s,
            0.0,
            1.0,
            "0..=1 rad/s",
        )?;
        let p = &self.ins_position;
        check(
            "sensors.ins_position.rate_hz",
            p.rate_hz,
            0.01,
            1000.0,
            "0.01..=1000 Hz",
        )?;
        check(
            "sensors.ins_position.sigma_m",
            p.sigma_m,
            0.0,
            100.0,
            "0..=100 m",
        )?;
        check(
            "sensors.ins_position.drift_fraction",
            p.drift_fraction,
            0.0,
            0.1,
            "0..=0.1",
        )?;
        check(
            "sensors.ins_position.drift_rotation_period_s",
            p.drift_rotation_period_s,
            10.0,
            1e9,
            "10..=1e9 s",
        )?;
        let u = &self.usbl;
        check(
            "sensors.usbl.interval_s",
            u.interval_s,
            0.5,
            600.0,
            "0.5..=600 s",
        )?;
        check(
            "sensors.usbl.interval_jitter_s",
            u.interval_jitter_s,
            0.0,
            0.5 * u.interval_s,
            "0..=interval_s/2",
        )?;
        check(
            "sensors.usbl.latency_min_s",
            u.latency_min_s,
            0.0,
            60.0,
            "0..=60 s",
        )?;
        check(
            "sensors.usbl.latency_max_s",
            u.latency_max_s,
            u.latency_min_s,
            60.0,
            "latency_min_s..=60 s",
        )?;
        check(
            "sensors.usbl.depth_m",
            u.depth_m,
            0.0,
            11_000.0,
            "0..=11000 m",
        )?;
        check(
            "sensors.usbl.transducer_east_m",
            u.transducer_east_m,
            -1e7,
            1e7,
            "-1e7..=1e7 m",
        )?;
        check(
            "sensors.usbl.transducer_north_m",
            u.transducer_north_m,
            -1e7,
            1e7,
            "-1e7..=1e7 m",
        )?;
        check(
            "sensors.usbl.range_sigma_fraction",
            u.range_sigma_fraction,
            0.0,
            0.05,
            "0..=0.05",
        )?;
        check(
            "sensors.usbl.outlier_probability",
            u.outlier_probability,
            0.0,
            1.0,
            "0..=1",
        )?;
        check(
            "sensors.usbl.outlier_min_m",
            u.outlier_min_m,
            0.0,
            1000.0,
            "0..=1000 m",
        )?;
        check(
            "sensors.usbl.outlier_max_m",
            u.outlier_max_m,
            u.outlier_min_m,
            1000.0,
            "outlier_min_m..=1000 m",
        )?;
        Ok(())
    }
}

/// Exactly the fields of [`SensorConfig`], all required: used after the overrides have been
/// merged into the profile, so a missing field cannot happen and an unknown one is an error.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Complete {
    profile: SensorProfileKind,
    encoder: EncoderConfig,
    attitude: AttitudeConfig,
    ins_position: InsPositionConfig,
    usbl: UsblConfig,
}

/// Recursively writes `over` into `base`; tables merge, anything else replaces.
fn merge(base: &mut serde_json::Value, over: serde_json::Value) {
    match (base, over) {
        (serde_json::Value::Object(b), serde_json::Value::Object(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

impl<'de> Deserialize<'de> for SensorConfig {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let mut over = serde_json::Value::deserialize(d)?;
        let table = over
            .as_object_mut()
            .ok_or_else(|| D::Error::custom("sensors: expected a table"))?;
        let kind = match table.remove("profile") {
            Some(p) => SensorProfileKind::deserialize(p).map_err(D::Error::custom)?,
            None => SensorProfileKind::default(),
        };
        let mut merged =
            serde_json::to_value(SensorConfig::profile(kind)).map_err(D::Error::custom)?;
        merge(&mut merged, over);
        let c =
            Complete::deserialize(merged).map_err(|e| D::Error::custom(format!("sensors: {e}")))?;
        Ok(Self {
            profile: c.profile,
            encoder: c.encoder,
            attitude: c.attitude,
            ins_position: c.ins_position,
            usbl: c.usbl,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profiles_validate_and_differ_as_documented() {
        let p = SensorConfig::profile(SensorProfileKind::Paper);
        let a = SensorConfig::profile(SensorProfileKind::Abyssal);
        assert!(p.validate().is_ok() && a.validate().is_ok());
        assert_eq!(SensorConfig::default(), p);
        assert!(!p.usbl.enabled && a.usbl.enabled);
        assert_eq!(p.ins_position.drift_fraction, 0.0);
        assert_eq!(a.ins_position.drift_fraction, 0.002);
        assert_eq!(p.attitude.heading_sigma_rad, 0.01);
        assert!((a.attitude.heading_sigma_rad - 8.726_646e-4).abs() < 1e-9);
        let sigma_usbl = a.usbl.range_sigma_fraction * a.usbl.depth_m;
        assert!((5.0..=9.0).contains(&sigma_usbl), "{sigma_usbl}");
    }

    #[test]
    fn toml_profile_with_per_field_overrides() {
        let c: SensorConfig = toml::from_str(
            "profile = \"abyssal\"\n[usbl]\noutlier_probability = 0.05\ndepth_m = 3000\n",
        )
        .unwrap();
        let mut want = SensorConfig::profile(SensorProfileKind::Abyssal);
        want.usbl.outlier_probability = 0.05;
        want.usbl.depth_m = 3000.0;
        assert_eq!(c, want);
        // No profile named: paper.
        let c: SensorConfig = toml::from_str("[attitude]\nheading_sigma_rad = 0.02\n").unwrap();
        assert_eq!(c.profile, SensorProfileKind::Paper);
        assert_eq!(c.attitude.heading_sigma_rad, 0.02);
        assert_eq!(c.encoder, SensorConfig::default().encoder);
        // Round trip through serialisation.
        let s = toml::to_string(&want).unwrap();
        assert_eq!(toml::from_str::<SensorConfig>(&s).unwrap(), want);
    }

    #[test]
    fn toml_rejects_unknown_fields_and_profiles() {
        let e = toml::from_str::<SensorConfig>("[usbl]\noutlier_prob = 0.05\n").unwrap_err();
        assert!(e.to_string().contains("outlier_prob"), "{e}");
        let e = toml::from_str::<SensorConfig>("gps = 1\n").unwrap_err();
        assert!(e.to_string().contains("gps"), "{e}");
        assert!(toml::from_str::<SensorConfig>("profile = \"lab\"\n").is_err());
        assert!(toml::from_str::<SensorConfig>("[usbl]\ndepth_m = \"deep\"\n").is_err());
    }

    #[test]
    fn validation_names_field_value_and_range() {
        let mut c = SensorConfig::profile(SensorProfileKind::Abyssal);
        c.usbl.latency_max_s = 2.0;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("sensors.usbl.latency_max_s = 2"), "{e}");
        assert!(e.contains("latency_min_s..=60 s"), "{e}");
        let mut c = SensorConfig::default();
        c.encoder.ticks_per_rev = 0;
        assert!(c.validate().is_err());
        let mut c = SensorConfig::default();
        c.ins_position.sigma_m = f64::INFINITY;
        assert!(c.validate().is_err());
    }
}
