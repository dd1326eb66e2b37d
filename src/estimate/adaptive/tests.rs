use super::*;
use nalgebra::{Matrix1, Matrix1x2, Matrix2, Vector1, Vector2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

fn params() -> ChannelParams {
    ChannelParams {
        sigma_floor: 0.01,
        sigma_ceiling: 2.0,
        gate_nis: 10.83,
        reacquire_after_rejections: 0,
        forgetting_factor: 0.97,
        prior_samples: 10,
    }
}

/// Constant-velocity target, position measured with true sigma `sigma_of(k)` while every
/// sample states 0.1. Returns the channel's R after each sample and the rejection count.
fn run(
    kind: EstimatorKind,
    seed: u64,
    n: usize,
    sigma_of: impl Fn(usize) -> f64,
) -> (Vec<f64>, usize) {
    let p = params();
    let dt: f64 = 1.0;
    let qd = 1e-4;
    let f = Matrix2::new(1.0, dt, 0.0, 1.0);
    let q = Matrix2::new(dt.powi(3) / 3.0, dt * dt / 2.0, dt * dt / 2.0, dt) * qd;
    let q_l = Cholesky::new(q)
        .map(|c| c.l())
        .unwrap_or_else(Matrix2::zeros);
    let h = Matrix1x2::new(1.0, 0.0);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut truth = Vector2::new(0.0, 0.5);
    let mut kf = LinearKf::new(truth, Matrix2::identity()).unwrap();
    let mut ch = ChannelState::<1>::new(&p).unwrap();
    let mut rs = Vec::with_capacity(n);
    let mut rejected = 0;
    for k in 0..n {
        let w = Vector2::new(
            StandardNormal.sample(&mut rng),
            StandardNormal.sample(&mut rng),
        );
        truth = f * truth + q_l * w;
        kf.predict(&f, &Matrix2::zeros(), &Vector2::zeros(), &q)
            .unwrap();
        let v: f64 = StandardNormal.sample(&mut rng);
        let z = truth[0] + sigma_of(k) * v;
        let eps = Vector1::new(z - kf.state()[0]);
        if let ChannelOutcome::Rejected { .. } =
            ch.process(kind, &p, &mut kf, eps, &h, 0.1).unwrap()
        {
            rejected += 1;
        }
        rs.push(ch.last_noise(kind, &p).unwrap()[(0, 0)]);
    }
    (rs, rejected)
}

fn step_sigma(k: usize) -> f64 {
    if (300..600).contains(&k) { 0.5 } else { 0.1 }
}

/// Mean over `seeds` runs of the R trajectory.
fn mean_trajectory(kind: EstimatorKind, seeds: u64, n: usize) -> Vec<f64> {
    let mut acc = vec![0.0; n];
    for seed in 0..seeds {
        let (rs, _) = run(kind, 1000 + seed, n, step_sigma);
        for (a, r) in acc.iter_mut().zip(&rs) {
            *a += r / seeds as f64;
        }
    }
    acc
}

fn window_mean(rs: &[f64], from: usize, to: usize) -> f64 {
    rs[from..to].iter().sum::<f64>() / (to - from) as f64
}

#[test]
fn akf_follows_a_noise_step_up_and_back_down() {
    // True sigma 0.1 → 0.5 at sample 300 → 0.1 at sample 600; every sample states 0.1.
    let mean = mean_trajectory(EstimatorKind::Adaptive, 60, 1000);
    let (hi, lo) = (0.25, 0.01);
    // Before the step the adapted R sits at the truth.
    assert!(
        (window_mean(&mean, 150, 300) - lo).abs() < 0.1 * lo,
        "{}",
        window_mean(&mean, 150, 300)
    );
    // Within ±25 % of 0.25 after 80 samples (60-run mean 0.20; 0.19 after 70), within ±10 % over
    // samples 150..300 after the step (measured 0.255).
    assert!(
        (mean[300 + 80] - hi).abs() < 0.25 * hi,
        "R 80 samples after the step: {}",
        mean[380]
    );
    assert!(
        (window_mean(&mean, 450, 600) - hi).abs() < 0.1 * hi,
        "{}",
        window_mean(&mean, 450, 600)
    );
    // Falls back (slower: R decays by about (1 − d) per sample): within ±25 % of 0.01 after 250
    // samples, ±10 % over samples 250..400 after the step down.
    assert!(
        (mean[600 + 250] - lo).abs() < 0.25 * lo,
        "R 250 samples after the step down: {}",
        mean[850]
    );
    assert!(
        (window_mean(&mean, 850, 1000) - lo).abs() < 0.1 * lo,
        "{}",
        window_mean(&mean, 850, 1000)
    );
    // Every single run gets there too, looser: over 40 seeds one run's window mean was off by at
    // most 29 %, and the band was first reached 37..167 samples after the step.
    for seed in 0..20 {
        let (rs, rejected) = run(EstimatorKind::Adaptive, seed, 1000, step_sigma);
        let reached = (300..600).find(|&k| (0.1875..=0.3125).contains(&rs[k]));
        assert!(
            reached.is_some_and(|k| k - 300 <= 150),
            "seed {seed}: {reached:?}"
        );
        let m = window_mean(&rs, 450, 600);
        assert!((m - hi).abs() < 0.35 * hi, "seed {seed}: mean R {m}");
        let m = window_mean(&rs, 850, 1000);
        assert!(
            (m - lo).abs() < 0.25 * lo,
            "seed {seed}: mean R after step down {m}"
        );
        // The gate rejects part of the transient, not the new regime.
        assert!(rejected < 30, "seed {seed}: {rejected} rejections");
    }
}

#[test]
fn plain_kf_keeps_the_stated_noise() {
    let (rs, rejected) = run(EstimatorKind::Kalman, 7, 1000, step_sigma);
    assert!(
        rs.iter().all(|&r| r == 0.1 * 0.1),
        "KF R must stay at the stated 0.1²"
    );
    // Without adaptation the step is mostly gated out: the KF trusts its stated sigma.
    assert!(rejected > 100, "{rejected}");
}

#[test]
fn outliers_cannot_inflate_r_without_bound() {
    let p = params();
    let h = Matrix1x2::new(1.0, 0.0);
    let mut kf = LinearKf::new(Vector2::zeros(), Matrix2::identity() * 1e-4).unwrap();
    let mut ch = ChannelState::<1>::new(&p).unwrap();
    let kind = EstimatorKind::Adaptive;
    // Settle on clean samples.
    for _ in 0..200 {
        ch.process(kind, &p, &mut kf, Vector1::new(0.0), &h, 0.1)
            .unwrap();
    }
    let r0 = ch.last_noise(kind, &p).unwrap()[(0, 0)];
    let x0 = *kf.state();
    // One 10 m outlier: rejected, state untouched, R grows by at most 1 + d·gate.
    let out = ch
        .process(kind, &p, &mut kf, Vector1::new(10.0), &h, 0.1)
        .unwrap();
    assert!(
        matches!(out, ChannelOutcome::Rejected { nis } if nis > 1e3),
        "{out:?}"
    );
    assert_eq!(*kf.state(), x0);
    let r1 = ch.last_noise(kind, &p).unwrap()[(0, 0)];
    let d = 1.0 - p.forgetting_factor;
    assert!(r1 / r0 <= 1.0 + d * p.gate_nis, "{r0} → {r1}");
    // A long run of outliers: R rises to the ceiling and no further.
    for _ in 0..500 {
        ch.process(kind, &p, &mut kf, Vector1::new(10.0), &h, 0.1)
            .unwrap();
        let r = ch.last_noise(kind, &p).unwrap()[(0, 0)];
        assert!(
            r.is_finite() && r <= p.sigma_ceiling.powi(2) * (1.0 + 1e-12),
            "{r}"
        );
    }
    let r = ch.last_noise(kind, &p).unwrap()[(0, 0)];
    assert!((r - p.sigma_ceiling.powi(2)).abs() < 1e-9, "{r}");
}

#[test]
fn forced_reacquisition_after_consecutive_rejections() {
    let p = ChannelParams {
        reacquire_after_rejections: 3,
        ..params()
    };
    let h = Matrix1x2::new(1.0, 0.0);
    let mut kf = LinearKf::new(Vector2::zeros(), Matrix2::identity() * 1e-4).unwrap();
    let mut ch = ChannelState::<1>::new(&p).unwrap();
    for i in 0..3 {
        let out = ch
            .process(
                EstimatorKind::Kalman,
                &p,
                &mut kf,
                Vector1::new(5.0),
                &h,
                0.1,
            )
            .unwrap();
        assert!(
            matches!(out, ChannelOutcome::Rejected { .. }),
            "{i}: {out:?}"
        );
    }
    let out = ch
        .process(
            EstimatorKind::Kalman,
            &p,
            &mut kf,
            Vector1::new(5.0),
            &h,
            0.1,
        )
        .unwrap();
    assert!(
        matches!(out, ChannelOutcome::Accepted { forced: true, .. }),
        "{out:?}"
    );
    // The prior is widened by ε² = 25 m² first: K = 25.0001 / 25.0101, the estimate jumps to the fix.
    assert!(
        (kf.state()[0] - 5.0 * 25.0001 / 25.0101).abs() < 1e-9,
        "{}",
        kf.state()[0]
    );
    let eps = Vector1::new(5.0 - kf.state()[0]);
    let out = ch
        .process(EstimatorKind::Kalman, &p, &mut kf, eps, &h, 0.1)
        .unwrap();
    assert!(
        matches!(out, ChannelOutcome::Accepted { forced: false, .. }),
        "{out:?}"
    );
}

#[test]
fn sage_husa_weights_follow_eq_19() {
    let mut sh = SageHusa::<1>::new(0.97, Matrix1::new(1.0), 0).unwrap();
    assert!((sh.next_weight() - 1.0).abs() < 1e-15, "d_1 = 1");
    sh.update(&Vector1::new(2.0), &Matrix1::new(0.5));
    // d_1 = 1: the first sample replaces R: 2² + 0.5.
    assert!((sh.r()[(0, 0)] - 4.5).abs() < 1e-12);
    // d_2 = 0.03 / (1 − 0.97²) = 1 / 1.97.
    assert!((sh.next_weight() - 1.0 / 1.97).abs() < 1e-12);
    for _ in 0..2000 {
        sh.update(&Vector1::new(0.0), &Matrix1::new(0.25));
    }
    assert!((sh.next_weight() - 0.03).abs() < 1e-12);
    assert!((sh.r()[(0, 0)] - 0.25).abs() < 1e-12);
    // Non-finite samples are ignored.
    let before = sh;
    sh.update(&Vector1::new(f64::NAN), &Matrix1::new(0.25));
    assert_eq!(sh, before);
    assert!(matches!(
        SageHusa::<1>::new(1.2, Matrix1::new(1.0), 0),
        Err(EstimateError::OutOfRange {
            field: "forgetting_factor",
            ..
        })
    ));
}

#[test]
fn kalman_mode_floors_the_stated_sigma() {
    let p = params();
    let ch = ChannelState::<2>::new(&p).unwrap();
    let r = ch.noise(EstimatorKind::Kalman, &p, 0.001);
    assert_eq!(r, Matrix2::identity() * 1e-4);
    let r = ch.noise(EstimatorKind::Kalman, &p, 0.3);
    assert!((r - Matrix2::identity() * 0.09).abs().max() < 1e-15);
}

mod prop {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn bounded_covariance_is_spd_within_bounds(
            l00 in 1e-4f64..100.0, l10 in -100.0f64..100.0, l11 in 0.0f64..100.0,
            scale in -8i32..8, floor in 1e-6f64..1.0, span in 1.0f64..1e6,
        ) {
            let l = Matrix2::new(l00, 0.0, l10, l11) * 10f64.powi(scale);
            let r = l * l.transpose();
            let ceiling = floor * span;
            let b = bound_covariance(&r, floor, ceiling);
            prop_assert_eq!(b, b.transpose());
            for i in 0..2 {
                prop_assert!(b[(i, i)] >= floor && b[(i, i)] <= ceiling, "{}", b);
            }
            prop_assert!(Cholesky::new(b).is_some(), "{}", b);
            // Inside the bounds the matrix is returned as is (up to the correlation limit).
            if (0..2).all(|i| (floor..=ceiling).contains(&r[(i, i)]))
                && r[(1, 0)].abs() < 0.99 * (r[(0, 0)] * r[(1, 1)]).sqrt()
            {
                prop_assert!((b - r).abs().max() <= 1e-12 * r.abs().max(), "{} vs {}", b, r);
            }
        }
    }

    #[test]
    fn degenerate_input_falls_back_to_the_floor() {
        let b = bound_covariance(&Matrix2::new(f64::NAN, 0.0, 0.0, 1.0), 0.01, 4.0);
        assert_eq!(b, Matrix2::new(0.01, 0.0, 0.0, 1.0));
        let b = bound_covariance(&Matrix2::new(-1.0, 0.5, 0.5, 1.0), 0.01, 4.0);
        assert_eq!(b, Matrix2::new(0.01, 0.0, 0.0, 1.0));
    }
}
