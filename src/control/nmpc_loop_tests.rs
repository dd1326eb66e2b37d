//! Closed-loop and robustness tests of the NMPC controllers: tracking on the nominal model,
//! comparison with the LTV-MPC through turns, shooting forms, bounds (proptest) and the
//! failure path.

use super::tests::{Nlp, limits, mpc_cfg, nmpc, offset, rti, vehicle};
use super::*;
use crate::control::refgen::EulerReference;
use crate::control::{InputFault, LtvMpc, corridor_steps};
use crate::model::wrap_angle;
use proptest::prelude::*;

/// Closed loop on an Euler plant (`plant` may differ from the controller's model);
/// returns the deviation from the reference after every step.
fn closed_loop(
    ctrl: &mut dyn Controller,
    np: usize,
    plant: VehicleParams,
    start: (f64, f64, f64),
) -> Vec<f64> {
    closed_loop_from(ctrl, np, plant, 0, start)
}

/// As `closed_loop`, starting at reference step `k0`.
fn closed_loop_from(
    ctrl: &mut dyn Controller,
    np: usize,
    plant: VehicleParams,
    k0: usize,
    start: (f64, f64, f64),
) -> Vec<f64> {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, 1.0, 2.0 * np as f64);
    let mut x = offset(r.poses[k0], start.0, start.1, start.2);
    let mut u = r.inputs_ext[k0];
    let mut dev = Vec::new();
    for k in k0..r.len() - np - 1 {
        let w = r.window(k, np).unwrap();
        let out = ctrl.step(&x, u, &w);
        assert!(
            out.outcome.is_solution(),
            "{} k={k} {:?}",
            ctrl.name(),
            out.outcome
        );
        u = out.command;
        x = plant.euler_step(x, u, 1.0);
        dev.push(x.distance_to(&r.poses[k + 1]));
    }
    dev
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|d| d * d).sum::<f64>() / v.len() as f64).sqrt()
}

fn max(v: &[f64]) -> f64 {
    v.iter().cloned().fold(0.0, f64::max)
}

#[test]
fn rti_and_nmpc_track_case1_in_closed_loop() {
    let v = vehicle();
    let c = mpc_cfg(10, 5);
    let lim = limits(1.0);
    let start = (0.1, -0.1, 0.05);
    let mut l = LtvMpc::new(v, &c, lim, Duration::from_secs(1)).unwrap();
    let d_ltv = closed_loop(&mut l, 10, v, start);
    for s in [Shooting::Single, Shooting::Multiple] {
        let d_rti = closed_loop(&mut rti(&c, s, lim, 1.0), 10, v, start);
        let d_nmpc = closed_loop(&mut nmpc(&c, s, lim, 1.0), 10, v, start);
        eprintln!(
            "{s:?} Case 1 nominal, start 0.14 m off: max/RMS dev LTV {:.4}/{:.4}, RTI {:.4}/{:.4}, NMPC {:.4}/{:.4} m",
            max(&d_ltv),
            rms(&d_ltv),
            max(&d_rti),
            rms(&d_rti),
            max(&d_nmpc),
            rms(&d_nmpc)
        );
        assert!(max(&d_rti) < 0.2, "RTI max deviation {}", max(&d_rti));
        assert!(max(&d_nmpc) < 0.2);
        assert!(*d_rti.last().unwrap() < 1e-3 && *d_nmpc.last().unwrap() < 1e-3);
    }
}

#[test]
fn agrees_with_ltv_on_the_lane_and_is_at_least_as_good_in_the_turn() {
    let v = vehicle();
    let c = mpc_cfg(10, 5);
    let lim = limits(1.0);
    // The plant is the nominal model, so only the linearisation differs. On the lane it is
    // exact at zero error: the closed loops differ by a term quadratic in the offset.
    let mut gaps = Vec::new();
    for scale in [1.0, 0.1] {
        let start = (-0.3 * scale, 0.5 * scale, -0.1 * scale);
        let mut l = LtvMpc::new(v, &c, lim, Duration::from_secs(1)).unwrap();
        let d_ltv = closed_loop(&mut l, 10, v, start);
        let d_nmpc = closed_loop(&mut nmpc(&c, Shooting::Auto, lim, 1.0), 10, v, start);
        // straight lane before the turn comes into view (steps 0..23)
        let gap = d_ltv[..20]
            .iter()
            .zip(&d_nmpc[..20])
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        eprintln!(
            "lane, start offset {:.3} m: max |dev LTV - dev NMPC| {gap:.2e} m",
            0.583 * scale
        );
        gaps.push(gap);
    }
    assert!(gaps[0] < 0.03, "{gaps:?}");
    assert!(gaps[1] < 0.02 * gaps[0], "not quadratic: {gaps:?}");
    // Along the LTV-MPC's closed loop through the turn (disturbed before and in it), the
    // NMPC's plan is never worse on the true model's horizon cost than the LTV plan.
    let r = EulerReference::case1(&v, 1.0, 1.0, 20.0);
    let mut ratios = Vec::new();
    for (k0, start) in [
        (30, (-0.3, 0.5, -0.1)),
        (40, (0.4, -0.4, 0.2)),
        (45, (-0.5, 0.3, 0.3)),
    ] {
        let mut l = LtvMpc::new(v, &c, lim, Duration::from_secs(1)).unwrap();
        let mut n = nmpc(&c, Shooting::Auto, lim, 1.0);
        let mut x = offset(r.poses[k0], start.0, start.1, start.2);
        let mut u = r.inputs_ext[k0];
        for k in k0..k0 + 15 {
            let w = r.window(k, 10).unwrap();
            let a = l.step(&x, u, &w);
            assert_eq!(n.step(&x, u, &w).outcome, SolveOutcome::Solved);
            let nlp = Nlp {
                c: c.clone(),
                w,
                state: x,
                u_prev: u,
                dt_s: 1.0,
            };
            // true-model cost of a plan, with the slack it needs on the true model
            let true_cost = |p: &Plan| {
                let du = nlp.moves(p);
                let m = nlp
                    .lateral(&du)
                    .iter()
                    .map(|l| l.abs() - c.corridor_m)
                    .fold(0.0, f64::max);
                nlp.cost(&du, m.max(p.slack_m))
            };
            let (ja, jb) = (true_cost(l.plan().unwrap()), true_cost(n.plan().unwrap()));
            assert!(
                jb <= ja * (1.0 + 1e-9) + 1e-9,
                "k={k}: NMPC {jb} > LTV {ja}"
            );
            if ja > 1e-3 {
                ratios.push(jb / ja);
            }
            u = a.command;
            x = v.euler_step(x, u, 1.0);
        }
    }
    let worst = ratios.iter().cloned().fold(0.0, f64::max);
    let best = ratios.iter().cloned().fold(f64::INFINITY, f64::min);
    eprintln!(
        "turn: true-model horizon cost NMPC/LTV over {} cycles: {best:.3}..{worst:.3}",
        ratios.len()
    );
    // closed loop through a tight (3 m) turn whose entry the rate limit cannot follow
    let tight = EulerReference::straight_then_arc(&v, 15.0, 3.0, 1.0, 1.0, 0.0, 60);
    let run = |ctrl: &mut dyn Controller| {
        let mut x = tight.poses[5];
        let mut u = tight.inputs_ext[5];
        let (mut lat, mut cost) = (Vec::new(), 0.0);
        for k in 5..40 {
            let out = ctrl.step(&x, u, &tight.window(k, 10).unwrap());
            assert!(out.outcome.is_solution());
            u = out.command;
            x = v.euler_step(x, u, 1.0);
            let p = tight.poses[k + 1];
            let e = [
                x.x_m - p.x_m,
                x.y_m - p.y_m,
                wrap_angle(x.heading_rad - p.heading_rad),
            ];
            cost += (0..3).map(|i| c.q[i] * e[i] * e[i]).sum::<f64>();
            lat.push(x.along_cross_error(&p).1);
        }
        (rms(&lat), cost)
    };
    let (lat_ltv, q_ltv) = run(&mut LtvMpc::new(v, &c, lim, Duration::from_secs(1)).unwrap());
    let (lat_nmpc, q_nmpc) = run(&mut nmpc(&c, Shooting::Auto, lim, 1.0));
    eprintln!(
        "3 m turn closed loop: lateral RMS LTV {lat_ltv:.4} NMPC {lat_nmpc:.4} m; Q-cost LTV {q_ltv:.3} NMPC {q_nmpc:.3}"
    );
    assert!(lat_nmpc <= lat_ltv && q_nmpc <= q_ltv);
}

#[test]
fn single_and_multiple_shooting_agree() {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, 1.0, 12.0);
    let c = mpc_cfg(10, 5);
    let lim = limits(1.0);
    let mut a = nmpc(&c, Shooting::Single, lim, 1.0);
    let mut b = nmpc(&c, Shooting::Multiple, lim, 1.0);
    let mut ra = rti(&c, Shooting::Single, lim, 1.0);
    let mut rb = rti(&c, Shooting::Multiple, lim, 1.0);
    let (mut its_a, mut its_b) = (0, 0);
    for k in (0..85).step_by(6) {
        let w = r.window(k, 10).unwrap();
        let s = offset(w.poses[0], 0.4, -0.7, 0.2);
        let u = WheelSpeeds::new(2.0, 4.0);
        for (x, y) in [
            (&mut a as &mut dyn Controller, &mut b as &mut dyn Controller),
            (&mut ra, &mut rb),
        ] {
            x.reset();
            y.reset();
            let (ox, oy) = (x.step(&s, u, &w), y.step(&s, u, &w));
            assert!(
                (ox.command.left_rad_s - oy.command.left_rad_s).abs() < 1e-6,
                "{} k={k}",
                x.name()
            );
            assert!(
                (ox.command.right_rad_s - oy.command.right_rad_s).abs() < 1e-6,
                "{} k={k}",
                x.name()
            );
            assert!((ox.slack - oy.slack).abs() < 1e-6);
            for (p, q) in ox.predicted.iter().zip(&oy.predicted) {
                assert!(p.distance_to(q) < 1e-5);
            }
        }
        its_a += a.last_report().unwrap().sqp_iterations;
        its_b += b.last_report().unwrap().sqp_iterations;
    }
    eprintln!("SQP iterations over 15 cold starts: single {its_a}, multiple {its_b}");
}

/// `corridor`: also check the predicted poses against the corridor. They are the nonlinear
/// rollout of the returned inputs, which in multiple shooting differs from the node states the
/// corridor rows constrain by the defects the SQP left within its step tolerance; those are
/// stated in its report and allowed for.
fn check_bounds<C: HasPlan>(ctrl: &mut C, c: &MpcConfig, k: usize, d: [f64; 5], corridor: bool) {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, 1.0, 12.0);
    let lim = limits(1.0);
    let w = r.window(k, c.np).unwrap();
    let state = offset(w.poses[0], d[0], d[1], d[2]);
    let u_prev = WheelSpeeds::new(
        (w.inputs[0].left_rad_s + d[3]).clamp(-5.0, 5.0),
        (w.inputs[0].right_rad_s + d[4]).clamp(-5.0, 5.0),
    );
    let out = ctrl.step(&state, u_prev, &w);
    assert!(out.outcome.is_solution(), "{:?}", out.outcome);
    for (a, b) in [
        (out.command.left_rad_s, u_prev.left_rad_s),
        (out.command.right_rad_s, u_prev.right_rad_s),
    ] {
        assert!(a >= lim.u_min_rad_s && a <= lim.u_max_rad_s, "abs {a}");
        assert!((a - b).abs() <= lim.du_max_rad_s + 1e-12, "rate {a} vs {b}");
    }
    assert!(out.slack >= -1e-9 && out.slack <= c.slack_max_m + 1e-9);
    if corridor {
        let tol = 1e-6 + ctrl.violation();
        for &j in &corridor_steps(c.np, c.corridor_points) {
            let (_, lat) = out.predicted[j - 1].along_cross_error(&w.poses[j]);
            assert!(
                lat.abs() <= c.corridor_m + out.slack + tol,
                "j={j} lat={lat} M={}",
                out.slack
            );
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(40))]
    #[test]
    fn every_returned_command_is_within_the_bounds(
        k in 0usize..85,
        dx in -1.5f64..1.5, dy in -1.5f64..1.5, dphi in -0.6f64..0.6,
        dul in -2.0f64..2.0, dur in -2.0f64..2.0,
        multiple in proptest::bool::ANY,
    ) {
        let c = MpcConfig { corridor_points: 9, ..mpc_cfg(10, 5) };
        let s = if multiple { Shooting::Multiple } else { Shooting::Single };
        let d = [dx, dy, dphi, dul, dur];
        let mut n = nmpc(&c, s, limits(1.0), 1.0);
        check_bounds(&mut n, &c, k, d, true);
        let plan = n.plan().unwrap();
        let lim = limits(1.0);
        for u in &plan.inputs {
            for x in [u.left_rad_s, u.right_rad_s] {
                prop_assert!(x >= lim.u_min_rad_s - 1e-7 && x <= lim.u_max_rad_s + 1e-7);
            }
        }
        for pair in plan.inputs.windows(2) {
            prop_assert!((pair[1].left_rad_s - pair[0].left_rad_s).abs() <= lim.du_max_rad_s + 1e-7);
            prop_assert!((pair[1].right_rad_s - pair[0].right_rad_s).abs() <= lim.du_max_rad_s + 1e-7);
        }
        let mut r = rti(&c, s, limits(1.0), 1.0);
        check_bounds(&mut r, &c, k, d, false);
    }
}

trait HasPlan: Controller {
    fn plan_now(&self) -> Plan;
    /// Corridor excess + defects the SQP left at its returned point.
    fn violation(&self) -> f64;
}

impl HasPlan for Nmpc {
    fn plan_now(&self) -> Plan {
        self.plan().unwrap().clone()
    }
    fn violation(&self) -> f64 {
        self.last_report().map_or(0.0, |r| r.violation)
    }
}

impl HasPlan for NmpcRti {
    fn plan_now(&self) -> Plan {
        self.plan().unwrap().clone()
    }
    fn violation(&self) -> f64 {
        self.last_report().map_or(0.0, |r| r.violation)
    }
}

fn failure_path<C: HasPlan>(ctrl: &mut C) {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, 1.0, 12.0);
    let w = r.window(30, 10).unwrap();
    let good = offset(w.poses[0], 0.0, 0.3, 0.0);
    let out = ctrl.step(&good, w.inputs[0], &w);
    assert_eq!(out.outcome, SolveOutcome::Solved);
    let plan = ctrl.plan_now();
    let mut u = out.command;
    let nan = Pose::new(f64::NAN, 0.0, 0.0);
    for i in 1..=3 {
        let w = r.window(30 + i, 10).unwrap();
        let f = ctrl.step(&nan, u, &w);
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
        let f = ctrl.step(&nan, prev, &w);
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
    // a good cycle recovers (from standstill: the warm start is projected onto the rates)
    let out = ctrl.step(&good, prev, &w);
    assert!(out.outcome.is_solution(), "{:?}", out.outcome);
    assert_eq!(out.consecutive_failures, 0);
    assert!(out.command.left_rad_s.abs() <= 0.5 + 1e-12);
    // too short a window, and no plan after reset: exhausted at once
    ctrl.reset();
    let short = ReferenceWindow {
        poses: &r.poses[..5],
        inputs: &r.inputs_ext[..5],
    };
    let f = ctrl.step(&good, WheelSpeeds::new(1.0, -0.2), &short);
    assert_eq!(
        f.outcome,
        SolveOutcome::Exhausted(SolveFailure::InvalidInput(InputFault::WindowTooShort {
            poses: 5,
            inputs: 5,
            required: 11
        }))
    );
    assert_eq!(f.command, WheelSpeeds::new(0.5, 0.0));
}

#[test]
fn failures_fall_back_on_the_shifted_plan_then_decelerate() {
    let c = mpc_cfg(10, 5);
    for s in [Shooting::Single, Shooting::Multiple] {
        let mut n = nmpc(&c, s, limits(1.0), 1.0);
        failure_path(&mut n);
        let st = n.stats();
        assert_eq!(
            (st.fallbacks, st.exhausted, st.solved + st.reduced_accuracy),
            (3, 17, 2)
        );
        assert_eq!(st.invalid_inputs, 20);
        let mut r = rti(&c, s, limits(1.0), 1.0);
        failure_path(&mut r);
        assert_eq!((r.stats().fallbacks, r.stats().exhausted), (3, 17));
    }
}

#[test]
fn solver_failures_take_the_failure_path() {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, 1.0, 12.0);
    let c = mpc_cfg(10, 5);
    for s in [Shooting::Single, Shooting::Multiple] {
        let mut m = nmpc(&c, s, limits(1.0), 1.0);
        let w = r.window(10, 10).unwrap();
        let st = offset(w.poses[0], 0.0, 0.4, 0.0);
        assert!(m.step(&st, w.inputs[0], &w).outcome.is_solution());
        let plan = m.plan().unwrap().clone();
        // one interior-point iteration cannot converge: the first QP fails
        m.0.core.solver.set_max_iter(1);
        let out = m.step(&st, plan.inputs[0], &r.window(11, 10).unwrap());
        assert_eq!(
            out.outcome,
            SolveOutcome::Fallback(SolveFailure::MaxIterations),
            "{s:?}"
        );
        assert_eq!(out.iterations, 1);
        assert_eq!(out.command, plan.inputs[1]);
        assert!(m.last_report().is_none());
        m.0.core.solver.set_max_iter(50);
        // u_prev outside the rate-reachable range: infeasible QP
        let out = m.step(&st, WheelSpeeds::new(9.0, 9.0), &r.window(12, 10).unwrap());
        assert_eq!(
            out.outcome,
            SolveOutcome::Fallback(SolveFailure::PrimalInfeasible),
            "{s:?}"
        );
        // the fallback is clamped relative to the real u_prev (9 → 5 range, 8.5 at most)
        assert_eq!(out.command, WheelSpeeds::new(8.5, 8.5));
        // recovers with a good input
        let out = m.step(&st, plan.inputs[0], &r.window(10, 10).unwrap());
        assert!(out.outcome.is_solution());
    }
}

#[test]
fn iteration_budget_gives_reduced_accuracy() {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, 1.0, 12.0);
    let c = mpc_cfg(10, 5);
    let one = NmpcConfig {
        max_sqp_iterations: 1,
        ..NmpcConfig::default()
    };
    let mut m = Nmpc::new(v, &c, &one, limits(1.0), Duration::from_secs(1)).unwrap();
    let w = r.window(40, 10).unwrap();
    let out = m.step(&offset(w.poses[0], 0.3, 0.5, 0.3), w.inputs[0], &w);
    assert_eq!(out.outcome, SolveOutcome::ReducedAccuracy);
    assert_eq!(m.last_report().unwrap().stop, SqpStop::MaxIterations);
    assert_eq!(m.stats().reduced_accuracy, 1);
}

#[test]
fn controllers_are_send_and_named() {
    fn is_send<T: Send>(_: &T) {}
    let c = mpc_cfg(10, 5);
    let n = nmpc(&c, Shooting::Auto, limits(1.0), 1.0);
    let r = rti(&c, Shooting::Auto, limits(1.0), 1.0);
    is_send(&n);
    is_send(&r);
    assert_eq!((n.name(), r.name()), ("nmpc", "nmpc-rti"));
    assert_eq!(n.shooting(), Shooting::Single);
    let big = nmpc(&mpc_cfg(40, 20), Shooting::Auto, limits(0.1), 0.1);
    assert_eq!(big.shooting(), Shooting::Multiple);
    let err = Nmpc::new(
        vehicle(),
        &c,
        &NmpcConfig::default(),
        limits(1.0),
        Duration::ZERO,
    )
    .unwrap_err();
    assert!(err.to_string().contains("control period"), "{err}");
    let bad = MpcConfig { nc: 11, ..c };
    assert!(
        NmpcRti::new(
            vehicle(),
            &bad,
            &NmpcConfig::default(),
            limits(1.0),
            Duration::from_secs(1)
        )
        .is_err()
    );
}
