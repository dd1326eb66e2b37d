//! The pose filter's disturbance states: what the sensors can and cannot tell about the
//! current and the tracks' slip.

use super::*;
use crate::estimate::motion::{CURRENT_E, CURRENT_N, SLIP_L, SLIP_R};

const GAUGE_M: f64 = 3.6;

fn filter() -> PoseFilter {
    PoseFilter::with_disturbance(
        EstimatorKind::Kalman,
        &EstimatorConfig::default(),
        GAUGE_M,
        Pose::new(0.0, 0.0, 0.0),
        Some([0.05, 0.05, 0.01]),
        Duration::ZERO,
    )
    .unwrap()
}

/// Drives east at 1 m/s for `seconds` with a true 5 cm/s current to the north and no slip:
/// odometry and heading at 50 Hz, exact INS position fixes at 1 Hz when `fixes`.
fn drive(f: &mut PoseFilter, truth: &mut (f64, f64), t_ms: &mut u64, seconds: u64, fixes: bool) {
    let rates = BodyRates {
        speed_mps: 1.0,
        yaw_rate_rad_s: 0.0,
    };
    for _ in 0..seconds * 50 {
        *t_ms += 20;
        truth.0 += 0.02;
        truth.1 += 0.05 * 0.02;
        let t = Duration::from_millis(*t_ms);
        f.predict_to(t, rates);
        f.update_heading(t, 0.0, 0.01);
        if fixes && t_ms.is_multiple_of(1000) {
            f.update_position(PositionSource::Ins, t, truth.0, truth.1, 0.05);
        }
    }
}

#[test]
fn the_current_across_a_lane_is_learned_from_position_fixes_and_forgotten_without() {
    let mut f = filter();
    let (mut truth, mut t_ms) = ((0.0, 0.0), 0);
    let prior = f.disturbance().unwrap().sigma_current_north_mps;
    drive(&mut f, &mut truth, &mut t_ms, 120, true);
    let learned = f.disturbance().unwrap();
    assert!(
        (learned.current_north_mps - 0.05).abs() < 0.01,
        "{learned:?}"
    );
    assert!(learned.sigma_current_north_mps < 0.3 * prior, "{learned:?}");
    // Ten minutes without a fix: odometry and heading cannot see the current, so its estimate
    // relaxes toward zero (e^(−600/1800) of it is left) and its sigma grows back toward the
    // prior; the position uncertainty grows with it.
    let p_before = f.covariance()[(1, 1)];
    drive(&mut f, &mut truth, &mut t_ms, 600, false);
    let blind = f.disturbance().unwrap();
    let decay = (-600.0_f64 / 1800.0).exp();
    assert!(
        (blind.current_north_mps - decay * learned.current_north_mps).abs() < 1e-3,
        "{blind:?}"
    );
    assert!(blind.sigma_current_north_mps > 2.0 * learned.sigma_current_north_mps);
    assert!(blind.sigma_current_north_mps <= prior + 1e-9);
    assert!(f.covariance()[(1, 1)] > 100.0 * p_before);
}

#[test]
fn on_a_straight_lane_the_along_lane_current_and_common_slip_are_confounded() {
    let mut f = filter();
    let (mut truth, mut t_ms) = ((0.0, 0.0), 0);
    drive(&mut f, &mut truth, &mut t_ms, 120, true);
    let p = f.state_covariance().unwrap();
    // Along the lane (east) a current and a common slip both change the speed over ground:
    // the fixes pin their sum, not each, so their errors are strongly anti-correlated ...
    let common = |i: usize| 0.5 * (p[(i, SLIP_L)] + p[(i, SLIP_R)]);
    let var_common = 0.25 * (p[(SLIP_L, SLIP_L)] + 2.0 * p[(SLIP_L, SLIP_R)] + p[(SLIP_R, SLIP_R)]);
    let corr = common(CURRENT_E) / (p[(CURRENT_E, CURRENT_E)] * var_common).sqrt();
    assert!(corr < -0.7, "corr(current east, common slip) = {corr}");
    // ... while the slip difference turns the vehicle, which the 50 Hz heading sees at once,
    // and the cross-lane current is separated from both.
    let var_diff = p[(SLIP_L, SLIP_L)] - 2.0 * p[(SLIP_L, SLIP_R)] + p[(SLIP_R, SLIP_R)];
    assert!(
        var_diff.sqrt() < 0.01,
        "sigma(slip difference) = {}",
        var_diff.sqrt()
    );
    let corr_n = common(CURRENT_N) / (p[(CURRENT_N, CURRENT_N)] * var_common).sqrt();
    assert!(
        corr_n.abs() < 0.2,
        "corr(current north, common slip) = {corr_n}"
    );
}

#[test]
fn without_disturbance_states_the_filter_reports_none() {
    let f = PoseFilter::new(
        EstimatorKind::Adaptive,
        &EstimatorConfig::default(),
        Pose::new(0.0, 0.0, 0.0),
        None,
        Duration::ZERO,
    )
    .unwrap();
    assert!(f.disturbance().is_none());
}

#[test]
fn a_bad_disturbance_config_names_the_field() {
    let mut cfg = EstimatorConfig::default();
    cfg.disturbance.slip_sigma = 0.9;
    let e = PoseFilter::with_disturbance(
        EstimatorKind::Kalman,
        &cfg,
        GAUGE_M,
        Pose::new(0.0, 0.0, 0.0),
        None,
        Duration::ZERO,
    )
    .unwrap_err();
    assert!(
        e.to_string().contains("disturbance.slip_sigma = 0.9"),
        "{e}"
    );
}
