//! Chassis-test generator: the truth model on a laboratory stand, held at a staircase of wheel-speed set points, sampled into log rows.
//!
//! The paper identifies v_real = f(ω) from a chassis test with m = 8 set speeds (Section 3.3).
//! Here the same test runs on the truth plant: the set speed steps through `levels` values over
//! the calibration range, each held for `hold_s`, with the actuator's lag and rate limit making
//! the transients between them. The stand has no seabed, so sinkage, skid and current are off;
//! the speed curve and the per-track factors are the scenario's — exactly what a calibration
//! must recover. Measurement noise (track-speed sensor and encoder) is Gaussian and seeded.
//! The output is rows (pure); the CLI writes them as CSV with [`to_csv`].

use super::plant::Plant;
use super::truth::{SpeedCurve, TruthConfig};
use super::{SimError, Stream, check, stream_rng};
use crate::correction::Calibration;
use crate::inputs::Track;
use crate::model::{Pose, VehicleParams, WheelSpeeds};
use rand_distr::{Distribution, Normal};
use serde::Deserialize;
use std::fmt::Write as _;

/// Plant substep of the chassis test (the closed-loop runner's 100 Hz).
const SUBSTEP_S: f64 = 0.01;

/// The CSV header of a chassis-test log, as `benthic calibrate` reads it.
pub const CSV_HEADER: &str = "time_s,track,wheel_speed_rad_s,track_speed_mps";

/// How the simulated chassis test is run.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChassisTestConfig {
    /// Number of set speeds (the paper: m = 8).
    pub levels: usize,
    /// Lowest and highest set speed. The defaults sit inside the shipped calibration range
    /// [0.1, 0.8] rev/s = [0.628, 5.027] rad/s, where the truth curve is the paper's polynomial.
    pub min_wheel_rad_s: f64,
    pub max_wheel_rad_s: f64,
    /// How long each set speed is held (transient included).
    pub hold_s: f64,
    /// Standstill before the first and after the last set speed.
    pub rest_s: f64,
    /// Logging rate (one row per track per sample).
    pub sample_rate_hz: f64,
    /// σ of the track-speed measurement (a laser or wheel-on-track speedometer on the stand).
    pub track_speed_noise_mps: f64,
    /// σ of the drive-wheel speed measurement (encoder).
    pub wheel_speed_noise_rad_s: f64,
}

impl Default for ChassisTestConfig {
    fn default() -> Self {
        Self {
            levels: 8,
            min_wheel_rad_s: 0.7,
            max_wheel_rad_s: 4.9,
            hold_s: 8.0,
            rest_s: 5.0,
            sample_rate_hz: 10.0,
            track_speed_noise_mps: 0.005,
            wheel_speed_noise_rad_s: 0.005,
        }
    }
}

impl ChassisTestConfig {
    /// Checks every field; the error names field, value and allowed range.
    pub fn validate(&self) -> Result<(), SimError> {
        // The bounds keep a test under 9 h of log (≤ 6.5 M rows at 100 Hz).
        check("chassis.levels", self.levels as f64, 2.0, 50.0, "2..=50")?;
        check(
            "chassis.min_wheel_rad_s",
            self.min_wheel_rad_s,
            1e-3,
            100.0,
            "0.001..=100 rad/s",
        )?;
        check(
            "chassis.max_wheel_rad_s",
            self.max_wheel_rad_s,
            self.min_wheel_rad_s + 1e-3,
            100.0,
            "above chassis.min_wheel_rad_s, up to 100 rad/s",
        )?;
        check("chassis.hold_s", self.hold_s, 0.5, 600.0, "0.5..=600 s")?;
        check("chassis.rest_s", self.rest_s, 0.0, 600.0, "0..=600 s")?;
        check(
            "chassis.sample_rate_hz",
            self.sample_rate_hz,
            0.1,
            100.0,
            "0.1..=100 Hz (the plant substep is 100 Hz)",
        )?;
        check(
            "chassis.track_speed_noise_mps",
            self.track_speed_noise_mps,
            0.0,
            1.0,
            "0..=1 m/s",
        )?;
        check(
            "chassis.wheel_speed_noise_rad_s",
            self.wheel_speed_noise_rad_s,
            0.0,
            1.0,
            "0..=1 rad/s",
        )
    }

    /// The set speeds, evenly spaced from the lowest to the highest.
    pub fn set_speeds_rad_s(&self) -> Vec<f64> {
        let n = self.levels.max(2);
        (0..n)
            .map(|i| {
                self.min_wheel_rad_s
                    + (self.max_wheel_rad_s - self.min_wheel_rad_s) * i as f64 / (n - 1) as f64
            })
            .collect()
    }
}

/// One logged sample of one track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChassisRow {
    pub time_s: f64,
    pub track: Track,
    /// Measured drive-wheel speed.
    pub wheel_speed_rad_s: f64,
    /// Measured track speed.
    pub track_speed_mps: f64,
}

/// The truth curve of one track, v = factor · f_true(ω), as the plant computes it on the stand.
pub fn true_track_speed_mps(
    truth: &TruthConfig,
    vehicle: &VehicleParams,
    track: Track,
    wheel_rad_s: f64,
) -> f64 {
    let curves = truth_curves(truth, vehicle);
    let (curve, factor) = match track {
        Track::Left => (&curves.left, truth.track_factor.left),
        Track::Right => (&curves.right, truth.track_factor.right),
    };
    let factor = if truth.track_factor.enabled {
        factor
    } else {
        1.0
    };
    curve.track_speed_mps(wheel_rad_s) * factor
}

fn truth_curves(truth: &TruthConfig, vehicle: &VehicleParams) -> Calibration {
    match truth.speed_curve {
        SpeedCurve::Paper => Calibration::paper_2024(),
        SpeedCurve::Nominal => Calibration::nominal(vehicle.wheel_radius_m),
    }
}

/// Runs the chassis test on the truth plant and returns the log rows (left then right per sample).
pub fn chassis_test(
    cfg: &ChassisTestConfig,
    vehicle: VehicleParams,
    truth: &TruthConfig,
    seed: u64,
) -> Result<Vec<ChassisRow>, SimError> {
    cfg.validate()?;
    // On the stand: no ground (sinkage, skid) and no water (current).
    let mut stand = truth.clone();
    stand.sinkage.enabled = false;
    stand.skid.enabled = false;
    stand.current.enabled = false;
    let curves = truth_curves(truth, &vehicle);
    let mut plant = Plant::new(
        vehicle,
        &stand,
        Box::new(curves.left),
        Box::new(curves.right),
        Pose::new(0.0, 0.0, 0.0),
        WheelSpeeds::ZERO,
        seed,
    )?;
    let noise = |sigma: f64| {
        Normal::new(0.0, sigma).map_err(|_| SimError::OutOfRange {
            field: "chassis noise",
            value: sigma,
            allowed: "finite and >= 0",
        })
    };
    let v_noise = noise(cfg.track_speed_noise_mps)?;
    let w_noise = noise(cfg.wheel_speed_noise_rad_s)?;
    let mut rng_left = stream_rng(seed, Stream::ChassisLeft);
    let mut rng_right = stream_rng(seed, Stream::ChassisRight);

    // Command schedule: rest, each set speed for hold_s, rest.
    let mut schedule: Vec<(f64, f64)> = Vec::with_capacity(cfg.levels + 2);
    schedule.push((cfg.rest_s, 0.0));
    schedule.extend(cfg.set_speeds_rad_s().into_iter().map(|w| (cfg.hold_s, w)));
    schedule.push((cfg.rest_s, 0.0));

    let steps_per_sample = ((1.0 / cfg.sample_rate_hz) / SUBSTEP_S).round().max(1.0) as usize;
    let total_s: f64 = schedule.iter().map(|(d, _)| d).sum();
    let total_steps = (total_s / SUBSTEP_S).round() as usize;
    let mut rows = Vec::with_capacity(2 * (total_steps / steps_per_sample + 1));
    let mut phase_end_s = 0.0;
    let mut phases = schedule.iter();
    let mut command = 0.0;
    for step in 0..=total_steps {
        if step % steps_per_sample == 0 {
            let st = plant.state();
            let t = step as f64 * SUBSTEP_S;
            let (wl, wr) = (st.wheels.left_rad_s, st.wheels.right_rad_s);
            let (vl, vr) = (st.left_track_mps, st.right_track_mps);
            rows.push(ChassisRow {
                time_s: t,
                track: Track::Left,
                wheel_speed_rad_s: wl + w_noise.sample(&mut rng_left),
                track_speed_mps: vl + v_noise.sample(&mut rng_left),
            });
            rows.push(ChassisRow {
                time_s: t,
                track: Track::Right,
                wheel_speed_rad_s: wr + w_noise.sample(&mut rng_right),
                track_speed_mps: vr + v_noise.sample(&mut rng_right),
            });
        }
        if step == total_steps {
            break;
        }
        // Integer step counts keep phase boundaries exact (no accumulated float time).
        let t_mid = (step as f64 + 0.5) * SUBSTEP_S;
        while t_mid >= phase_end_s {
            match phases.next() {
                Some(&(d, w)) => {
                    phase_end_s += d;
                    command = w;
                }
                None => break,
            }
        }
        plant.step(WheelSpeeds::new(command, command), SUBSTEP_S);
    }
    Ok(rows)
}

/// The rows as a CSV log with [`CSV_HEADER`] (times in ms resolution, speeds to 1 µm/s).
pub fn to_csv(rows: &[ChassisRow]) -> String {
    let mut s = String::with_capacity(40 * (rows.len() + 1));
    s.push_str(CSV_HEADER);
    s.push('\n');
    for r in rows {
        let track = match r.track {
            Track::Left => "left",
            Track::Right => "right",
        };
        let _ = writeln!(
            s,
            "{:.3},{track},{:.6},{:.6}",
            r.time_s, r.wheel_speed_rad_s, r.track_speed_mps
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(cfg: &ChassisTestConfig, truth: &TruthConfig, seed: u64) -> Vec<ChassisRow> {
        match chassis_test(cfg, VehicleParams::default(), truth, seed) {
            Ok(r) => r,
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn schedule_length_rate_and_holds() {
        let cfg = ChassisTestConfig::default();
        let r = rows(&cfg, &TruthConfig::default(), 1);
        // 5 + 8·8 + 5 = 74 s at 10 Hz: 741 samples, two rows each.
        assert_eq!(r.len(), 2 * 741);
        assert_eq!(r[0].track, Track::Left);
        assert_eq!(r[1].track, Track::Right);
        assert!((r[r.len() - 1].time_s - 74.0).abs() < 1e-9);
        // At rest the wheel is still (noise only).
        assert!(r[2].wheel_speed_rad_s.abs() < 0.05);
        let speeds = cfg.set_speeds_rad_s();
        assert_eq!(speeds.len(), 8);
        assert!((speeds[0] - 0.7).abs() < 1e-12 && (speeds[7] - 4.9).abs() < 1e-12);
        assert!((speeds[1] - 1.3).abs() < 1e-12);
    }

    #[test]
    fn steady_samples_follow_the_truth_curve_times_factor() {
        let cfg = ChassisTestConfig {
            track_speed_noise_mps: 0.0,
            wheel_speed_noise_rad_s: 0.0,
            ..ChassisTestConfig::default()
        };
        let truth = TruthConfig::default();
        let r = rows(&cfg, &truth, 1);
        // End of the 4th hold (t = 5 + 4·8 − 0.5 s): settled at the 4th set speed.
        let t = 5.0 + 4.0 * 8.0 - 0.5;
        let w_set = cfg.set_speeds_rad_s()[3];
        for track in [Track::Left, Track::Right] {
            let Some(row) = r
                .iter()
                .find(|x| x.track == track && (x.time_s - t).abs() < 1e-9)
            else {
                panic!("no sample at {t}");
            };
            assert!((row.wheel_speed_rad_s - w_set).abs() < 1e-9, "{row:?}");
            let v = true_track_speed_mps(&truth, &VehicleParams::default(), track, w_set);
            assert!((row.track_speed_mps - v).abs() < 1e-9, "{row:?} vs {v}");
        }
        // The factors differ: left 0.98, right 1.01 of the paper's curve.
        let vp = Calibration::paper_2024().left.track_speed_mps(w_set);
        let vl = true_track_speed_mps(&truth, &VehicleParams::default(), Track::Left, w_set);
        assert!((vl / vp - 0.98).abs() < 1e-12);
        // Transient: a 0.6 rad/s step equals a_max·τ, so it is a pure lag: 0.1 s after the
        // step ω = 1.3 − 0.6·e^(−0.1/0.3).
        let step_t = 5.0 + 8.0 + 0.1;
        let Some(row) = r
            .iter()
            .find(|x| x.track == Track::Left && (x.time_s - step_t).abs() < 1e-9)
        else {
            panic!("no sample at {step_t}");
        };
        let want = 1.3 - 0.6 * (-1.0f64 / 3.0).exp();
        assert!(
            (row.wheel_speed_rad_s - want).abs() < 1e-9,
            "{row:?} vs {want}"
        );
    }

    #[test]
    fn seeded_noise_is_reproducible_and_has_the_configured_sigma() {
        let cfg = ChassisTestConfig::default();
        let truth = TruthConfig::default();
        let a = rows(&cfg, &truth, 5);
        assert_eq!(a, rows(&cfg, &truth, 5));
        assert_ne!(a, rows(&cfg, &truth, 6));
        // The noise is the difference to a noise-free run of the same plant.
        let mut clean_cfg = cfg.clone();
        clean_cfg.track_speed_noise_mps = 0.0;
        clean_cfg.wheel_speed_noise_rad_s = 0.0;
        let clean = rows(&clean_cfg, &truth, 5);
        let d: Vec<f64> = a
            .iter()
            .zip(&clean)
            .map(|(x, y)| x.track_speed_mps - y.track_speed_mps)
            .collect();
        let sd = (d.iter().map(|e| e * e).sum::<f64>() / d.len() as f64).sqrt();
        // 1482 draws: the sample σ has a relative sd of 1/√(2·1482) ≈ 1.8 %; ±8 % is > 4 sd.
        assert!((sd / 0.005 - 1.0).abs() < 0.08, "{sd}");
    }

    #[test]
    fn csv_has_the_calibrate_header() {
        let r = [ChassisRow {
            time_s: 0.1,
            track: Track::Right,
            wheel_speed_rad_s: 1.5,
            track_speed_mps: 0.25,
        }];
        assert_eq!(
            to_csv(&r),
            format!("{CSV_HEADER}\n0.100,right,1.500000,0.250000\n")
        );
    }

    #[test]
    fn bad_config_names_the_field() {
        let mut cfg = ChassisTestConfig {
            max_wheel_rad_s: 0.5,
            ..ChassisTestConfig::default()
        };
        let e = chassis_test(&cfg, VehicleParams::default(), &TruthConfig::default(), 0);
        let msg = e.err().map(|e| e.to_string()).unwrap_or_default();
        assert!(msg.contains("chassis.max_wheel_rad_s = 0.5"), "{msg}");
        cfg = ChassisTestConfig::default();
        cfg.track_speed_noise_mps = f64::NAN;
        assert!(cfg.validate().is_err());
    }
}
