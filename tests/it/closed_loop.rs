//! Closed-loop behaviour of `benthic sim` on the built-in scenarios, with numbers asserted.

use benthic::correction::Calibration;
use benthic::node::clock::ManualClock;
use benthic::node::runner::{RunResult, run_closed_loop};
use benthic::scenario::Scenario;
use benthic::sim::TruthConfig;
use benthic::supervisor::ControllerChoice;

fn run(s: &Scenario, c: ControllerChoice, correction: bool) -> RunResult {
    run_closed_loop(
        s,
        c,
        correction,
        &Calibration::paper_2024(),
        &ManualClock::default(),
    )
    .unwrap()
}

#[test]
fn case1_with_correction_stays_inside_the_corridor_and_without_is_worse() {
    let s = Scenario::builtin("case1").unwrap();
    for c in ControllerChoice::PAPER {
        let with = run(&s, c, true);
        let without = run(&s, c, false);
        eprintln!(
            "{}: with rms {:.3} max {:.3}; without rms {:.3} max {:.3}",
            c.as_str(),
            with.tracking.rms_m,
            with.tracking.max_m,
            without.tracking.rms_m,
            without.tracking.max_m
        );
        // Seed 0 measured: rms 0.231–0.234 m, max 0.356–0.458 m.
        assert!(
            with.tracking.max_m <= RUN_MAX_M && with.tracking.rms_m <= RUN_RMS_M,
            "{}: rms {} max {}",
            c.as_str(),
            with.tracking.rms_m,
            with.tracking.max_m
        );
        // Feedback at 1 Hz hides most of the 8-10 % speed error in the lateral direction; it
        // shows along the track, where the uncorrected vehicle keeps running ahead.
        assert!(
            without.tracking.rms_m > with.tracking.rms_m,
            "{}: without {} vs with {}",
            c.as_str(),
            without.tracking.rms_m,
            with.tracking.rms_m
        );
        assert!(
            without.tracking.lon_rms_m > 1.2 * with.tracking.lon_rms_m,
            "{}: lon without {} vs with {}",
            c.as_str(),
            without.tracking.lon_rms_m,
            with.tracking.lon_rms_m
        );
        assert_eq!(with.counters.solver_fallbacks, 0);
        assert_eq!(with.cycles, 100);
    }
}

/// Per seed and over seeds, the bounds of the closed loops: measured with correction on
/// (`benthic sim --controller paper --correction-only --seed S --json`, seeds 0–19) RMS
/// 0.126–0.250 m and max 0.272–0.462 m per run, mean RMS over seeds 0–9 0.198 (MPC), 0.202
/// (MPC+KF), 0.200 m (MPC+AKF). The bounds leave 8–12 % over the worst of those, so a real
/// regression fails them, not only a collapse: a 0.03 rad heading bias in the filtered pose
/// (mean RMS 0.229 m, max 0.529 m — inside the old 0.6 m) fails, as does a 5 % error in the
/// correction (mean 0.2225 m). Uncorrected runs measure 0.221–0.232 m mean RMS.
const SEEDS: u64 = 10;
const RUN_MAX_M: f64 = 0.50;
const RUN_RMS_M: f64 = 0.28;
const MEAN_RMS_M: f64 = 0.22;

#[test]
fn case1_paper_controllers_over_ten_seeds_stay_in_the_measured_band() {
    for c in ControllerChoice::PAPER {
        let mut mean = 0.0;
        for seed in 0..SEEDS {
            let mut s = Scenario::builtin("case1").unwrap();
            s.seed = seed;
            let r = run(&s, c, true);
            let (rms, max) = (r.tracking.rms_m, r.tracking.max_m);
            assert!(
                rms <= RUN_RMS_M && max <= RUN_MAX_M,
                "{} seed {seed}: rms {rms:.3} max {max:.3}",
                c.as_str()
            );
            assert_eq!(r.counters.solver_fallbacks, 0, "{} seed {seed}", c.as_str());
            mean += rms / SEEDS as f64;
        }
        eprintln!(
            "{}: mean RMS over seeds 0-{}: {mean:.4}",
            c.as_str(),
            SEEDS - 1
        );
        assert!(mean <= MEAN_RMS_M, "{}: mean RMS {mean:.4}", c.as_str());
    }
}

#[test]
fn same_seed_same_run_other_seed_different() {
    let s = Scenario::builtin("case1").unwrap();
    let a = run(&s, ControllerChoice::MpcAkf, true);
    let b = run(&s, ControllerChoice::MpcAkf, true);
    let same =
        a.records.iter().zip(&b.records).all(|(x, y)| {
            x.truth == y.truth && x.setpoints == y.setpoints && x.estimate == y.estimate
        });
    assert!(same, "two runs with seed 0 differ");
    let mut s1 = s.clone();
    s1.seed = 1;
    let c = run(&s1, ControllerChoice::MpcAkf, true);
    assert_ne!(a.records[50].truth, c.records[50].truth);
    assert_ne!(a.tracking.rms_m, c.tracking.rms_m);
}

fn ideal(mut s: Scenario) -> Scenario {
    s.truth = TruthConfig::all_off();
    s.sensors.attitude.heading_sigma_rad = 0.0;
    s.sensors.attitude.yaw_rate_sigma_rad_s = 0.0;
    s.sensors.ins_position.sigma_m = 0.0;
    s.sensors.encoder.speed_sigma_rad_s = 0.0;
    s
}

#[test]
fn truth_model_effects_off_gives_near_perfect_tracking() {
    // Without effects and noise the nominal model is exact but for the Euler discretisation the
    // MPC predicts with; at T = 1 s that costs ~0.1 m in the turn (the peers see the same), at
    // T = 0.1 s a hundredth of it (the error scales with T²).
    let s = ideal(Scenario::builtin("case1").unwrap());
    let coarse = run(&s, ControllerChoice::Mpc, false);
    assert!(
        coarse.tracking.rms_m < 0.1,
        "T=1: rms {}",
        coarse.tracking.rms_m
    );
    let mut fine = s.clone();
    fine.period = std::time::Duration::from_millis(100);
    fine.cycles = 1000;
    fine.mpc.np = 20;
    fine.mpc.nc = 10;
    let fine = run(&fine, ControllerChoice::Mpc, false);
    assert!(
        fine.tracking.max_m < 0.02,
        "T=0.1: max {}",
        fine.tracking.max_m
    );
    let real = run(
        &Scenario::builtin("case1").unwrap(),
        ControllerChoice::Mpc,
        false,
    );
    assert!(
        real.tracking.rms_m > 2.0 * coarse.tracking.rms_m
            && real.tracking.rms_m > 10.0 * fine.tracking.rms_m,
        "real {} vs ideal {} / {}",
        real.tracking.rms_m,
        coarse.tracking.rms_m,
        fine.tracking.rms_m
    );
}

/// Measured (`benthic sim --scenario two-turn --controller mpc-kf --correction-only --seed S`,
/// seeds 0–9): RMS 0.164–0.259 m (mean 0.208), max 0.328–0.468 m.
#[test]
fn two_turn_pattern_is_tracked() {
    let mut mean = 0.0;
    for seed in 0..SEEDS {
        let mut s = Scenario::builtin("two-turn").unwrap();
        s.seed = seed;
        let r = run(&s, ControllerChoice::MpcKf, true);
        let (rms, max) = (r.tracking.rms_m, r.tracking.max_m);
        assert!(
            rms <= RUN_RMS_M && max <= RUN_MAX_M,
            "seed {seed}: rms {rms:.3} max {max:.3}"
        );
        assert_eq!(r.records.len(), s.cycles + 1);
        mean += rms / SEEDS as f64;
    }
    eprintln!("two-turn mpc-kf: mean RMS over seeds 0-9: {mean:.4}");
    assert!(mean <= 0.23, "mean RMS {mean:.4}");
}
