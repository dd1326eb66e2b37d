//! Tests of the LTV-MPC on the dense fast path: exactness against the certified reference
//! and tight Clarabel (closed loop per horizon, every built-in scenario, proptest over
//! offsets), bounds, the Clarabel fallback and its count, and the warm-start modes.

use std::cell::RefCell;

use super::*;
use crate::control::dense::{Constraints, FastPath, WarmStart};
use crate::control::refgen::EulerReference;
use crate::control::testref::{clarabel_tight, exact_from};
use nalgebra::DMatrix;
use proptest::prelude::*;

/// One QP the fast path solved: dense (P, q, A, b) and its solution (z, λ, s).
struct Logged {
    p: DMatrix<f64>,
    q: Vec<f64>,
    a: DMatrix<f64>,
    b: Vec<f64>,
    z: Vec<f64>,
    lam: Vec<f64>,
    s: Vec<f64>,
}

thread_local! {
    /// Every dense-solved QP of this test thread while `Some` (see [`record`]).
    static LOG: RefCell<Option<Vec<Logged>>> = const { RefCell::new(None) };
}

/// Called by `LtvMpc::step` (test builds only) after each optimal dense solve.
pub(super) fn record(fast: &FastPath) {
    LOG.with(|l| {
        if let Some(v) = l.borrow_mut().as_mut() {
            let qp = fast.qp();
            v.push(Logged {
                p: qp.p.clone(),
                q: qp.q.iter().copied().collect(),
                a: qp.a.to_dense(),
                b: qp.b.iter().copied().collect(),
                z: fast.z().to_vec(),
                lam: fast.ipm().lambda().iter().copied().collect(),
                s: fast.ipm().slack().iter().copied().collect(),
            });
        }
    });
}

fn start_log() {
    LOG.with(|l| *l.borrow_mut() = Some(Vec::new()));
}

fn take_log() -> Vec<Logged> {
    LOG.with(|l| l.borrow_mut().take().unwrap_or_default())
}

/// Worst |ΔU difference| against tight Clarabel and against the certified solution over
/// the logged QPs, and the worst constraint violation of the dense solution.
#[derive(Debug, Default, Clone, Copy)]
struct Check {
    qps: usize,
    vs_clarabel: f64,
    vs_exact: f64,
    /// Worst a-priori bound on ‖z − z*‖₂ of the dense solution (see [`distance_bound`]).
    bound: f64,
    violation: f64,
}

/// What the dense solution (z, λ, s) itself proves about its distance to the optimum z*:
/// with r = Pz + q + Aᵀλ and μ = λ_min(P), strong convexity of the Lagrangian and
/// feasibility of z give ½μd² ≤ λᵀs + ‖r‖d, so d ≤ (‖r‖ + √(‖r‖² + 2μλᵀs))/μ. On a nearly
/// degenerate QP (a row with s and λ both tiny, which the polishing cannot decide) this is
/// what an interior-point solution promises: e.g. λᵀs = 2.8e-13, μ = 0.22 → 1.6e-6.
fn distance_bound(l: &Logged) -> f64 {
    let z = nalgebra::DVector::from_column_slice(&l.z);
    let lam = nalgebra::DVector::from_column_slice(&l.lam);
    let r =
        (&l.p * &z + nalgebra::DVector::from_column_slice(&l.q) + l.a.transpose() * &lam).norm();
    let gap: f64 = l.s.iter().zip(&l.lam).map(|(s, x)| s * x).sum();
    let mu = l.p.clone().symmetric_eigen().eigenvalues.min();
    (r + (r * r + 2.0 * mu * gap.max(0.0)).sqrt()) / mu
}

fn check_log(log: &[Logged]) -> Check {
    let mut c = Check::default();
    for l in log {
        let nu = l.z.len() - 1;
        let (st, xc) = clarabel_tight(&l.p, &l.q, &l.a, &l.b);
        assert!(
            matches!(
                st,
                clarabel::solver::SolverStatus::Solved
                    | clarabel::solver::SolverStatus::AlmostSolved
            ),
            "tight Clarabel: {st:?}"
        );
        let exact = exact_from(&l.p, &l.q, &l.a, &l.b, 0, &l.lam, &l.s);
        let du = |x: &[f64], y: &[f64]| {
            x[..nu]
                .iter()
                .zip(&y[..nu])
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
        };
        c.vs_clarabel = c.vs_clarabel.max(du(&l.z, &xc));
        c.vs_exact = c.vs_exact.max(du(&l.z, &exact));
        c.bound = c.bound.max(distance_bound(l));
        let z = nalgebra::DVector::from_column_slice(&l.z);
        let az = &l.a * z;
        for (i, v) in az.iter().enumerate() {
            c.violation = c.violation.max(v - l.b[i]);
        }
        c.qps += 1;
    }
    c
}

fn vehicle() -> VehicleParams {
    VehicleParams::default()
}

fn limits() -> InputLimits {
    InputLimits::symmetric(5.0, 0.5, 1.0)
}

fn cfg(np: usize, nc: usize, warm: WarmStart) -> MpcConfig {
    MpcConfig {
        np,
        nc,
        qp_solver: QpSolver::Dense,
        dense_warm_start: warm,
        ..MpcConfig::default()
    }
}

fn mpc(c: &MpcConfig, dt_s: f64) -> LtvMpc {
    LtvMpc::new(vehicle(), c, limits(), Duration::from_secs_f64(dt_s)).unwrap()
}

/// Closed loop on an Euler plant with 3 % small wheels from an offset outside the corridor,
/// through the turn; returns the mean dense iterations and the cross-check of every step.
fn closed_loop(np: usize, nc: usize, dt_s: f64, warm: WarmStart) -> (f64, Check, MpcStats) {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, dt_s, 2.0 * np as f64 * dt_s);
    let mut m = mpc(&cfg(np, nc, warm), dt_s);
    let plant = VehicleParams {
        wheel_radius_m: 0.3 * 0.97,
        ..v
    };
    let mut x = Pose::new(-0.3, 0.8, 0.1);
    let mut u = r.inputs_ext[0];
    let k_end = (r.len() - np - 1).min((70.0 / dt_s) as usize);
    start_log();
    for k in 0..k_end {
        let w = r.window(k, np).unwrap();
        let out = m.step(&x, u, &w);
        assert_eq!(out.outcome, SolveOutcome::Solved, "k={k}");
        u = out.command;
        x = plant.euler_step(x, u, dt_s);
    }
    let log = take_log();
    let st = m.stats();
    (
        st.dense_iterations as f64 / k_end as f64,
        check_log(&log),
        st,
    )
}

#[test]
fn dense_closed_loop_matches_clarabel_and_the_exact_solution() {
    for (np, nc, dt) in [(10, 5, 1.0), (20, 10, 0.1), (40, 20, 0.1)] {
        let (it, c, st) = closed_loop(np, nc, dt, WarmStart::Cold);
        eprintln!(
            "({np},{nc}) T={dt}: {} QPs, {it:.2} dense iterations/step, max |ΔU − Clarabel| {:.2e}, max |ΔU − exact| {:.2e}, max violation {:.1e}, fallbacks {}",
            c.qps, c.vs_clarabel, c.vs_exact, c.violation, st.dense_fallbacks
        );
        assert_eq!(st.dense_fallbacks, 0);
        assert_eq!(st.dense_solved as usize, c.qps);
        assert!(c.vs_clarabel <= 1e-6, "{c:?}");
        assert!(c.vs_exact <= 1e-8, "{c:?}");
        assert!(c.violation <= 1e-8, "{c:?}");
    }
}

/// Every warm-start mode gives the same closed loop (to the solver tolerance), and the mean
/// dense iterations per step are the published ones (docs/performance.md, `IpmSettings::
/// warm_floor`): the loop is deterministic, so each mean is pinned to ±0.3 iteration of its
/// measurement — cold 10.09 / 14.21, primal-only 10.14 / 10.11, primal–dual 6.47 / 6.13 at
/// (10,5) / (20,10) — and primal–dual must take at most 0.7× the cold iterations (measured
/// 0.64× / 0.43×). A warm start that silently falls back to cold, or loses its duals, fails.
#[test]
fn warm_start_modes_agree() {
    const PINNED: [((usize, usize, f64), [f64; 3]); 2] = [
        ((10, 5, 1.0), [10.09, 10.14, 6.47]),
        ((20, 10, 0.1), [14.21, 10.11, 6.13]),
    ];
    for ((np, nc, dt), expected) in PINNED {
        let mut its = Vec::new();
        for warm in [WarmStart::Cold, WarmStart::Primal, WarmStart::PrimalDual] {
            let (it, c, st) = closed_loop(np, nc, dt, warm);
            assert_eq!(st.dense_fallbacks, 0, "{warm:?}");
            assert!(c.vs_exact <= 1e-8, "{warm:?} {c:?}");
            its.push(it);
        }
        eprintln!(
            "({np},{nc}) T={dt}: dense iterations per step [cold, primal, primal-dual] {its:.2?}"
        );
        for (got, want) in its.iter().zip(expected) {
            assert!(
                (got - want).abs() <= 0.3,
                "({np},{nc}): iterations per step {its:.2?}, expected {expected:?} ± 0.3"
            );
        }
        assert!(
            its[2] <= 0.7 * its[0],
            "({np},{nc}): primal–dual warm start {:.2} vs cold {:.2}",
            its[2],
            its[0]
        );
    }
}

/// The built-in scenarios in closed loop on the truth-model simulator, every LTV-MPC
/// configuration, with and without correction: each step's dense solution against tight
/// Clarabel on the same QP.
#[test]
fn every_scenario_cross_checks_against_clarabel() {
    use crate::correction::Calibration;
    use crate::node::runner::run_closed_loop;
    use crate::scenario::Scenario;
    use crate::supervisor::ControllerChoice;
    let clock = crate::runtime::wall_clock::MonotonicClock::default();
    let mut worst = Check::default();
    for name in ["case1", "two-turn", "case2", "dead-zone"] {
        let mut sc = Scenario::builtin(name).unwrap();
        sc.mpc.qp_solver = QpSolver::Dense;
        for ctrl in ControllerChoice::PAPER {
            for correction in [true, false] {
                start_log();
                let run =
                    run_closed_loop(&sc, ctrl, correction, &Calibration::paper_2024(), &clock)
                        .unwrap();
                let log = take_log();
                let c = check_log(&log);
                eprintln!(
                    "{name} {} corr={correction}: {} cycles, {} dense QPs, max |ΔU − Clarabel| {:.2e}, vs exact {:.2e}, violation {:.1e}",
                    ctrl.as_str(),
                    run.cycles,
                    c.qps,
                    c.vs_clarabel,
                    c.vs_exact,
                    c.violation
                );
                // every cycle solved by the fast path: no Clarabel fallback
                assert_eq!(c.qps, run.cycles, "{name}");
                worst.qps += c.qps;
                worst.vs_clarabel = worst.vs_clarabel.max(c.vs_clarabel);
                worst.vs_exact = worst.vs_exact.max(c.vs_exact);
                worst.violation = worst.violation.max(c.violation);
            }
        }
    }
    eprintln!("all scenarios: {worst:?}");
    // docs/performance.md publishes the measured 2916 QPs, 2.7e-8, 2.3e-9 and 5e-15
    assert_eq!(worst.qps, 2916, "{worst:?}");
    assert!(worst.vs_clarabel <= 1e-7, "{worst:?}");
    assert!(worst.vs_exact <= 1e-8, "{worst:?}");
    assert!(worst.violation <= 1e-12, "{worst:?}");
}

fn random_step(k: usize, dx: f64, dy: f64, dphi: f64, dul: f64, dur: f64, points: usize) {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, 1.0, 12.0);
    let c = MpcConfig {
        corridor_points: points,
        ..cfg(10, 5, WarmStart::Cold)
    };
    let mut m = mpc(&c, 1.0);
    let w = r.window(k, 10).unwrap();
    let p0 = w.poses[0];
    let state = Pose::new(p0.x_m + dx, p0.y_m + dy, p0.heading_rad + dphi);
    let u_prev = WheelSpeeds::new(
        (w.inputs[0].left_rad_s + dul).clamp(-5.0, 5.0),
        (w.inputs[0].right_rad_s + dur).clamp(-5.0, 5.0),
    );
    start_log();
    let out = m.step(&state, u_prev, &w);
    let log = take_log();
    assert_eq!(out.outcome, SolveOutcome::Solved);
    assert_eq!((m.stats().dense_solved, m.stats().dense_fallbacks), (1, 0));
    let ck = check_log(&log);
    assert_eq!(ck.qps, 1);
    assert!(ck.violation <= 1e-8, "{ck:?}");
    // Within 1e-8 of the certified optimum (its own certificate is 1e-8), or within what the
    // solution's own gap proves where a nearly degenerate row leaves it undecided; tight
    // Clarabel is itself up to ~1.5e-6 off on those (measured: k 45, dense 6.5e-8 from the
    // optimum, Clarabel 1.6e-6 from dense).
    assert!(ck.vs_exact <= 1e-8 + ck.bound.max(1e-8), "{ck:?}");
    assert!(ck.vs_clarabel <= 1e-6 + 2.0 * ck.bound, "{ck:?}");
    // the applied command is the plan's first move, inside the limits exactly
    let lim = limits();
    for (a, b) in [
        (out.command.left_rad_s, u_prev.left_rad_s),
        (out.command.right_rad_s, u_prev.right_rad_s),
    ] {
        assert!((a - b).abs() <= lim.du_max_rad_s + 1e-12);
        assert!(a.abs() <= lim.u_max_rad_s + 1e-12);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    /// Random feasible QPs of the problem's shape: poses and previous inputs around the
    /// reference anywhere on Case 1, lean and full corridor.
    #[test]
    fn dense_step_satisfies_bounds_and_matches_clarabel(
        k in 0usize..85,
        dx in -1.5f64..1.5, dy in -1.5f64..1.5, dphi in -0.6f64..0.6,
        dul in -2.0f64..2.0, dur in -2.0f64..2.0,
        full in proptest::bool::ANY,
    ) {
        random_step(k, dx, dy, dphi, dul, dur, if full { 9 } else { 3 });
    }
}

#[test]
fn non_optimal_dense_solves_fall_back_to_clarabel_and_are_counted() {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, 1.0, 12.0);
    let mut m = mpc(&cfg(10, 5, WarmStart::Cold), 1.0);
    assert_eq!(m.form(), QpForm::Condensed);
    let w = r.window(10, 10).unwrap();
    let p = w.poses[0];
    let s = Pose::new(p.x_m, p.y_m + 0.4, p.heading_rad);
    let out = m.step(&s, w.inputs[0], &w);
    assert_eq!(out.outcome, SolveOutcome::Solved);
    assert_eq!(
        out.solver_time,
        Duration::ZERO,
        "the dense path runs no clock"
    );
    assert!(out.iterations > 0);
    let plan = m.plan().unwrap().clone();
    // u_prev outside the rate-reachable range: infeasible; the dense path does not report
    // optimal, Clarabel re-solves and certifies infeasibility, the shifted plan is applied
    let out = m.step(&s, WheelSpeeds::new(9.0, 9.0), &r.window(11, 10).unwrap());
    assert_eq!(
        out.outcome,
        SolveOutcome::Fallback(SolveFailure::PrimalInfeasible),
        "{:?}",
        out.outcome
    );
    assert_eq!(out.command, WheelSpeeds::new(8.5, 8.5));
    assert!(out.solver_time > Duration::ZERO, "Clarabel ran");
    let st = m.stats();
    assert_eq!((st.dense_solved, st.dense_fallbacks, st.solved), (1, 1, 1));
    // a one-iteration budget cannot converge: Clarabel (same budget) fails too
    let mut tight = mpc(
        &MpcConfig {
            max_iter: 1,
            ..cfg(10, 5, WarmStart::Cold)
        },
        1.0,
    );
    let _ = plan;
    let out = tight.step(&s, w.inputs[0], &w);
    assert_eq!(
        out.outcome,
        SolveOutcome::Exhausted(SolveFailure::MaxIterations)
    );
    assert_eq!(tight.stats().dense_fallbacks, 1);
    // a dense budget too small but a Clarabel solve that succeeds: the step is Clarabel's
    let mut m2 = mpc(&cfg(10, 5, WarmStart::Cold), 1.0);
    if let Some(f) = m2.fast.as_mut() {
        f.set_settings(crate::control::dense::IpmSettings {
            max_iter: 2,
            ..crate::control::dense::IpmSettings::default()
        });
    }
    let out = m2.step(&s, w.inputs[0], &w);
    assert_eq!(out.outcome, SolveOutcome::Solved);
    assert!(out.solver_time > Duration::ZERO);
    let st = m2.stats();
    assert_eq!((st.dense_solved, st.dense_fallbacks, st.solved), (0, 1, 1));
    // same answer as a pure dense solve
    let mut m3 = mpc(&cfg(10, 5, WarmStart::Cold), 1.0);
    let o3 = m3.step(&s, w.inputs[0], &w);
    assert!((o3.command.left_rad_s - out.command.left_rad_s).abs() < 1e-6);
    assert!((o3.command.right_rad_s - out.command.right_rad_s).abs() < 1e-6);
}

/// The structured constraint operator reproduces the assembled A on real steps (lean and
/// full corridor, both horizons).
#[test]
fn structured_rows_match_the_assembled_constraints() {
    let v = vehicle();
    for (np, nc, points) in [(10, 5, 3), (10, 5, 9), (20, 10, 3), (7, 7, 6), (3, 1, 1)] {
        let r = EulerReference::case1(&v, 1.0, 1.0, 30.0);
        let c = MpcConfig {
            corridor_points: points,
            ..cfg(np, nc, WarmStart::Cold)
        };
        let mut m = mpc(&c, 1.0);
        for k in [0, 30, 38, 50] {
            let w = r.window(k, np).unwrap();
            let p = w.poses[0];
            let s = Pose::new(p.x_m + 0.2, p.y_m - 0.5, p.heading_rad + 0.1);
            assert!(m.step(&s, w.inputs[0], &w).outcome.is_solution());
            let Qp::Condensed(cq) = &m.qp else {
                panic!("condensed")
            };
            let err = m.fast.as_ref().unwrap().structure_error(cq);
            assert_eq!(err, 0.0, "({np},{nc}) points {points} k {k}");
            let (_, corr) = cq.corridor();
            assert!(corr.iter().any(|v| *v != 0.0));
        }
    }
}

#[test]
fn dense_solver_is_condensed_only_and_resets_warm_start() {
    let c = MpcConfig {
        qp_form: QpForm::Auto,
        ..cfg(40, 20, WarmStart::PrimalDual)
    };
    // Auto with the dense solver is always condensed (sparse is Clarabel-only)
    assert_eq!(mpc(&c, 0.1).form(), QpForm::Condensed);
    let bad = MpcConfig {
        qp_form: QpForm::Sparse,
        ..c
    };
    assert!(LtvMpc::new(vehicle(), &bad, limits(), Duration::from_millis(100)).is_err());
    // NaN input then recovery, and reset: no stale warm start breaks a solve
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, 1.0, 12.0);
    let mut m = mpc(&cfg(10, 5, WarmStart::PrimalDual), 1.0);
    let w = r.window(20, 10).unwrap();
    let good = Pose::new(w.poses[0].x_m, w.poses[0].y_m + 0.2, w.poses[0].heading_rad);
    assert_eq!(m.step(&good, w.inputs[0], &w).outcome, SolveOutcome::Solved);
    let nan = Pose::new(f64::NAN, 0.0, 0.0);
    assert!(matches!(
        m.step(&nan, w.inputs[0], &w).outcome,
        SolveOutcome::Fallback(_)
    ));
    assert_eq!(m.step(&good, w.inputs[0], &w).outcome, SolveOutcome::Solved);
    m.reset();
    assert_eq!(m.step(&good, w.inputs[0], &w).outcome, SolveOutcome::Solved);
    assert_eq!(m.stats().dense_fallbacks, 0);
}
