//! Tests of the LTV-MPC: zero-error behaviour, bounds (proptest), exactness against an
//! active-set reference, closed-loop convergence, the lean corridor and the failure path.

use super::*;
use crate::control::refgen::EulerReference;
use crate::control::testref::exact_solution;
use proptest::prelude::*;

fn vehicle() -> VehicleParams {
    VehicleParams::default()
}

/// The peers' limits: |ω| ≤ 5 rad/s (1.5 m/s), |Δω| ≤ 0.5 rad/s per control step at any T.
fn limits(_dt_s: f64) -> InputLimits {
    InputLimits::symmetric(5.0, 0.5, 1.0)
}

fn cfg(np: usize, nc: usize, form: QpForm) -> MpcConfig {
    MpcConfig {
        np,
        nc,
        qp_form: form,
        // these tests exercise the Clarabel path (the dense one: mpc_dense_tests.rs)
        qp_solver: QpSolver::Clarabel,
        // debug builds under a parallel test run are ~20x slower than release
        ..MpcConfig::default()
    }
}

fn mpc(c: &MpcConfig, dt_s: f64) -> LtvMpc {
    LtvMpc::new(vehicle(), c, limits(dt_s), Duration::from_secs_f64(dt_s)).unwrap()
}

/// Indices of the first move's two components in the decision vector.
fn first_move_idx(m: &LtvMpc) -> [usize; 2] {
    match m.form() {
        QpForm::Sparse => [3 * m.cfg.np, 3 * m.cfg.np + 1],
        _ => [0, 1],
    }
}

fn first_move_error(m: &LtvMpc) -> f64 {
    let (x, _, _) = m.last_solution().unwrap();
    let xe = exact_solution(m);
    first_move_idx(m)
        .iter()
        .map(|&i| (x[i] - xe[i]).abs())
        .fold(0.0, f64::max)
}

#[test]
fn zero_error_on_consistent_reference_gives_zero_move() {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, 1.0, 12.0);
    for form in [QpForm::Condensed, QpForm::Sparse] {
        // rate limit wide enough for the reference's own turn entry (0.6 rad/s)
        let lim = InputLimits::symmetric(5.0, 1.0, 1.0);
        let mut m = LtvMpc::new(v, &cfg(10, 5, form), lim, Duration::from_secs(1)).unwrap();
        for k in [0, 20, 30, 34, 40, 60, 80] {
            let w = r.window(k, 10).unwrap();
            let out = m.step(&w.poses[0], w.inputs[0], &w);
            assert_eq!(out.outcome, SolveOutcome::Solved, "{form:?} k={k}");
            let ur = w.inputs[1];
            assert!(
                (out.command.left_rad_s - ur.left_rad_s).abs() < 1e-7,
                "{form:?} k={k}"
            );
            assert!(
                (out.command.right_rad_s - ur.right_rad_s).abs() < 1e-7,
                "{form:?} k={k}"
            );
            assert!(
                out.slack.abs() < 1e-6,
                "slack {:e} it {}",
                out.slack,
                out.iterations
            );
            for (j, p) in out.predicted.iter().enumerate() {
                assert!(
                    p.distance_to(&w.poses[j + 1]) < 1e-7,
                    "{form:?} k={k} j={j}"
                );
            }
            let (x, _, _) = m.last_solution().unwrap();
            let du = match form {
                QpForm::Sparse => x[30..40].to_vec(),
                _ => x[..10].to_vec(),
            };
            assert!(du.iter().all(|d| d.abs() < 1e-7), "{form:?} k={k}: {du:?}");
            assert!(out.iterations > 0 && out.solver_time > Duration::ZERO);
        }
    }
}

fn check_bounds(form: QpForm, k: usize, dx: f64, dy: f64, dphi: f64, dul: f64, dur: f64) {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, 1.0, 12.0);
    let c = MpcConfig {
        corridor_points: 9,
        ..cfg(10, 5, form)
    };
    let mut m = mpc(&c, 1.0);
    let lim = limits(1.0);
    let w = r.window(k, 10).unwrap();
    let p0 = w.poses[0];
    let state = Pose::new(p0.x_m + dx, p0.y_m + dy, p0.heading_rad + dphi);
    let u_prev = WheelSpeeds::new(
        (w.inputs[0].left_rad_s + dul).clamp(-5.0, 5.0),
        (w.inputs[0].right_rad_s + dur).clamp(-5.0, 5.0),
    );
    let out = m.step(&state, u_prev, &w);
    assert!(out.outcome.is_solution(), "{:?}", out.outcome);
    let plan = m.plan().unwrap();
    let tol = 1e-6;
    let mut prev = u_prev;
    for u in &plan.inputs {
        for (a, b) in [
            (u.left_rad_s, prev.left_rad_s),
            (u.right_rad_s, prev.right_rad_s),
        ] {
            assert!(
                a >= lim.u_min_rad_s - tol && a <= lim.u_max_rad_s + tol,
                "abs {a}"
            );
            assert!((a - b).abs() <= lim.du_max_rad_s + tol, "rate {a} vs {b}");
        }
        prev = *u;
    }
    assert!(plan.slack_m >= -tol && plan.slack_m <= c.slack_max_m + tol);
    for &j in m.corridor_steps() {
        let (_, lat) = out.predicted[j - 1].along_cross_error(&w.poses[j]);
        assert!(
            lat.abs() <= c.corridor_m + plan.slack_m + tol,
            "j={j} lat={lat}"
        );
    }
    // the applied command is the plan's first move, inside the limits exactly
    assert!((out.command.left_rad_s - u_prev.left_rad_s).abs() <= lim.du_max_rad_s + 1e-12);
    assert!((out.command.right_rad_s - u_prev.right_rad_s).abs() <= lim.du_max_rad_s + 1e-12);
    assert!((out.command.left_rad_s - plan.inputs[0].left_rad_s).abs() < tol);
    assert!(first_move_error(&m) < 1e-6);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    #[test]
    fn solution_satisfies_every_bound(
        k in 0usize..85,
        dx in -1.5f64..1.5, dy in -1.5f64..1.5, dphi in -0.6f64..0.6,
        dul in -2.0f64..2.0, dur in -2.0f64..2.0,
        sparse in proptest::bool::ANY,
    ) {
        let form = if sparse { QpForm::Sparse } else { QpForm::Condensed };
        check_bounds(form, k, dx, dy, dphi, dul, dur);
    }
}

/// Closed loop on an Euler plant whose track speeds are off by a few per cent, from an
/// offset outside the corridor; returns the worst first-move error and the mean iterations.
fn closed_loop_exactness(
    np: usize,
    nc: usize,
    dt_s: f64,
    form: QpForm,
    steps: usize,
) -> (f64, f64) {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, dt_s, 2.0 * np as f64 * dt_s);
    let mut m = mpc(&cfg(np, nc, form), dt_s);
    let plant = VehicleParams {
        wheel_radius_m: 0.3 * 0.97,
        ..v
    };
    let mut x = Pose::new(-0.3, 0.8, 0.1);
    let mut u = r.inputs_ext[0];
    let (mut worst, mut iters) = (0.0f64, 0.0);
    // through the turn entry and into the arc (all of it at T = 1 s)
    let k_end = (r.len() - np - 1).min((60.0 / dt_s) as usize);
    let stride = k_end / steps;
    let mut n = 0;
    for k in 0..k_end {
        let w = r.window(k, np).unwrap();
        let out = m.step(&x, u, &w);
        assert!(out.outcome.is_solution(), "k={k} {:?}", out.outcome);
        if k % stride.max(1) == 0 {
            worst = worst.max(first_move_error(&m));
            iters += out.iterations as f64;
            n += 1;
        }
        u = out.command;
        x = plant.euler_step(x, u, dt_s);
    }
    (worst, iters / n as f64)
}

#[test]
fn first_move_matches_exact_reference() {
    for (np, nc, dt, form) in [
        (10, 5, 1.0, QpForm::Condensed),
        (10, 5, 1.0, QpForm::Sparse),
        (20, 10, 0.1, QpForm::Condensed),
        (20, 10, 0.1, QpForm::Sparse),
    ] {
        let (err, it) = closed_loop_exactness(np, nc, dt, form, 40);
        eprintln!("({np},{nc}) T={dt} {form:?}: first-move error {err:.2e}, {it:.1} iterations");
        assert!(err < 1e-6, "({np},{nc}) {form:?}: {err:e}");
    }
}

#[test]
fn condensed_and_sparse_agree() {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, 1.0, 12.0);
    let mut a = mpc(&cfg(10, 5, QpForm::Condensed), 1.0);
    let mut b = mpc(&cfg(10, 5, QpForm::Sparse), 1.0);
    for k in (0..85).step_by(7) {
        let w = r.window(k, 10).unwrap();
        let p = w.poses[0];
        let s = Pose::new(p.x_m + 0.4, p.y_m - 0.7, p.heading_rad + 0.2);
        let u = WheelSpeeds::new(2.0, 4.0);
        let (oa, ob) = (a.step(&s, u, &w), b.step(&s, u, &w));
        assert!(
            (oa.command.left_rad_s - ob.command.left_rad_s).abs() < 1e-6,
            "k={k}"
        );
        assert!(
            (oa.command.right_rad_s - ob.command.right_rad_s).abs() < 1e-6,
            "k={k}"
        );
        assert!((oa.slack - ob.slack).abs() < 1e-6);
        for (pa, pb) in oa.predicted.iter().zip(&ob.predicted) {
            assert!(pa.distance_to(pb) < 1e-5);
        }
    }
}

fn closed_loop_deviation(c: &MpcConfig, dt_s: f64) -> Vec<f64> {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, dt_s, 2.0 * c.np as f64 * dt_s);
    let mut m = mpc(c, dt_s);
    let p0 = r.poses[0];
    let mut x = Pose::new(p0.x_m - 0.3, p0.y_m + 0.5, p0.heading_rad - 0.1);
    let mut u = r.inputs_ext[0];
    let mut dev = Vec::new();
    for k in 0..r.len() - c.np - 1 {
        let w = r.window(k, c.np).unwrap();
        let out = m.step(&x, u, &w);
        assert!(
            out.outcome.is_solution(),
            "k={k} {:?} it={} t={:?}",
            out.outcome,
            out.iterations,
            out.solver_time
        );
        u = out.command;
        x = v.euler_step(x, u, dt_s);
        dev.push(x.distance_to(&r.poses[k + 1]));
    }
    dev
}

#[test]
fn closed_loop_converges_from_an_offset() {
    for lin in [Linearisation::Ltv, Linearisation::Frozen] {
        let c = MpcConfig {
            linearisation: lin,
            ..cfg(10, 5, QpForm::Auto)
        };
        let dev = closed_loop_deviation(&c, 1.0);
        // straight lane: converged before the turn comes into view (step 24)
        assert!(dev[19] < 1e-3, "{lin:?}: {}", dev[19]);
        // back on the lane after the 180° turn
        let last = *dev.last().unwrap();
        assert!(last < 1e-3, "{lin:?}: {last}");
        let worst_after_start = dev[10..].iter().cloned().fold(0.0, f64::max);
        assert!(worst_after_start < 0.6, "{lin:?}: {worst_after_start}");
    }
    let c = cfg(20, 10, QpForm::Auto);
    let dev = closed_loop_deviation(&c, 0.1);
    assert!(
        *dev.last().unwrap() < 1e-3 && dev[300] < 1e-3,
        "{} {}",
        dev[300],
        dev.last().unwrap()
    );
}

#[test]
fn failures_fall_back_on_the_shifted_plan_then_decelerate() {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, 1.0, 12.0);
    for form in [QpForm::Condensed, QpForm::Sparse] {
        let mut m = mpc(&cfg(10, 5, form), 1.0);
        let w = r.window(30, 10).unwrap();
        let p = w.poses[0];
        let good = Pose::new(p.x_m, p.y_m + 0.3, p.heading_rad);
        let out = m.step(&good, w.inputs[0], &w);
        assert_eq!(out.outcome, SolveOutcome::Solved);
        let plan = m.plan().unwrap().clone();
        let mut u = out.command;
        let nan = Pose::new(f64::NAN, 0.0, 0.0);
        for i in 1..=3 {
            let w = r.window(30 + i, 10).unwrap();
            let f = m.step(&nan, u, &w);
            assert_eq!(
                f.outcome,
                SolveOutcome::Fallback(SolveFailure::InvalidInput(InputFault::NonFiniteState))
            );
            assert_eq!(f.consecutive_failures, i as u32);
            assert_eq!(f.command, plan.inputs[i], "shifted plan move {i}");
            assert_eq!(f.predicted, plan.predicted[i..].to_vec());
            assert_eq!(f.slack, plan.slack_m);
            u = f.command;
        }
        // K = 3 failures bridged; the 4th is exhausted: decelerate by du_max per step
        let mut prev = u;
        for i in 4..20 {
            let w = r.window(30, 10).unwrap();
            let f = m.step(&nan, prev, &w);
            assert!(
                matches!(f.outcome, SolveOutcome::Exhausted(_)),
                "{:?}",
                f.outcome
            );
            assert_eq!(f.consecutive_failures, i);
            assert!(f.predicted.is_empty());
            for (a, b) in [
                (f.command.left_rad_s, prev.left_rad_s),
                (f.command.right_rad_s, prev.right_rad_s),
            ] {
                assert!(a.abs() <= b.abs() && (b - a).abs() <= 0.5 + 1e-12);
                assert!(
                    a == 0.0 || (b - a).abs() > 0.5 - 1e-12,
                    "full-rate deceleration"
                );
            }
            prev = f.command;
        }
        assert_eq!(prev, WheelSpeeds::ZERO);
        // a good cycle recovers
        let out = m.step(&good, prev, &w);
        assert_eq!(out.outcome, SolveOutcome::Solved);
        assert_eq!(out.consecutive_failures, 0);
        // too short a window, and no plan after reset: exhausted at once
        m.reset();
        let short = ReferenceWindow {
            poses: &r.poses[..5],
            inputs: &r.inputs_ext[..5],
        };
        let f = m.step(&good, WheelSpeeds::new(1.0, -0.2), &short);
        assert_eq!(
            f.outcome,
            SolveOutcome::Exhausted(SolveFailure::InvalidInput(InputFault::WindowTooShort {
                poses: 5,
                inputs: 5,
                required: 11
            }))
        );
        assert_eq!(f.command, WheelSpeeds::new(0.5, 0.0));
        let s = m.stats();
        assert_eq!((s.fallbacks, s.exhausted, s.solved), (3, 17, 2));
    }
}

#[test]
fn solver_failure_statuses_take_the_failure_path() {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, 1.0, 12.0);
    let mut m = mpc(&cfg(10, 5, QpForm::Condensed), 1.0);
    let w = r.window(10, 10).unwrap();
    let p = w.poses[0];
    let s = Pose::new(p.x_m, p.y_m + 0.4, p.heading_rad);
    assert!(m.step(&s, w.inputs[0], &w).outcome.is_solution());
    let plan = m.plan().unwrap().clone();
    // one interior-point iteration cannot converge
    if let Some(solver) = m.solver.as_mut() {
        let st = solver_settings(1);
        solver.update_settings(st).unwrap();
    }
    let out = m.step(&s, plan.inputs[0], &r.window(11, 10).unwrap());
    assert_eq!(
        out.outcome,
        SolveOutcome::Fallback(SolveFailure::MaxIterations)
    );
    assert_eq!(out.iterations, 1);
    assert_eq!(out.command, plan.inputs[1]);
    // u_prev outside the rate-reachable range: infeasible QP
    if let Some(solver) = m.solver.as_mut() {
        solver.update_settings(solver_settings(50)).unwrap();
    }
    let out = m.step(&s, WheelSpeeds::new(9.0, 9.0), &r.window(12, 10).unwrap());
    assert_eq!(
        out.outcome,
        SolveOutcome::Fallback(SolveFailure::PrimalInfeasible),
        "{:?}",
        out.outcome
    );
    // the fallback is clamped relative to the real u_prev (9 → 5 range, 8.5 at most)
    assert_eq!(out.command, WheelSpeeds::new(8.5, 8.5));
    assert_eq!(
        failure_of(SolverStatus::MaxTime),
        Some(SolveFailure::MaxTime)
    );
    assert_eq!(failure_of(SolverStatus::AlmostSolved), None);
    assert_eq!(
        failure_of(SolverStatus::InsufficientProgress),
        Some(SolveFailure::InsufficientProgress)
    );
}

#[test]
fn zero_k_exhausts_immediately_and_nan_u_prev_uses_last_command() {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, 1.0, 12.0);
    let c = MpcConfig {
        max_consecutive_failures: 0,
        ..cfg(10, 5, QpForm::Auto)
    };
    let mut m = mpc(&c, 1.0);
    let w = r.window(5, 10).unwrap();
    let out = m.step(&w.poses[0], w.inputs[0], &w);
    assert!(out.outcome.is_solution());
    let f = m.step(&w.poses[0], WheelSpeeds::new(f64::NAN, 1.0), &w);
    assert_eq!(
        f.outcome,
        SolveOutcome::Exhausted(SolveFailure::InvalidInput(
            InputFault::NonFinitePreviousInput
        ))
    );
    let expect = |x: f64| x - x.clamp(-0.5, 0.5);
    assert_eq!(
        f.command,
        WheelSpeeds::new(
            expect(out.command.left_rad_s),
            expect(out.command.right_rad_s)
        )
    );
    let far = Pose::new(1e6, 0.0, 0.0);
    let f = m.step(&far, out.command, &w);
    assert_eq!(
        f.outcome,
        SolveOutcome::Exhausted(SolveFailure::InvalidInput(
            InputFault::StateFarFromReference
        ))
    );
    // absurd but finite previous input: rejected or infeasible, never a panic
    let f = m.step(&w.poses[0], WheelSpeeds::new(1e308, -1e308), &w);
    assert!(
        matches!(f.outcome, SolveOutcome::Exhausted(_)),
        "{:?}",
        f.outcome
    );
    assert!(f.command.is_finite());
    let mut bad_ref = r.poses[5..16].to_vec();
    bad_ref[7].heading_rad = f64::INFINITY;
    let wb = ReferenceWindow {
        poses: &bad_ref,
        inputs: w.inputs,
    };
    let f = m.step(&w.poses[0], out.command, &wb);
    assert_eq!(
        f.outcome.failure(),
        Some(SolveFailure::InvalidInput(InputFault::NonFiniteReference {
            index: 7
        }))
    );
}

/// Lean corridor against the full one (every step 2..=Np), in closed loop from offsets
/// that make the corridor bind, at T = 1 s (10,5) and T = 0.1 s (20,10): the lateral
/// deviation actually driven differs by millimetres.
#[test]
fn lean_corridor_effect_is_small() {
    let v = vehicle();
    for (np, nc, dt) in [(10, 5, 1.0), (20, 10, 0.1)] {
        let r = EulerReference::case1(&v, 1.0, dt, 2.0 * np as f64 * dt);
        for (dy, dphi) in [(0.55, 0.15), (0.9, 0.0), (-0.5, -0.25), (0.3, 0.35)] {
            let mut res = Vec::new();
            for points in [np - 1, 3, 0] {
                let c = MpcConfig {
                    corridor_points: points,
                    ..cfg(np, nc, QpForm::Condensed)
                };
                let mut m = mpc(&c, dt);
                let mut x = Pose::new(0.0, dy, dphi);
                let mut u = r.inputs_ext[0];
                let (mut lat_max, mut m_max) = (0.0f64, 0.0f64);
                for k in 0..(15.0 / dt) as usize {
                    let w = r.window(k, np).unwrap();
                    let out = m.step(&x, u, &w);
                    assert!(out.outcome.is_solution());
                    m_max = m_max.max(out.slack);
                    u = out.command;
                    x = v.euler_step(x, u, dt);
                    lat_max = lat_max.max(x.along_cross_error(&r.poses[k + 1]).1.abs());
                }
                res.push((lat_max, m_max));
            }
            eprintln!(
                "({np},{nc}) dy={dy} dphi={dphi}: full corridor max|e_lat| {:.4} (max M {:.4}), lean {:.4} (max M {:.4}), none {:.4}",
                res[0].0, res[0].1, res[1].0, res[1].1, res[2].0
            );
            assert!((res[0].0 - res[1].0).abs() < 0.02, "{res:?}");
        }
    }
}

#[test]
fn controller_is_send_and_named() {
    fn is_send<T: Send>(_: &T) {}
    let m = mpc(&cfg(10, 5, QpForm::Auto), 1.0);
    is_send(&m);
    assert_eq!(m.name(), "ltv-mpc");
    assert_eq!(m.form(), QpForm::Condensed);
    let m = mpc(&cfg(40, 20, QpForm::Auto), 0.1);
    assert_eq!(m.form(), QpForm::Sparse);
    let err = LtvMpc::new(
        vehicle(),
        &cfg(10, 5, QpForm::Auto),
        limits(1.0),
        Duration::ZERO,
    )
    .unwrap_err();
    assert!(err.to_string().contains("control period"), "{err}");
}
