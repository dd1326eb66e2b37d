//! Consistency of the real pose filters (KF and AKF, 3 states): NEES of [x, y, φ] and NIS of
//! every channel over seeded Monte-Carlo runs of a drive whose process and measurement noise
//! are the filter's own model, against the χ² 95 % band; mis-scaled process noise leaves it.
//!
//! The truth is simulated independently of the filter's code: fine Euler substeps of the
//! unicycle, then per odometry step the noise the configuration states — along- and
//! cross-track position noise (variance per metre + per second) rotated at the mid-step
//! heading, heading noise per second and per radian turned — and measurements with their
//! stated sigmas: heading at 10 Hz, INS position at 1 Hz, USBL fixes every 5 s that arrive
//! 4 s late (so the replay of delayed fixes is inside the test). NEES is taken every second
//! after that second's updates; NIS is what each accepted update reports.

use super::*;
use crate::model::euler_step_rates;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

const STEP_MS: u64 = 20;
const STEPS: u64 = 6000; // 120 s
const SIGMA_HEADING: f64 = 0.01;
const SIGMA_INS: f64 = 0.3;
const SIGMA_USBL: f64 = 1.0;
const USBL_EVERY_MS: u64 = 5000;
const USBL_DELAY_MS: u64 = 4000;

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// 40 s straight east at 1 m/s, 60 s arc of radius 10 m (6 rad), 20 s straight.
fn route(step: u64) -> BodyRates {
    let s = (step * STEP_MS) as f64 / 1000.0;
    BodyRates {
        speed_mps: 1.0,
        yaw_rate_rad_s: if (40.0..100.0).contains(&s) { 0.1 } else { 0.0 },
    }
}

/// One odometry step of the truth: the exact motion (20 Euler substeps) plus process noise
/// drawn from the variances `q` states.
fn truth_step(p: Pose, r: BodyRates, dt_s: f64, q: &EstimatorConfig, rng: &mut ChaCha8Rng) -> Pose {
    let n = 20;
    let mid = p.heading_rad + 0.5 * r.yaw_rate_rad_s * dt_s;
    let p = (0..n).fold(p, |p, _| euler_step_rates(p, r, dt_s / n as f64));
    let dist = (r.speed_mps * dt_s).abs();
    let turned = (r.yaw_rate_rad_s * dt_s).abs();
    let along = (q.along_track_var_m2_per_m * dist + q.position_var_m2_per_s * dt_s).sqrt();
    let cross = (q.cross_track_var_m2_per_m * dist + q.position_var_m2_per_s * dt_s).sqrt();
    let heading = (q.heading_var_rad2_per_s * dt_s + q.heading_var_rad2_per_rad * turned).sqrt();
    let (na, nc, nh) = (along * gauss(rng), cross * gauss(rng), heading * gauss(rng));
    let (s, c) = mid.sin_cos();
    Pose::new(
        p.x_m + na * c - nc * s,
        p.y_m + na * s + nc * c,
        p.heading_rad + nh,
    )
}

/// The default configuration with along-track noise 10× the cross-track noise (a track
/// slips along its length far more than sideways), so that the rotation of the position
/// noise into east/north matters; the defaults state them equal.
fn config() -> EstimatorConfig {
    EstimatorConfig {
        along_track_var_m2_per_m: 0.02,
        cross_track_var_m2_per_m: 0.002,
        ..EstimatorConfig::default()
    }
}

/// Every process-noise term of `cfg` times `k`.
fn scaled_process_noise(cfg: &EstimatorConfig, k: f64) -> EstimatorConfig {
    EstimatorConfig {
        along_track_var_m2_per_m: cfg.along_track_var_m2_per_m * k,
        cross_track_var_m2_per_m: cfg.cross_track_var_m2_per_m * k,
        position_var_m2_per_s: cfg.position_var_m2_per_s * k,
        heading_var_rad2_per_s: cfg.heading_var_rad2_per_s * k,
        heading_var_rad2_per_rad: cfg.heading_var_rad2_per_rad * k,
        ..*cfg
    }
}

/// NIS sums of one channel: per NIS-taking step (summed over the runs), and overall.
#[derive(Debug, Default, Clone)]
struct NisSums {
    per_step: Vec<(f64, u32)>,
    total: f64,
    count: u64,
}

impl NisSums {
    fn add(&mut self, slot: usize, out: UpdateOutcome) {
        if let UpdateOutcome::Accepted { nis } = out {
            if self.per_step.len() <= slot {
                self.per_step.resize(slot + 1, (0.0, 0));
            }
            self.per_step[slot].0 += nis;
            self.per_step[slot].1 += 1;
            self.total += nis;
            self.count += 1;
        }
    }

    fn mean(&self) -> f64 {
        self.total / self.count as f64
    }
}

/// Sums over the Monte-Carlo runs.
#[derive(Debug, Clone)]
struct Consistency {
    runs: usize,
    /// NEES summed over the runs, one per second.
    nees: Vec<f64>,
    heading: NisSums,
    ins: NisSums,
    usbl: NisSums,
}

/// `runs` drives of the route; the truth's process noise is `truth_q`'s, the filter runs with
/// `filter_cfg` (the measurement sigmas are stated correctly to both).
fn monte_carlo(
    kind: EstimatorKind,
    truth_q: &EstimatorConfig,
    filter_cfg: &EstimatorConfig,
    runs: usize,
    seed: u64,
) -> Consistency {
    let seconds = (STEPS * STEP_MS / 1000) as usize;
    let mut out = Consistency {
        runs,
        nees: vec![0.0; seconds],
        heading: NisSums::default(),
        ins: NisSums::default(),
        usbl: NisSums::default(),
    };
    let dt_s = STEP_MS as f64 / 1000.0;
    for run in 0..runs {
        let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(1_000_003) + run as u64);
        let (sp, sh) = (
            filter_cfg.initial_sigma_position_m,
            filter_cfg.initial_sigma_heading_rad,
        );
        let estimate0 = Pose::new(0.0, 0.0, 0.0);
        let mut truth = Pose::new(
            sp * gauss(&mut rng),
            sp * gauss(&mut rng),
            sh * gauss(&mut rng),
        );
        let mut f = PoseFilter::new(kind, filter_cfg, estimate0, None, Duration::ZERO).unwrap();
        let mut past = vec![truth];
        for k in 1..=STEPS {
            let r = route(k - 1);
            truth = truth_step(truth, r, dt_s, truth_q, &mut rng);
            past.push(truth);
            let t_ms = k * STEP_MS;
            let t = Duration::from_millis(t_ms);
            f.predict_to(t, r);
            if t_ms.is_multiple_of(100) {
                let z = wrap_angle(truth.heading_rad + SIGMA_HEADING * gauss(&mut rng));
                let o = f.update_heading(t, z, SIGMA_HEADING);
                out.heading.add((t_ms / 100) as usize, o);
            }
            if t_ms.is_multiple_of(1000) {
                let (e, n) = (
                    truth.x_m + SIGMA_INS * gauss(&mut rng),
                    truth.y_m + SIGMA_INS * gauss(&mut rng),
                );
                let o = f.update_position(PositionSource::Ins, t, e, n, SIGMA_INS);
                out.ins.add((t_ms / 1000) as usize, o);
            }
            if t_ms.is_multiple_of(USBL_EVERY_MS) && t_ms > USBL_DELAY_MS {
                let valid = t_ms - USBL_DELAY_MS;
                let p = past[(valid / STEP_MS) as usize];
                let (e, n) = (
                    p.x_m + SIGMA_USBL * gauss(&mut rng),
                    p.y_m + SIGMA_USBL * gauss(&mut rng),
                );
                let o = f.update_position(
                    PositionSource::Usbl,
                    Duration::from_millis(valid),
                    e,
                    n,
                    SIGMA_USBL,
                );
                out.usbl.add((t_ms / USBL_EVERY_MS) as usize, o);
            }
            if t_ms.is_multiple_of(1000) {
                let est = f.pose();
                let err = Vector3::new(
                    truth.x_m - est.x_m,
                    truth.y_m - est.y_m,
                    wrap_angle(truth.heading_rad - est.heading_rad),
                );
                let p_inv = f.covariance().try_inverse().expect("P invertible");
                out.nees[(t_ms / 1000) as usize - 1] += (err.transpose() * p_inv * err)[(0, 0)];
            }
        }
    }
    out
}

/// Wilson–Hilferty approximation of the χ² quantile with `k` degrees of freedom.
fn chi2_quantile(k: f64, z: f64) -> f64 {
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + z * a.sqrt()).powi(3)
}

/// The two-sided 95 % band of the mean of `n` χ²(`dof`) samples.
fn band(dof: f64, n: f64) -> (f64, f64) {
    (
        chi2_quantile(dof * n, -1.959964) / n,
        chi2_quantile(dof * n, 1.959964) / n,
    )
}

/// What a run set measured: (mean NEES, share of seconds whose run-average NEES is inside
/// the 95 % band of χ²(3·runs)/runs, and per channel (mean NIS, share of NIS steps inside
/// their band)).
#[derive(Debug, Clone, Copy)]
struct Verdict {
    nees_mean: f64,
    nees_inside: f64,
    nis: [(f64, f64); 3],
}

fn verdict(c: &Consistency) -> Verdict {
    let r = c.runs as f64;
    let (lo, hi) = band(3.0, r);
    let nees_inside = c
        .nees
        .iter()
        .filter(|s| (lo..=hi).contains(&(*s / r)))
        .count() as f64
        / c.nees.len() as f64;
    let nees_mean = c.nees.iter().sum::<f64>() / (r * c.nees.len() as f64);
    let nis = |s: &NisSums, dof: f64| {
        let steps: Vec<_> = s.per_step.iter().filter(|(_, n)| *n > 0).collect();
        let inside = steps
            .iter()
            .filter(|(sum, n)| {
                let (lo, hi) = band(dof, f64::from(*n));
                (lo..=hi).contains(&(sum / f64::from(*n)))
            })
            .count() as f64
            / steps.len() as f64;
        (s.mean(), inside)
    };
    Verdict {
        nees_mean,
        nees_inside,
        nis: [nis(&c.heading, 1.0), nis(&c.ins, 2.0), nis(&c.usbl, 2.0)],
    }
}

const RUNS: usize = 100;
/// Share of the checkpoints whose run-average must lie inside the 95 % band (95 % expected
/// of a consistent filter; the checkpoints are correlated in time).
const MIN_INSIDE: f64 = 0.85;

/// Why `v` is not consistent, or `None`: NEES (3 dof) and each channel's NIS (1, 2, 2 dof)
/// inside their 95 % band at ≥ [`MIN_INSIDE`] of the checkpoints, and their overall means
/// inside the band of one checkpoint (χ²(dof·runs)/runs).
fn inconsistency(v: &Verdict, runs: usize) -> Option<String> {
    let r = runs as f64;
    let mut why = Vec::new();
    let (lo, hi) = band(3.0, r);
    if v.nees_inside < MIN_INSIDE || !(lo..=hi).contains(&v.nees_mean) {
        why.push(format!(
            "NEES mean {:.3} (band {lo:.3}..{hi:.3}), inside {:.3}",
            v.nees_mean, v.nees_inside
        ));
    }
    for ((mean, inside), (name, dof)) in
        v.nis
            .iter()
            .zip([("heading", 1.0), ("INS", 2.0), ("USBL", 2.0)])
    {
        let (lo, hi) = band(dof, r);
        if *inside < MIN_INSIDE || !(lo..=hi).contains(mean) {
            why.push(format!(
                "{name} NIS mean {mean:.3} (band {lo:.3}..{hi:.3}), inside {inside:.3}"
            ));
        }
    }
    (!why.is_empty()).then(|| why.join("; "))
}

/// The KF and the AKF on a truth with exactly their configured noise: consistent. Measured
/// (100 runs, 120 checkpoints; band of a checkpoint's NEES mean 2.54..3.50): KF NEES mean
/// 3.06 with 94 % of the seconds inside the band, NIS 0.990 / 1.989 / 2.007 (heading / INS /
/// USBL; 96 / 97 / 92 % inside); AKF NEES 3.18 (88 %), NIS 1.011 / 2.059 / 2.114 (96 / 93 /
/// 88 %) — the adapted R fluctuates, so the AKF is slightly overconfident. With the sign of
/// the along/cross-track covariance term flipped in `motion::propagate` (which every other
/// test lets pass: they state along = cross) the KF's NEES mean is 3.49 but only 50 % of the
/// seconds are inside: it fails.
#[test]
fn kf_and_akf_are_consistent_on_their_own_noise_model() {
    let cfg = config();
    for kind in [EstimatorKind::Kalman, EstimatorKind::Adaptive] {
        let c = monte_carlo(kind, &cfg, &cfg, RUNS, 1);
        let v = verdict(&c);
        eprintln!(
            "{kind:?}: {v:?}; accepted heading {} INS {} USBL {}",
            c.heading.count, c.ins.count, c.usbl.count
        );
        assert_eq!(inconsistency(&v, RUNS), None, "{kind:?}");
        // every sample was used: the gate (99.9 %) rejects ~0.1 %, nothing is too old
        let expected = (RUNS as u64) * [1200, 120, 24].iter().sum::<u64>();
        let accepted = c.heading.count + c.ins.count + c.usbl.count;
        assert!(
            accepted as f64 >= 0.995 * expected as f64,
            "{kind:?}: {accepted} of {expected} accepted"
        );
    }
}

/// The negative control: the filter's process noise 4× too small (overconfident) or 4× too
/// large (underconfident) against the same truth fails the same check. Measured: KF Q×¼ NEES
/// mean 7.47 with 2.5 % of the seconds inside, Q×4 2.32 with 17 %; AKF Q×¼ 6.57 (1.7 %),
/// Q×4 2.94 but only 60 % inside (the adapted R absorbs part of it; heading NIS 0.69).
#[test]
fn mis_scaled_process_noise_leaves_the_band() {
    let cfg = config();
    for kind in [EstimatorKind::Kalman, EstimatorKind::Adaptive] {
        for k in [0.25, 4.0] {
            let c = monte_carlo(kind, &cfg, &scaled_process_noise(&cfg, k), RUNS, 1);
            let v = verdict(&c);
            let why = inconsistency(&v, RUNS);
            eprintln!("{kind:?} Q×{k}: {why:?}");
            assert!(why.is_some(), "{kind:?} Q×{k} passed: {v:?}");
            assert!(v.nees_inside <= 0.7, "{kind:?} Q×{k}: {v:?}");
        }
    }
}
