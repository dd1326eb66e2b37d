//! The offset-free controller `mpc-akf-d`: its current and slip estimates against the truth
//! model's known values, and its accuracy against the paper's controllers and the NMPC.

use benthic::correction::Calibration;
use benthic::node::clock::ManualClock;
use benthic::node::runner::{RunResult, run_closed_loop};
use benthic::scenario::Scenario;
use benthic::supervisor::ControllerChoice;

fn run(s: &Scenario, c: ControllerChoice) -> RunResult {
    run_closed_loop(
        s,
        c,
        true,
        &Calibration::paper_2024(),
        &ManualClock::default(),
    )
    .unwrap()
}

/// Case 1 with disturbances whose true values are known and constant: a 5 cm/s current to the
/// north, track factors 0.97 / 1.02 on the calibrated response (so the true residual slip after
/// correction is −3 % / +2 %); sinkage and skid off, because they are not constant.
fn known_disturbances() -> Scenario {
    let mut s = Scenario::builtin("case1").unwrap();
    let t = &mut s.truth;
    t.current.drift_mps = 0.05;
    t.current.direction_deg = 90.0;
    t.current.gauss_markov_sigma_mps = 0.0;
    t.track_factor.left = 0.97;
    t.track_factor.right = 1.02;
    t.sinkage.enabled = false;
    t.skid.enabled = false;
    s
}

#[test]
fn disturbance_estimates_converge_to_the_true_current_and_slip() {
    let r = run(&known_disturbances(), ControllerChoice::MpcAkfD);
    let tail = &r.records[r.records.len() - 30..];
    let mean = |f: &dyn Fn(&benthic::estimate::DisturbanceEstimate) -> f64| {
        tail.iter().map(|c| f(&c.disturbance.unwrap())).sum::<f64>() / tail.len() as f64
    };
    let (ce, cn) = (
        mean(&|d| d.current_east_mps),
        mean(&|d| d.current_north_mps),
    );
    let (sl, sr) = (mean(&|d| d.slip_left), mean(&|d| d.slip_right));
    let last = tail.last().unwrap().disturbance.unwrap();
    eprintln!(
        "estimates over the last 30 cycles: current ({ce:.4}, {cn:.4}) m/s (true (0, 0.05)), \
         slip left {sl:.4} (true -0.03) right {sr:.4} (true 0.02); 1-sigma at the end: current \
         {:.4}/{:.4} m/s, slip {:.4}/{:.4}",
        last.sigma_current_east_mps,
        last.sigma_current_north_mps,
        last.sigma_slip_left,
        last.sigma_slip_right
    );
    assert!((cn - 0.05).abs() <= 0.01, "current north {cn}");
    assert!(ce.abs() <= 0.015, "current east {ce}");
    assert!((sl + 0.03).abs() <= 0.015, "slip left {sl}");
    assert!((sr - 0.02).abs() <= 0.015, "slip right {sr}");
    // The difference of the slips turns the vehicle and the 50 Hz heading sees it: it is
    // estimated much better than their sum, which a lane confounds with the along-lane current.
    assert!(
        ((sr - sl) - 0.05).abs() <= 0.01,
        "slip difference {}",
        sr - sl
    );
    // The filter is consistent about what it knows: every error within 3 sigma.
    assert!((cn - 0.05).abs() <= 3.0 * last.sigma_current_north_mps);
    assert!((sl + 0.03).abs() <= 3.0 * last.sigma_slip_left);
}

#[test]
fn offset_free_mpc_beats_the_paper_controllers_and_nmpc_on_case1() {
    let s = Scenario::builtin("case1").unwrap();
    let mut rms = std::collections::BTreeMap::new();
    for seed in 0..5 {
        let mut si = s.clone();
        si.seed = seed;
        for c in [
            ControllerChoice::MpcAkf,
            ControllerChoice::MpcAkfD,
            ControllerChoice::Nmpc,
        ] {
            let r = run(&si, c);
            // Measured max over seeds 0-4: 0.22-0.38 (mpc-akf-d), 0.34-0.38 (mpc-akf),
            // 0.35-0.56 m (nmpc).
            assert!(
                r.tracking.max_m
                    <= if c == ControllerChoice::Nmpc {
                        0.60
                    } else {
                        0.45
                    },
                "{} seed {seed}: max {}",
                c.as_str(),
                r.tracking.max_m
            );
            *rms.entry(c.as_str()).or_insert(0.0) += r.tracking.rms_m / 5.0;
        }
    }
    eprintln!("mean RMS over seeds 0-4: {rms:?}");
    // README's figures (Case 1, seeds 0-4): 0.136 m (mpc-akf-d), 0.190 m (MPC+AKF), 0.192 m
    // (NMPC); measured 0.1362, 0.1904, 0.1924. Pinned to ±0.01 m (±7 % of mpc-akf-d): the runs
    // are seeded, so only a change of the code (or of the platform's floating point) moves
    // them, and a move of that size is a change the README must follow.
    for (c, published) in [("mpc-akf-d", 0.136), ("mpc-akf", 0.190), ("nmpc", 0.192)] {
        assert!(
            (rms[c] - published).abs() <= 0.01,
            "{c}: mean RMS {:.4} vs the published {published}",
            rms[c]
        );
    }
    let d = rms["mpc-akf-d"];
    assert!(d <= rms["nmpc"], "mpc-akf-d {d} vs nmpc {}", rms["nmpc"]);
    assert!(
        d <= 0.85 * rms["mpc-akf"],
        "mpc-akf-d {d} vs mpc-akf {}",
        rms["mpc-akf"]
    );
}
