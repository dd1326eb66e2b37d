//! Tests of the truth plant: exactness with every effect off, then each effect alone.

use super::*;
use crate::sim::SimError;

const R: f64 = 0.3;
const B: f64 = 3.6;

fn nominal() -> Box<dyn TrackResponse + Send> {
    Box::new(NominalTrack { wheel_radius_m: R })
}

fn plant_with(cfg: &TruthConfig, initial: Pose, seed: u64) -> Plant {
    Plant::new(
        VehicleParams::default(),
        cfg,
        nominal(),
        nominal(),
        initial,
        WheelSpeeds::ZERO,
        seed,
    )
    .unwrap()
}

fn run(p: &mut Plant, cmd: WheelSpeeds, dt: f64, n: usize) {
    for _ in 0..n {
        p.step(cmd, dt);
    }
}

/// Exact solution of the nominal unicycle with constant (v, ω).
fn analytic(p0: Pose, v: f64, w: f64, t: f64) -> Pose {
    if w == 0.0 {
        let (s, c) = p0.heading_rad.sin_cos();
        return Pose::new(p0.x_m + v * t * c, p0.y_m + v * t * s, p0.heading_rad);
    }
    let h1 = p0.heading_rad + w * t;
    Pose::new(
        p0.x_m + v / w * (h1.sin() - p0.heading_rad.sin()),
        p0.y_m - v / w * (h1.cos() - p0.heading_rad.cos()),
        h1,
    )
}

#[test]
fn all_off_matches_analytic_straight_and_arc_over_100_s() {
    let vehicle = VehicleParams::default();
    let p0 = Pose::new(1.0, -2.0, 0.3);
    for cmd in [
        WheelSpeeds::new(3.0, 3.0),
        WheelSpeeds::new(3.0, 3.5),
        WheelSpeeds::new(4.0, 1.0),
        WheelSpeeds::new(-1.0, 1.0),
    ] {
        let mut p = plant_with(&TruthConfig::all_off(), p0, 0);
        let b = vehicle.body_rates(cmd);
        for k in 1..=10 {
            run(&mut p, cmd, 0.01, 1000);
            let want = analytic(p0, b.speed_mps, b.yaw_rate_rad_s, k as f64 * 10.0);
            let got = p.state().pose;
            assert!(
                got.distance_to(&want) < 1e-9,
                "{cmd:?} t={}: {got:?} vs {want:?}",
                k * 10
            );
            assert!((got.heading_rad - want.heading_rad).abs() < 1e-9);
        }
        let st = p.state();
        assert!((st.body.speed_mps - b.speed_mps).abs() < 1e-15);
        assert!((st.body.yaw_rate_rad_s - b.yaw_rate_rad_s).abs() < 1e-15);
        assert!((st.time_s - 100.0).abs() < 1e-9);
        assert_eq!(st.wheels, cmd);
        assert!((st.wheel_angles.left_rad - 100.0 * cmd.left_rad_s).abs() < 1e-9);
    }
    // The heading stays continuous: 100 s at 0.25 rad/s is 25 rad, not wrapped.
    let mut p = plant_with(&TruthConfig::all_off(), p0, 0);
    run(&mut p, WheelSpeeds::new(4.0, 1.0), 0.01, 10_000);
    assert!((p.state().pose.heading_rad - (0.3 - 25.0)).abs() < 1e-9);
}

#[test]
fn track_factor_alone_scales_each_track() {
    let mut cfg = TruthConfig::all_off();
    cfg.track_factor.enabled = true;
    let mut p = plant_with(&cfg, Pose::default(), 0);
    run(&mut p, WheelSpeeds::new(3.0, 3.0), 0.01, 1000);
    let st = p.state();
    assert!((st.left_track_mps - 0.98 * 0.9).abs() < 1e-15);
    assert!((st.right_track_mps - 1.01 * 0.9).abs() < 1e-15);
    assert!((st.right_track_mps / st.left_track_mps - 1.01 / 0.98).abs() < 1e-12);
    // Equal commands now drift left (counter-clockwise) at 0.9·0.03/B rad/s.
    let w = 0.9 * 0.03 / B;
    assert!((st.body.yaw_rate_rad_s - w).abs() < 1e-15);
    let want = analytic(Pose::default(), 0.9 * 0.995, w, 10.0);
    assert!(st.pose.distance_to(&want) < 1e-9);
    assert!(st.pose.y_m > 0.3);
}

#[test]
fn skid_alone_divides_yaw_rate_by_chi_and_slips_outward() {
    let vehicle = VehicleParams::default();
    let cmd = WheelSpeeds::new(3.0, 3.5);
    let nominal_rates = vehicle.body_rates(cmd);
    let mut cfg = TruthConfig::all_off();
    cfg.skid.enabled = true;
    cfg.skid.side_slip_gain_s = 0.0;
    let mut p = plant_with(&cfg, Pose::default(), 0);
    run(&mut p, cmd, 0.01, 10_000);
    let st = p.state();
    assert!((st.body.yaw_rate_rad_s - nominal_rates.yaw_rate_rad_s / 1.4).abs() < 1e-15);
    assert!((st.pose.heading_rad - 100.0 * nominal_rates.yaw_rate_rad_s / 1.4).abs() < 1e-9);
    assert!((st.body.speed_mps - nominal_rates.speed_mps).abs() < 1e-15);

    // Side slip: v_y = −k v φ̇, so the circle grows to hypot(v, v_y)/φ̇ and stays closed.
    cfg.skid.side_slip_gain_s = 0.5;
    let mut p = plant_with(&cfg, Pose::default(), 0);
    p.step(cmd, 0.01);
    let (v, w) = (p.state().body.speed_mps, p.state().body.yaw_rate_rad_s);
    let vy = p.state().side_slip_mps;
    assert!((vy + 0.5 * v * w).abs() < 1e-15 && vy < 0.0);
    let mut p = plant_with(&cfg, Pose::default(), 0);
    let period = std::f64::consts::TAU / w;
    let n = (period / 0.01).round() as usize;
    let dt = period / n as f64;
    let mut max_d = 0.0f64;
    for _ in 0..n {
        p.step(cmd, dt);
        max_d = max_d.max(p.state().pose.distance_to(&Pose::default()));
    }
    let radius = v.hypot(vy) / w;
    assert!(radius > v / w);
    assert!(p.state().pose.distance_to(&Pose::default()) < 1e-9);
    assert!(
        (max_d - 2.0 * radius).abs() < 1e-5,
        "{max_d} vs {}",
        2.0 * radius
    );
}

#[test]
fn current_drifts_a_moving_vehicle_in_full_and_one_at_rest_not_at_all() {
    let mut cfg = TruthConfig::all_off();
    cfg.current.enabled = true;
    cfg.current.gauss_markov_sigma_mps = 0.0;
    // At rest the bed holds the vehicle: 100 s of a 0.05 m/s current move it nowhere.
    let mut p = plant_with(&cfg, Pose::default(), 0);
    run(&mut p, WheelSpeeds::ZERO, 0.01, 10_000);
    let st = p.state();
    assert!(
        st.pose.distance_to(&Pose::default()) < 1e-12,
        "{:?}",
        st.pose
    );
    assert_eq!(st.distance_m, 0.0);
    assert_eq!((st.current_east_mps, st.current_north_mps), (0.0, 0.0));

    // Creeping at 0.15 m/s (0.3 of the 0.5 m/s from which it is whole): 0.3 of the drift.
    let mut p = plant_with(&cfg, Pose::default(), 0);
    run(&mut p, WheelSpeeds::new(0.5, 0.5), 0.01, 10_000);
    let y = p.state().pose.y_m;
    assert!((y - 0.3 * 5.0).abs() < 1e-9, "{y}");
    assert!((p.state().current_north_mps - 0.3 * 0.05).abs() < 1e-12);

    // Driving east at 0.9 m/s: the current adds its displacement to the nominal one.
    let mut p = plant_with(&cfg, Pose::default(), 0);
    run(&mut p, WheelSpeeds::new(3.0, 3.0), 0.01, 10_000);
    assert!((p.state().pose.x_m - 90.0).abs() < 1e-9 && (p.state().pose.y_m - 5.0).abs() < 1e-9);

    // With the Gauss–Markov part (σ 0.02 m/s, τ 300 s) the drift stays within a few σ·t.
    cfg.current.gauss_markov_sigma_mps = 0.02;
    let mut p = plant_with(&cfg, Pose::default(), 4);
    run(&mut p, WheelSpeeds::new(3.0, 3.0), 0.01, 10_000);
    let st = p.state();
    assert!((st.pose.y_m - 5.0).abs() < 6.0 && (st.pose.x_m - 90.0).abs() < 6.0);
    assert!(st.pose.y_m != 5.0 && st.pose.x_m != 90.0);
}

#[test]
fn actuator_alone_lags_and_rate_limits() {
    let mut cfg = TruthConfig::all_off();
    cfg.actuator.enabled = true;
    cfg.actuator.rate_limit_rad_s2 = 1000.0;
    let mut p = plant_with(&cfg, Pose::default(), 0);
    run(&mut p, WheelSpeeds::new(3.0, 3.0), 0.01, 30);
    let st = p.state();
    let e1 = (-1.0f64).exp();
    assert!((st.wheels.left_rad_s - 3.0 * (1.0 - e1)).abs() < 1e-12);
    assert!((st.wheels.left_rad_s / 3.0 - 0.6321).abs() < 1e-4);
    // Distance = r·∫ω dt = r·3·τ·e^(−1) after τ.
    assert!((st.pose.x_m - R * 3.0 * 0.3 * e1).abs() < 1e-12);

    cfg.actuator.rate_limit_rad_s2 = 2.0;
    let mut p = plant_with(&cfg, Pose::default(), 0);
    run(&mut p, WheelSpeeds::new(5.0, 5.0), 0.01, 100);
    assert!((p.state().wheels.right_rad_s - 2.0).abs() < 1e-12);
    // Range limit: a 20 rad/s command settles at 6 rad/s.
    run(&mut p, WheelSpeeds::new(20.0, -20.0), 0.01, 2000);
    assert!((p.state().wheels.left_rad_s - 6.0).abs() < 1e-9);
    assert!((p.state().wheels.right_rad_s + 6.0).abs() < 1e-9);
}

#[test]
fn substep_length_barely_matters_with_every_effect_on() {
    let mut cfg = TruthConfig::default();
    cfg.current.gauss_markov_sigma_mps = 0.0;
    let mut fine = plant_with(&cfg, Pose::default(), 2);
    let mut coarse = plant_with(&cfg, Pose::default(), 2);
    for k in 0..20 {
        let cmd = if k % 2 == 0 {
            WheelSpeeds::new(2.0, 4.0)
        } else {
            WheelSpeeds::new(4.0, 3.0)
        };
        run(&mut fine, cmd, 0.001, 1000);
        run(&mut coarse, cmd, 0.01, 100);
    }
    let d = fine.state().pose.distance_to(&coarse.state().pose);
    assert!(d < 2e-4, "fine vs coarse {d}");
    assert!(fine.state().pose.distance_to(&Pose::default()) > 10.0);
}

#[test]
fn sinkage_alone_slows_tracks_by_0_to_5_percent() {
    let mut cfg = TruthConfig::all_off();
    cfg.sinkage.enabled = true;
    let mut p = plant_with(&cfg, Pose::default(), 9);
    let (mut lo, mut hi, mut max_lr) = (1.0f64, 0.0f64, 0.0f64);
    for _ in 0..50_000 {
        p.step(WheelSpeeds::new(3.0, 3.0), 0.01);
        let st = p.state();
        for v in [st.left_track_mps, st.right_track_mps] {
            let loss = 1.0 - v / 0.9;
            lo = lo.min(loss);
            hi = hi.max(loss);
        }
        max_lr = max_lr.max((st.left_sinkage_fraction - st.right_sinkage_fraction).abs());
    }
    assert!(lo >= -1e-15 && hi <= 0.05 + 1e-15, "{lo}..{hi}");
    assert!(
        hi - lo > 0.01,
        "sinkage should vary along 450 m: {lo}..{hi}"
    );
    assert!(max_lr > 1e-4, "the two tracks sample different ground");
    let d = p.state().distance_m;
    assert!(d < 450.0 && d > 0.95 * 450.0, "{d}");
}

fn varied_run(cfg: &TruthConfig, seed: u64) -> Vec<PlantState> {
    let mut p = plant_with(cfg, Pose::new(0.0, 0.0, 0.1), seed);
    let mut out = Vec::new();
    for k in 0..2000 {
        let t = k as f64 * 0.01;
        p.step(WheelSpeeds::new(3.0 + t.sin(), 3.0 + (0.7 * t).cos()), 0.01);
        out.push(*p.state());
    }
    out
}

#[test]
fn same_seed_is_bit_identical_other_seed_differs() {
    let cfg = TruthConfig::default();
    let a = varied_run(&cfg, 42);
    let b = varied_run(&cfg, 42);
    let c = varied_run(&cfg, 43);
    assert!(a.iter().zip(&b).all(|(x, y)| x == y));
    let (pa, pc) = (a[a.len() - 1].pose, c[c.len() - 1].pose);
    assert!(pa.distance_to(&pc) > 1e-6, "{pa:?} {pc:?}");
}

#[test]
fn current_off_leaves_sinkage_draws_unchanged() {
    let mut with = TruthConfig::all_off();
    with.sinkage.enabled = true;
    with.current.enabled = true;
    let mut without = with.clone();
    without.current.enabled = false;
    let a = plant_with(&with, Pose::default(), 5);
    let b = plant_with(&without, Pose::default(), 5);
    let fa = a.sinkage.as_ref().map(|f| f.fraction_at(31.0, 17.0));
    let fb = b.sinkage.as_ref().map(|f| f.fraction_at(31.0, 17.0));
    assert!(fa.is_some() && fa == fb);
}

#[test]
fn nan_command_is_zeroed_and_counted_bad_dt_ignored() {
    let mut p = plant_with(&TruthConfig::default(), Pose::default(), 1);
    run(&mut p, WheelSpeeds::new(3.0, 3.0), 0.01, 300);
    let w_before = p.state().wheels.left_rad_s;
    p.step(WheelSpeeds::new(f64::NAN, 3.0), 0.01);
    p.step(WheelSpeeds::new(f64::INFINITY, f64::NEG_INFINITY), 0.01);
    let st = *p.state();
    assert_eq!(st.faults.nonfinite_commands, 2);
    assert!(st.pose.is_finite() && st.wheels.is_finite());
    assert!(
        st.wheels.left_rad_s < w_before,
        "a zero command slows the wheels"
    );
    p.step(WheelSpeeds::new(3.0, 3.0), f64::NAN);
    p.step(WheelSpeeds::new(3.0, 3.0), -0.01);
    p.step(WheelSpeeds::new(3.0, 3.0), 0.0);
    assert_eq!(p.state().faults.rejected_steps, 3);
    assert_eq!(p.state().pose, st.pose);
    assert_eq!(p.state().time_s, st.time_s);
}

struct Broken;
impl TrackResponse for Broken {
    fn track_speed_mps(&self, _: f64) -> f64 {
        f64::NAN
    }
}

#[test]
fn non_finite_track_response_is_zeroed_and_counted() {
    let mut p = Plant::new(
        VehicleParams::default(),
        &TruthConfig::all_off(),
        Box::new(Broken),
        nominal(),
        Pose::default(),
        WheelSpeeds::ZERO,
        0,
    )
    .unwrap();
    p.step(WheelSpeeds::new(3.0, 3.0), 0.01);
    assert!(p.state().faults.nonfinite_track_speeds >= 1);
    assert_eq!(p.state().left_track_mps, 0.0);
    assert!(p.state().pose.is_finite());
}

#[test]
fn new_rejects_bad_config_and_initial_state() {
    let mut cfg = TruthConfig::default();
    cfg.current.coupling = 1.5;
    let e = Plant::new(
        VehicleParams::default(),
        &cfg,
        nominal(),
        nominal(),
        Pose::default(),
        WheelSpeeds::ZERO,
        0,
    )
    .unwrap_err();
    assert!(matches!(
        e,
        SimError::OutOfRange {
            field: "truth.current.coupling",
            ..
        }
    ));
    let e = Plant::new(
        VehicleParams::default(),
        &TruthConfig::default(),
        nominal(),
        nominal(),
        Pose::new(f64::NAN, 0.0, 0.0),
        WheelSpeeds::ZERO,
        0,
    )
    .unwrap_err();
    assert_eq!(e, SimError::NonFiniteInitial { what: "pose" });
    let v = VehicleParams {
        gauge_m: 0.0,
        ..VehicleParams::default()
    };
    let e = Plant::new(
        v,
        &TruthConfig::default(),
        nominal(),
        nominal(),
        Pose::default(),
        WheelSpeeds::ZERO,
        0,
    )
    .unwrap_err();
    assert!(matches!(e, SimError::Vehicle(_)));
}
