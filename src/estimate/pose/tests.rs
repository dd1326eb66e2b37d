use super::*;
use crate::model::euler_step_rates;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

const STEP_MS: u64 = 20;

fn at_ms(ms: u64) -> Duration {
    Duration::from_millis(ms)
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

fn rates(speed_mps: f64, yaw_rate_rad_s: f64) -> BodyRates {
    BodyRates {
        speed_mps,
        yaw_rate_rad_s,
    }
}

/// Truth: fine Euler substeps of the unicycle (independent of the filter's exact arc).
fn truth_step(p: Pose, r: BodyRates, dt_s: f64) -> Pose {
    let n = 20;
    (0..n).fold(p, |q, _| euler_step_rates(q, r, dt_s / n as f64))
}

/// 60 s straight east at 1 m/s, 90 s arc of radius 10 m (9 rad, crossing ±π), then straight.
fn route_rates(t: Duration) -> BodyRates {
    let s = t.as_secs_f64();
    if (60.0..150.0).contains(&s) {
        rates(1.0, 0.1)
    } else {
        rates(1.0, 0.0)
    }
}

fn new_filter(kind: EstimatorKind, cfg: &EstimatorConfig) -> PoseFilter {
    PoseFilter::new(kind, cfg, Pose::default(), None, Duration::ZERO).unwrap()
}

fn position_error(f: &PoseFilter, truth: &Pose) -> f64 {
    f.pose().distance_to(truth)
}

#[test]
fn line_and_arc_with_exact_odometry_beat_the_fix_noise() {
    let sigma_fix = 0.5;
    let sigma_heading = 0.01;
    for kind in [EstimatorKind::Kalman, EstimatorKind::Adaptive] {
        let cfg = exact_odometry_config();
        let mut f = new_filter(kind, &cfg);
        let mut truth = Pose::default();
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let (mut sq, mut n, mut max_err, mut max_head) = (0.0, 0usize, 0.0f64, 0.0f64);
        let mut head_sq = 0.0;
        for k in 1..=9000u64 {
            let t = at_ms(k * STEP_MS);
            let r = route_rates(at_ms((k - 1) * STEP_MS));
            truth = truth_step(truth, r, STEP_MS as f64 / 1000.0);
            f.predict_to(t, r);
            if k % 5 == 0 {
                let z = wrap_angle(truth.heading_rad + sigma_heading * gauss(&mut rng));
                f.update_heading(t, z, sigma_heading);
            }
            if k % 50 == 0 {
                let (e, n_) = (
                    truth.x_m + sigma_fix * gauss(&mut rng),
                    truth.y_m + sigma_fix * gauss(&mut rng),
                );
                f.update_position(PositionSource::Ins, t, e, n_, sigma_fix);
                if t >= Duration::from_secs(10) {
                    let err = position_error(&f, &truth);
                    sq += err * err;
                    n += 1;
                    max_err = max_err.max(err);
                }
            }
            let he = wrap_angle(f.pose().heading_rad - truth.heading_rad);
            max_head = max_head.max(he.abs());
            head_sq += he * he;
        }
        let rms = (sq / n as f64).sqrt();
        let st = f.stats().ins_position;
        let head_rms = (head_sq / 9000.0).sqrt();
        // Measured: RMS 0.156 m (KF) / 0.158 m (AKF), max 0.32 m, against 0.5 m fix noise.
        assert!(rms < 0.4 * sigma_fix, "{kind:?}: RMS {rms}, max {max_err}");
        // The default heading process noise (skid steering) makes the filter lean on the INS in
        // turns, so the heading error stays near the INS noise: measured RMS 0.006 rad.
        assert!(
            head_rms < 0.8 * sigma_heading && max_head < 0.05,
            "{kind:?}: heading error RMS {head_rms} max {max_head}"
        );
        assert_eq!(st.accepted + st.rejected_outliers, 180);
        assert!(st.rejected_outliers <= 1, "{kind:?}: {st:?}");
        // The heading went round the ±π seam without a jump: it stays continuous.
        assert!(
            (f.pose().heading_rad - 9.0).abs() < 0.05,
            "{}",
            f.pose().heading_rad
        );
    }
}

/// 30 s on the route with 50 Hz odometry and optional 50 Hz heading; one USBL fix valid at
/// `valid_ms` delivered at `arrive_ms` (arrival right after that step's other events).
fn drive_with_fix(
    kind: EstimatorKind,
    valid_ms: u64,
    arrive_ms: Option<u64>,
    with_heading: bool,
) -> PoseFilter {
    let cfg = EstimatorConfig::default();
    let mut f = new_filter(kind, &cfg);
    let mut truth = Pose::default();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let fix = (0.3 + 20.0, -0.2, 0.5);
    let mut on_time_outcome = None;
    for k in 1..=1500u64 {
        let (t0, t1) = ((k - 1) * STEP_MS, k * STEP_MS);
        let r = route_rates(at_ms(t0 + 60_000 - 20_000));
        // An on-time fix inside this step: split the step there, as the delayed insert does.
        if arrive_ms == Some(valid_ms) && valid_ms > t0 && valid_ms < t1 {
            f.predict_to(at_ms(valid_ms), r);
            on_time_outcome =
                Some(f.update_position(PositionSource::Usbl, at_ms(valid_ms), fix.0, fix.1, fix.2));
        }
        truth = truth_step(truth, r, 0.02);
        f.predict_to(at_ms(t1), r);
        if with_heading {
            f.update_heading(at_ms(t1), truth.heading_rad + 0.01 * gauss(&mut rng), 0.01);
        }
        if arrive_ms == Some(t1) {
            let out = f.update_position(PositionSource::Usbl, at_ms(valid_ms), fix.0, fix.1, fix.2);
            assert!(matches!(out, UpdateOutcome::Accepted { .. }), "{out:?}");
        }
    }
    if let Some(out) = on_time_outcome {
        assert!(matches!(out, UpdateOutcome::Accepted { .. }), "{out:?}");
    }
    f
}

fn assert_same_filter(a: &PoseFilter, b: &PoseFilter, what: &str) {
    let (pa, pb) = (a.pose(), b.pose());
    let dp = (pa.x_m - pb.x_m)
        .abs()
        .max((pa.y_m - pb.y_m).abs())
        .max((pa.heading_rad - pb.heading_rad).abs());
    let dc = (a.covariance() - b.covariance()).abs().max();
    assert!(
        dp <= 1e-9 && dc <= 1e-9,
        "{what}: pose diff {dp}, covariance diff {dc}"
    );
    assert_eq!(a.time(), b.time());
    assert_eq!(
        a.measurement_noise(Channel::Usbl),
        b.measurement_noise(Channel::Usbl),
        "{what}"
    );
}

#[test]
fn delayed_fix_equals_on_time_fix() {
    for kind in [EstimatorKind::Kalman, EstimatorKind::Adaptive] {
        for with_heading in [false, true] {
            let what = format!("{kind:?}, heading updates interleaved: {with_heading}");
            let on_time = drive_with_fix(kind, 20_000, Some(20_000), with_heading);
            let late = drive_with_fix(kind, 20_000, Some(25_000), with_heading);
            let none = drive_with_fix(kind, 20_000, None, with_heading);
            assert_same_filter(&on_time, &late, &what);
            // Not vacuous: the fix moved the estimate.
            assert!(position_error(&late, &none.pose()) > 0.05, "{what}");
            assert_eq!(late.stats().usbl.delayed, 1);
            assert_eq!(on_time.stats().usbl.delayed, 0);
            // 5 s of 50 Hz odometry (+ heading) replayed.
            let expect = if with_heading { 500 } else { 250 };
            assert_eq!(late.stats().replayed_events, expect, "{what}");
        }
        // A fix valid between two odometry samples splits the step there.
        let on_time = drive_with_fix(kind, 20_005, Some(20_005), true);
        let late = drive_with_fix(kind, 20_005, Some(25_000), true);
        assert_same_filter(&on_time, &late, "split step");
    }
}

#[test]
fn fix_older_than_the_history_is_too_old() {
    let cfg = EstimatorConfig::default();
    let mut f = new_filter(EstimatorKind::Kalman, &cfg);
    for k in 1..=1000u64 {
        f.predict_to(at_ms(k * STEP_MS), rates(1.0, 0.0));
    }
    let (pose, cov) = (f.pose(), f.covariance());
    // Now = 20 s, history 15 s.
    let out = f.update_position(PositionSource::Usbl, at_ms(4_000), 4.0, 0.0, 1.0);
    assert_eq!(out, UpdateOutcome::TooOld);
    assert_eq!(
        (f.pose(), f.covariance(), f.time()),
        (pose, cov, at_ms(20_000))
    );
    assert_eq!(f.stats().usbl.too_old, 1);
    let out = f.update_position(PositionSource::Usbl, at_ms(5_100), 5.1, 0.0, 1.0);
    assert!(matches!(out, UpdateOutcome::Accepted { .. }), "{out:?}");

    // A small capacity binds before history_s does: 16 events of 20 ms.
    let cfg = EstimatorConfig {
        history_capacity: 16,
        ..Default::default()
    };
    let mut f = new_filter(EstimatorKind::Kalman, &cfg);
    for k in 1..=1000u64 {
        f.predict_to(at_ms(k * STEP_MS), rates(1.0, 0.0));
    }
    assert_eq!(f.history_len(), 16);
    let out = f.update_position(PositionSource::Usbl, at_ms(19_000), 19.0, 0.0, 1.0);
    assert_eq!(out, UpdateOutcome::TooOld);
    let out = f.update_position(PositionSource::Usbl, at_ms(19_800), 19.8, 0.0, 1.0);
    assert!(matches!(out, UpdateOutcome::Accepted { .. }), "{out:?}");
}

/// 30 s straight with INS fixes every second (on the truth), then the filter at rest.
fn settled(kind: EstimatorKind) -> PoseFilter {
    let mut f = new_filter(kind, &EstimatorConfig::default());
    for k in 1..=1500u64 {
        let t = at_ms(k * STEP_MS);
        f.predict_to(t, rates(1.0, 0.0));
        if k % 50 == 0 {
            f.update_position(PositionSource::Ins, t, k as f64 * 0.02, 0.0, 0.2);
            f.update_heading(t, 0.0, 0.01);
        }
    }
    f
}

#[test]
fn ten_metre_outliers_are_rejected_and_counted() {
    for kind in [EstimatorKind::Kalman, EstimatorKind::Adaptive] {
        let mut f = settled(kind);
        let (pose, cov) = (f.pose(), f.covariance());
        let out = f.update_position(PositionSource::Usbl, at_ms(30_000), 30.0 + 10.0, 0.0, 1.0);
        assert!(
            matches!(out, UpdateOutcome::RejectedOutlier { nis } if nis > 50.0),
            "{out:?}"
        );
        let out = f.update_position(PositionSource::Ins, at_ms(30_000), 30.0, -10.0, 0.2);
        assert!(
            matches!(out, UpdateOutcome::RejectedOutlier { nis } if nis > 1000.0),
            "{out:?}"
        );
        assert_eq!(
            (f.pose(), f.covariance()),
            (pose, cov),
            "{kind:?}: rejected fixes moved the state"
        );
        assert_eq!(f.stats().usbl.rejected_outliers, 1);
        assert_eq!(f.stats().ins_position.rejected_outliers, 1);
        // A late outlier (valid 5 s ago) is rejected too and leaves the present state as it was.
        let mut g = settled(kind);
        let mut h = settled(kind);
        for k in 1501..=1750u64 {
            g.predict_to(at_ms(k * STEP_MS), rates(1.0, 0.0));
            h.predict_to(at_ms(k * STEP_MS), rates(1.0, 0.0));
        }
        let out = g.update_position(PositionSource::Usbl, at_ms(30_000), 40.0, 0.0, 1.0);
        assert!(
            matches!(out, UpdateOutcome::RejectedOutlier { .. }),
            "{out:?}"
        );
        assert_eq!((g.pose(), g.covariance()), (h.pose(), h.covariance()));
    }
}

#[test]
fn non_finite_inputs_are_invalid_and_change_nothing() {
    let mut f = settled(EstimatorKind::Adaptive);
    let (pose, cov, t) = (f.pose(), f.covariance(), f.time());
    let noise = f.measurement_noise(Channel::InsPosition);
    let now = f.time();
    assert_eq!(
        f.update_heading(now, f64::NAN, 0.01),
        UpdateOutcome::Invalid
    );
    assert_eq!(f.update_heading(now, 0.0, f64::NAN), UpdateOutcome::Invalid);
    assert_eq!(f.update_heading(now, 0.0, 0.0), UpdateOutcome::Invalid);
    assert_eq!(
        f.update_position(PositionSource::Ins, now, f64::NAN, 0.0, 0.2),
        UpdateOutcome::Invalid
    );
    assert_eq!(
        f.update_position(PositionSource::Ins, now, 0.0, f64::INFINITY, 0.2),
        UpdateOutcome::Invalid
    );
    assert_eq!(
        f.update_position(PositionSource::Usbl, now, 0.0, 0.0, -1.0),
        UpdateOutcome::Invalid
    );
    f.predict_to(now + at_ms(20), rates(f64::NAN, 0.0));
    f.predict_to(now + at_ms(20), rates(1.0, f64::INFINITY));
    assert_eq!((f.pose(), f.covariance(), f.time()), (pose, cov, t));
    assert_eq!(f.measurement_noise(Channel::InsPosition), noise);
    let s = f.stats();
    assert_eq!(
        (
            s.heading.invalid,
            s.ins_position.invalid,
            s.usbl.invalid,
            s.invalid_predicts
        ),
        (3, 2, 1, 2)
    );
}

#[test]
fn stale_odometry_is_ignored_and_counted() {
    let mut f = new_filter(EstimatorKind::Kalman, &EstimatorConfig::default());
    f.predict_to(at_ms(1000), rates(1.0, 0.0));
    let (pose, cov) = (f.pose(), f.covariance());
    f.predict_to(at_ms(500), rates(5.0, 1.0));
    f.predict_to(at_ms(1000), rates(5.0, 1.0));
    assert_eq!(
        (f.pose(), f.covariance(), f.time()),
        (pose, cov, at_ms(1000))
    );
    assert_eq!(f.stats().stale_predicts, 1);
    assert!((pose.x_m - 1.0).abs() < 1e-12);
}

#[test]
fn heading_stays_continuous_across_plus_minus_pi() {
    for (start, yaw) in [(3.0, 0.2), (-3.0, -0.2)] {
        let mut f = PoseFilter::new(
            EstimatorKind::Adaptive,
            &EstimatorConfig::default(),
            Pose::new(0.0, 0.0, start),
            None,
            Duration::ZERO,
        )
        .unwrap();
        let mut truth = Pose::new(0.0, 0.0, start);
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mut prev = f.pose().heading_rad;
        let (mut max_step, mut max_err) = (0.0f64, 0.0f64);
        for k in 1..=500u64 {
            let t = at_ms(k * STEP_MS);
            truth = truth_step(truth, rates(1.0, yaw), 0.02);
            // Odometry under-reads the turn by 10 %: the wrapped INS heading has to carry it.
            f.predict_to(t, rates(1.0, 0.9 * yaw));
            let z = wrap_angle(truth.heading_rad + 0.002 * gauss(&mut rng));
            let out = f.update_heading(t, z, 0.002);
            assert!(
                matches!(out, UpdateOutcome::Accepted { .. }),
                "step {k}: {out:?}"
            );
            let h = f.pose().heading_rad;
            max_step = max_step.max((h - prev).abs());
            max_err = max_err.max(wrap_angle(h - truth.heading_rad).abs());
            prev = h;
        }
        // 10 s at ±0.2 rad/s: the unwrapped estimate ends near ±5 rad, no 2π jumps on the way.
        assert!((prev - (start + 10.0 * yaw)).abs() < 0.01, "{prev}");
        // Nominal change per step is 0.004 rad; a wrap error would be 2π.
        assert!(max_step < 0.02, "largest heading step {max_step}");
        assert!(max_err < 0.01, "largest heading error {max_err}");
    }
}

#[test]
fn one_long_prediction_equals_many_short_ones_and_the_circle() {
    let cfg = EstimatorConfig::default();
    let mut one = new_filter(EstimatorKind::Kalman, &cfg);
    let mut many = new_filter(EstimatorKind::Kalman, &cfg);
    one.predict_to(Duration::from_secs(10), rates(1.0, 0.1));
    for k in 1..=500u64 {
        many.predict_to(at_ms(k * STEP_MS), rates(1.0, 0.1));
    }
    let (a, b) = (one.pose(), many.pose());
    assert!(a.distance_to(&b) < 1e-9 && (a.heading_rad - b.heading_rad).abs() < 1e-12);
    // Radius 10 m circle from the origin heading east, 1 rad of arc.
    assert!(
        (a.x_m - 10.0 * 1f64.sin()).abs() < 1e-9
            && (a.y_m - 10.0 * (1.0 - 1f64.cos())).abs() < 1e-9
    );
    // Uncertainty grows with the distance driven and the angle turned.
    let p0 = new_filter(EstimatorKind::Kalman, &cfg).covariance();
    let (p1, pm) = (one.covariance(), many.covariance());
    assert!(
        pm[(2, 2)] - p0[(2, 2)] > 0.9 * 0.04
            && pm[(0, 0)] + pm[(1, 1)] > p0[(0, 0)] + p0[(1, 1)] + 0.05
    );
    assert!((p1[(2, 2)] - pm[(2, 2)]).abs() < 1e-12);
}

#[test]
fn akf_follows_a_position_noise_step_kf_does_not() {
    let run = |kind: EstimatorKind| {
        let mut f = new_filter(kind, &exact_odometry_config());
        let mut rng = ChaCha8Rng::seed_from_u64(99);
        let mut r_east = Vec::new();
        for k in 1..=900u64 {
            let t = Duration::from_secs(k);
            f.predict_to(t, rates(0.0, 0.0));
            let sigma = if (300..600).contains(&k) { 0.5 } else { 0.1 };
            f.update_position(
                PositionSource::Ins,
                t,
                sigma * gauss(&mut rng),
                sigma * gauss(&mut rng),
                0.1,
            );
            match f.measurement_noise(Channel::InsPosition) {
                Some(MeasurementNoise::Position { cov_m2 }) => r_east.push(cov_m2[(0, 0)]),
                other => panic!("{other:?}"),
            }
        }
        (r_east, *f.stats())
    };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (akf, akf_stats) = run(EstimatorKind::Adaptive);
    // Samples 150..300 after the step up: mean R within ±20 % of 0.25; 250..300 after the step
    // back down: within ±25 % of 0.01.
    let hi = mean(&akf[449..599]);
    let lo = mean(&akf[849..899]);
    assert!((hi - 0.25).abs() < 0.2 * 0.25, "R after the step up {hi}");
    assert!(
        (lo - 0.01).abs() < 0.25 * 0.01,
        "R after the step down {lo}"
    );
    assert!(
        akf_stats.ins_position.rejected_outliers < 30,
        "{akf_stats:?}"
    );
    let (kf, kf_stats) = run(EstimatorKind::Kalman);
    assert!(kf.iter().all(|&r| r == 0.1 * 0.1));
    assert!(kf_stats.ins_position.rejected_outliers > 50, "{kf_stats:?}");
}

#[test]
fn diverged_estimate_reacquires_after_consecutive_rejections() {
    let cfg = EstimatorConfig::default();
    let mut f = PoseFilter::new(
        EstimatorKind::Kalman,
        &cfg,
        Pose::new(20.0, 0.0, 0.0),
        Some([0.01, 0.01, 0.001]),
        Duration::ZERO,
    )
    .unwrap();
    for k in 1..=20u64 {
        let t = Duration::from_secs(k);
        f.predict_to(t, rates(0.0, 0.0));
        let out = f.update_position(PositionSource::Ins, t, 0.0, 0.0, 0.1);
        if k <= 10 {
            assert!(
                matches!(out, UpdateOutcome::RejectedOutlier { .. }),
                "{k}: {out:?}"
            );
        } else {
            assert!(
                matches!(out, UpdateOutcome::Accepted { .. }),
                "{k}: {out:?}"
            );
        }
    }
    assert_eq!(f.stats().ins_position.forced_accepts, 1);
    assert!(f.pose().x_m.abs() < 0.2, "{:?}", f.pose());
}

#[test]
fn history_stays_bounded_over_an_hour() {
    let cfg = EstimatorConfig::default();
    let mut f = new_filter(EstimatorKind::Adaptive, &cfg);
    let mut truth = Pose::default();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut pending: Option<(Duration, Pose)> = None;
    let mut max_len = 0;
    // 10 Hz odometry and heading, 1 Hz INS position, USBL every 6 s arriving 5 s late.
    for k in 1..=36_000u64 {
        let t = at_ms(k * 100);
        let r = rates(1.0, if (k / 600) % 2 == 0 { 0.0 } else { 0.05 });
        truth = truth_step(truth, r, 0.1);
        f.predict_to(t, r);
        f.update_heading(
            t,
            wrap_angle(truth.heading_rad + 0.01 * gauss(&mut rng)),
            0.01,
        );
        if k % 10 == 0 {
            f.update_position(
                PositionSource::Ins,
                t,
                truth.x_m + 0.3 * gauss(&mut rng),
                truth.y_m + 0.3 * gauss(&mut rng),
                0.3,
            );
        }
        if k % 60 == 0 {
            pending = Some((t, truth));
        }
        if let Some((valid, p)) = pending.filter(|(v, _)| t >= *v + Duration::from_secs(5)) {
            let out = f.update_position(
                PositionSource::Usbl,
                valid,
                p.x_m + 5.0 * gauss(&mut rng),
                p.y_m + 5.0 * gauss(&mut rng),
                5.0,
            );
            assert!(
                !matches!(out, UpdateOutcome::TooOld | UpdateOutcome::Invalid),
                "{out:?}"
            );
            pending = None;
        }
        max_len = max_len.max(f.history_len());
    }
    assert_eq!(f.history_capacity(), cfg.history_capacity);
    // 15 s of 10 Hz odometry + 10 Hz heading + 1 Hz INS + USBL ≈ 320 events.
    assert!(max_len <= 330, "{max_len}");
    assert!(
        f.pose().distance_to(&truth) < 1.0,
        "{:?} vs {truth:?}",
        f.pose()
    );
    assert_eq!(
        f.stats().usbl.accepted + f.stats().usbl.rejected_outliers,
        599
    );
}

#[test]
fn constructor_rejects_bad_inputs() {
    let cfg = EstimatorConfig::default();
    let bad_cfg = EstimatorConfig {
        forgetting_factor: 0.5,
        ..cfg
    };
    let e = PoseFilter::new(
        EstimatorKind::Adaptive,
        &bad_cfg,
        Pose::default(),
        None,
        Duration::ZERO,
    );
    assert!(matches!(
        e,
        Err(EstimateError::OutOfRange {
            field: "forgetting_factor",
            ..
        })
    ));
    let e = PoseFilter::new(
        EstimatorKind::Kalman,
        &cfg,
        Pose::new(f64::NAN, 0.0, 0.0),
        None,
        Duration::ZERO,
    );
    assert!(matches!(e, Err(EstimateError::NonFinite { .. })));
    let e = PoseFilter::new(
        EstimatorKind::Kalman,
        &cfg,
        Pose::default(),
        Some([1.0, 0.0, 0.1]),
        Duration::ZERO,
    );
    assert!(matches!(
        e,
        Err(EstimateError::OutOfRange {
            field: "initial_sigma",
            ..
        })
    ));
    let f = PoseFilter::new(
        EstimatorKind::Kalman,
        &cfg,
        Pose::default(),
        Some([2.0, 3.0, 0.1]),
        at_ms(7),
    )
    .unwrap();
    assert_eq!(
        f.covariance(),
        Matrix3::from_diagonal(&Vector3::new(4.0, 9.0, 0.1 * 0.1))
    );
    assert_eq!((f.time(), f.kind()), (at_ms(7), EstimatorKind::Kalman));
    assert_eq!(f.measurement_noise(Channel::Heading), None);
}

/// These tests feed exact odometry, so the process noise is tuned for that (the defaults carry
/// the truth model's current drift and uncalibrated slip, which exact odometry does not have).
fn exact_odometry_config() -> EstimatorConfig {
    EstimatorConfig {
        along_track_var_m2_per_m: 0.0025,
        cross_track_var_m2_per_m: 0.0025,
        position_var_m2_per_s: 1e-4,
        ..EstimatorConfig::default()
    }
}
