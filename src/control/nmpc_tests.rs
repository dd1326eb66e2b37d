//! Tests of the NMPC's optimisation: SQP convergence and KKT conditions, agreement with a
//! brute-force optimum and with the LTV-MPC where the linearisation is exact, prediction
//! accuracy in a tight turn; plus the helpers the closed-loop tests share.

use super::*;
use crate::control::refgen::EulerReference;
use crate::control::{LtvMpc, corridor_steps};
use crate::model::wrap_angle;

pub(super) fn vehicle() -> VehicleParams {
    VehicleParams::default()
}

pub(super) fn limits(dt_s: f64) -> InputLimits {
    InputLimits::symmetric(5.0, 0.5, dt_s)
}

pub(super) fn mpc_cfg(np: usize, nc: usize) -> MpcConfig {
    MpcConfig {
        np,
        nc,
        // debug builds under a parallel test run are much slower than release
        ..MpcConfig::default()
    }
}

pub(super) fn nmpc_cfg(shooting: Shooting) -> NmpcConfig {
    NmpcConfig {
        shooting,
        ..NmpcConfig::default()
    }
}

pub(super) fn nmpc(c: &MpcConfig, s: Shooting, lim: InputLimits, dt_s: f64) -> Nmpc {
    Nmpc::new(
        vehicle(),
        c,
        &nmpc_cfg(s),
        lim,
        Duration::from_secs_f64(dt_s),
    )
    .unwrap()
}

pub(super) fn rti(c: &MpcConfig, s: Shooting, lim: InputLimits, dt_s: f64) -> NmpcRti {
    NmpcRti::new(
        vehicle(),
        c,
        &nmpc_cfg(s),
        lim,
        Duration::from_secs_f64(dt_s),
    )
    .unwrap()
}

pub(super) fn offset(p: Pose, dx: f64, dy: f64, dphi: f64) -> Pose {
    Pose::new(p.x_m + dx, p.y_m + dy, p.heading_rad + dphi)
}

/// An independent evaluation of the single-shooting NLP (model, cost, lateral errors).
pub(super) struct Nlp<'a> {
    pub c: MpcConfig,
    pub w: ReferenceWindow<'a>,
    pub state: Pose,
    pub u_prev: WheelSpeeds,
    pub dt_s: f64,
}

impl Nlp<'_> {
    pub(super) fn ut_prev(&self) -> [f64; 2] {
        [
            self.u_prev.left_rad_s - self.w.inputs[0].left_rad_s,
            self.u_prev.right_rad_s - self.w.inputs[0].right_rad_s,
        ]
    }

    /// Absolute inputs u(t+i), i < Np, for moves Δũ (len Nc).
    pub(super) fn inputs(&self, du: &[[f64; 2]]) -> Vec<WheelSpeeds> {
        let mut ut = self.ut_prev();
        let mut out = Vec::new();
        for (i, r) in self.w.inputs[1..=self.c.np].iter().enumerate() {
            if let Some(d) = du.get(i).filter(|_| i < self.c.nc) {
                ut = [ut[0] + d[0], ut[1] + d[1]];
            }
            out.push(WheelSpeeds::new(
                r.left_rad_s + ut[0],
                r.right_rad_s + ut[1],
            ));
        }
        out
    }

    pub(super) fn rollout_inputs(&self, u: &[WheelSpeeds]) -> Vec<Pose> {
        let r0 = self.w.poses[0];
        let mut x = Pose::new(
            self.state.x_m,
            self.state.y_m,
            r0.heading_rad + wrap_angle(self.state.heading_rad - r0.heading_rad),
        );
        u.iter()
            .map(|&u| {
                x = vehicle().euler_step(x, u, self.dt_s);
                x
            })
            .collect()
    }

    pub(super) fn cost(&self, du: &[[f64; 2]], m: f64) -> f64 {
        let xs = self.rollout_inputs(&self.inputs(du));
        let q = self.c.q;
        let mut j = self.c.rho * m * m + self.c.slack_linear_weight * m;
        for (k, x) in xs.iter().enumerate() {
            let r = self.w.poses[k + 1];
            let e = [x.x_m - r.x_m, x.y_m - r.y_m, x.heading_rad - r.heading_rad];
            j += q[0] * e[0] * e[0] + q[1] * e[1] * e[1] + q[2] * e[2] * e[2];
        }
        for d in du {
            j += self.c.r * (d[0] * d[0] + d[1] * d[1]);
        }
        j
    }

    pub(super) fn lateral(&self, du: &[[f64; 2]]) -> Vec<f64> {
        let xs = self.rollout_inputs(&self.inputs(du));
        corridor_steps(self.c.np, self.c.corridor_points)
            .iter()
            .map(|&j| xs[j - 1].along_cross_error(&self.w.poses[j]).1)
            .collect()
    }

    /// Moves Δũ of a plan.
    pub(super) fn moves(&self, plan: &Plan) -> Vec<[f64; 2]> {
        let mut prev = self.ut_prev();
        (0..self.c.nc)
            .map(|i| {
                let r = self.w.inputs[i + 1];
                let ut = [
                    plan.inputs[i].left_rad_s - r.left_rad_s,
                    plan.inputs[i].right_rad_s - r.right_rad_s,
                ];
                let d = [ut[0] - prev[0], ut[1] - prev[1]];
                prev = ut;
                d
            })
            .collect()
    }
}

#[test]
fn config_defaults_validate_parse_and_name_the_field() {
    assert!(NmpcConfig::default().validate().is_ok());
    let e = NmpcConfig {
        step_tol: 0.0,
        ..NmpcConfig::default()
    }
    .validate()
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("nmpc.step_tol") && e.contains("1e-12..=0.1"),
        "{e}"
    );
    let e = NmpcConfig {
        backtrack: f64::NAN,
        ..NmpcConfig::default()
    }
    .validate()
    .unwrap_err()
    .to_string();
    assert!(e.contains("nmpc.backtrack"), "{e}");
    let c: NmpcConfig = toml::from_str("shooting = \"multiple\"\nmax_sqp_iterations = 7").unwrap();
    assert_eq!((c.shooting, c.max_sqp_iterations), (Shooting::Multiple, 7));
    assert!(toml::from_str::<NmpcConfig>("iterations = 3").is_err());
    assert_eq!(Shooting::Auto.resolve(10), Shooting::Single);
    assert_eq!(Shooting::Auto.resolve(40), Shooting::Multiple);
}

/// Checks the KKT conditions of the NLP at the controller's solution with finite-difference
/// gradients and the last QP's multipliers; returns (stationarity, complementarity, ‖∇J‖∞).
fn kkt_residual(m: &Nmpc, nlp: &Nlp) -> (f64, f64, f64) {
    let plan = m.plan().unwrap();
    let du = nlp.moves(plan);
    let mm = plan.slack_m;
    let nc = nlp.c.nc;
    let n = 2 * nc + 1;
    let (_, a, b) = {
        let (p, _q, a, b, _) = m.0.core.qp.dense();
        (p, a, b)
    };
    let (_, z) = m.0.core.solver.solution().unwrap();
    let k = 2 * nc;
    let corr_hi = 4 * k + 2;
    let nk = corridor_steps(nlp.c.np, nlp.c.corridor_points).len();
    let zvec: Vec<f64> = {
        let mut v: Vec<f64> = du.iter().flat_map(|d| [d[0], d[1]]).collect();
        v.push(mm);
        v
    };
    let unpack = |v: &[f64]| -> (Vec<[f64; 2]>, f64) {
        (
            (0..nc).map(|i| [v[2 * i], v[2 * i + 1]]).collect(),
            v[2 * nc],
        )
    };
    let f = |v: &[f64]| {
        let (d, m) = unpack(v);
        nlp.cost(&d, m)
    };
    let g = |v: &[f64]| -> Vec<f64> {
        let (d, m) = unpack(v);
        let lat = nlp.lateral(&d);
        let mut out: Vec<f64> = lat.iter().map(|l| l - m - nlp.c.corridor_m).collect();
        out.extend(lat.iter().map(|l| -l - m - nlp.c.corridor_m));
        out
    };
    let h = 1e-6;
    let mut grad = vec![0.0; n];
    let mut jac = vec![vec![0.0; n]; 2 * nk];
    for c in 0..n {
        let (mut vp, mut vm) = (zvec.clone(), zvec.clone());
        vp[c] += h;
        vm[c] -= h;
        grad[c] = (f(&vp) - f(&vm)) / (2.0 * h);
        let (gp, gm) = (g(&vp), g(&vm));
        for r in 0..2 * nk {
            jac[r][c] = (gp[r] - gm[r]) / (2.0 * h);
        }
    }
    let mut stat = 0.0f64;
    for c in 0..n {
        let mut s = grad[c];
        for r in 0..corr_hi {
            s += z[r] * a[(r, c)];
        }
        for (r, row) in jac.iter().enumerate() {
            s += z[corr_hi + r] * row[c];
        }
        stat = stat.max(s.abs());
    }
    // feasibility and complementarity of every row
    let gv = g(&zvec);
    let mut comp = 0.0f64;
    for r in 0..corr_hi {
        let ax: f64 = (0..n).map(|c| a[(r, c)] * zvec[c]).sum();
        assert!(
            ax <= b[r] + 1e-9,
            "linear row {r} violated: {ax} > {}",
            b[r]
        );
        assert!(z[r] >= -1e-12);
        comp = comp.max(z[r] * (b[r] - ax));
    }
    for (r, gr) in gv.iter().enumerate() {
        assert!(*gr <= 1e-7, "corridor row {r} violated by {gr}");
        comp = comp.max(z[corr_hi + r] * (-gr));
    }
    (stat, comp, grad.iter().fold(0.0, |a, g| a.max(g.abs())))
}

#[test]
fn sqp_converges_and_meets_the_kkt_conditions() {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, 1.0, 12.0);
    let c = mpc_cfg(10, 5);
    let mut m = nmpc(&c, Shooting::Single, limits(1.0), 1.0);
    // a tight reference: the same SQP iterated to 1e-9
    let tight_cfg = NmpcConfig {
        step_tol: 1e-9,
        max_sqp_iterations: 60,
        ..nmpc_cfg(Shooting::Single)
    };
    let mut tight = Nmpc::new(v, &c, &tight_cfg, limits(1.0), Duration::from_secs(1)).unwrap();
    // (window, dx, dy, dphi, u_prev offset): straight, turn entry, in the arc, corridor active
    let cases = [
        (5, 0.2, 0.5, 0.2, 0.0),
        (28, -0.3, -0.4, -0.25, 0.3),
        (45, 0.4, 0.3, 0.3, -0.4),
        (60, 0.0, 1.3, 0.1, 0.0),
        (20, 0.5, -1.6, -0.5, 0.8),
    ];
    let mut active_corridor = false;
    for (k, dx, dy, dphi, du) in cases {
        let w = r.window(k, 10).unwrap();
        let state = offset(w.poses[0], dx, dy, dphi);
        let u_prev = WheelSpeeds::new(w.inputs[0].left_rad_s + du, w.inputs[0].right_rad_s - du);
        m.reset();
        tight.reset();
        let out = m.step(&state, u_prev, &w);
        let rep = m.last_report().unwrap();
        assert_eq!(out.outcome, SolveOutcome::Solved, "k={k} {rep:?}");
        assert_eq!(rep.stop, SqpStop::Converged);
        let estimate = match rep.contraction {
            Some(rho) if rep.step_norm > 1e-6 => rep.step_norm * rho / (1.0 - rho),
            _ => rep.step_norm,
        };
        assert!(estimate <= 1e-6 && rep.sqp_iterations <= 8, "k={k} {rep:?}");
        let t = tight.step(&state, u_prev, &w);
        let trep = tight.last_report().unwrap();
        assert_eq!(t.outcome, SolveOutcome::Solved, "k={k} {trep:?}");
        let nlp = Nlp {
            c: c.clone(),
            w,
            state,
            u_prev,
            dt_s: 1.0,
        };
        let (stat, comp, grad) = kkt_residual(&tight, &nlp);
        let plan_gap = m
            .plan()
            .unwrap()
            .inputs
            .iter()
            .zip(&tight.plan().unwrap().inputs)
            .map(|(a, b)| {
                (a.left_rad_s - b.left_rad_s)
                    .abs()
                    .max((a.right_rad_s - b.right_rad_s).abs())
            })
            .fold(0.0, f64::max);
        eprintln!(
            "k={k}: {} SQP its ({} QP its), estimated distance {estimate:.1e}, |plan - tight| {plan_gap:.1e} rad/s; tight: {} its, step {:.1e}, KKT stationarity {stat:.1e} (|grad J| {grad:.1e}), complementarity {comp:.1e}; slack {:.3}",
            rep.sqp_iterations, rep.qp_iterations, trep.sqp_iterations, trep.step_norm, out.slack
        );
        assert!(plan_gap < 2e-6, "k={k}: {plan_gap:e}");
        assert!(stat < 1e-6 + 1e-8 * grad, "k={k}: stationarity {stat:e}");
        assert!(comp < 1e-8, "k={k}: complementarity {comp:e}");
        active_corridor |= out.slack > 1e-3;
    }
    assert!(active_corridor, "one case must use the slack");
}

/// Zooming grid search over the first move of an Nc = 1 problem: the objective with the
/// slack eliminated (M = the largest corridor excess) on the rate/range box.
fn brute_force_first_move(nlp: &Nlp, lim: InputLimits) -> [f64; 2] {
    let ut = nlp.ut_prev();
    let (ur, ur_prev) = (nlp.w.inputs[1], nlp.w.inputs[0]);
    let ur = [ur.left_rad_s, ur.right_rad_s];
    let dur = [ur[0] - ur_prev.left_rad_s, ur[1] - ur_prev.right_rad_s];
    let lo: Vec<f64> = (0..2)
        .map(|w| (-lim.du_max_rad_s - dur[w]).max(lim.u_min_rad_s - ur[w] - ut[w]))
        .collect();
    let hi: Vec<f64> = (0..2)
        .map(|w| (lim.du_max_rad_s - dur[w]).min(lim.u_max_rad_s - ur[w] - ut[w]))
        .collect();
    let obj = |d: [f64; 2]| {
        let lat = nlp.lateral(&[d]);
        let m = lat
            .iter()
            .map(|l| l.abs() - nlp.c.corridor_m)
            .fold(0.0, f64::max);
        nlp.cost(&[d], m)
    };
    let (mut best, mut fbest) = ([0.0, 0.0], f64::INFINITY);
    let mut box_lo = [lo[0], lo[1]];
    let mut box_hi = [hi[0], hi[1]];
    let mut n = 200;
    for _ in 0..16 {
        for a in 0..=n {
            for b in 0..=n {
                let d = [
                    box_lo[0] + (box_hi[0] - box_lo[0]) * a as f64 / n as f64,
                    box_lo[1] + (box_hi[1] - box_lo[1]) * b as f64 / n as f64,
                ];
                let f = obj(d);
                if f < fbest {
                    (best, fbest) = (d, f);
                }
            }
        }
        for w in 0..2 {
            let half = 2.0 * (box_hi[w] - box_lo[w]) / n as f64;
            box_lo[w] = (best[w] - half).max(lo[w]);
            box_hi[w] = (best[w] + half).min(hi[w]);
        }
        n = 20;
    }
    [ur[0] + ut[0] + best[0], ur[1] + ut[1] + best[1]]
}

#[test]
fn first_move_matches_brute_force_on_a_small_problem() {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, 1.0, 12.0);
    let c = MpcConfig {
        np: 4,
        nc: 1,
        corridor_points: 3,
        ..mpc_cfg(4, 1)
    };
    let lim = limits(1.0);
    // straight, in the arc, corridor active (slack), rate bound active
    let cases = [
        (5, 0.0, 0.5, 0.2, 0.0),
        (5, 0.05, 0.1, 0.03, 0.05),
        (40, 0.3, -0.4, 0.2, 0.2),
        (45, -0.1, 0.15, -0.05, 0.1),
        (10, 0.0, 1.5, 0.0, 0.0),
        (10, 0.0, 0.75, -0.3, 0.0),
        (50, -0.2, 0.6, 0.6, -0.3),
    ];
    for shooting in [Shooting::Single, Shooting::Multiple] {
        let mut m = nmpc(&c, shooting, lim, 1.0);
        for (k, dx, dy, dphi, du) in cases {
            let w = r.window(k, 4).unwrap();
            let state = offset(w.poses[0], dx, dy, dphi);
            let u_prev = WheelSpeeds::new(w.inputs[0].left_rad_s + du, w.inputs[0].right_rad_s);
            m.reset();
            let out = m.step(&state, u_prev, &w);
            assert_eq!(out.outcome, SolveOutcome::Solved, "{shooting:?} k={k}");
            let nlp = Nlp {
                c: c.clone(),
                w,
                state,
                u_prev,
                dt_s: 1.0,
            };
            let bf = brute_force_first_move(&nlp, lim);
            let err = (out.command.left_rad_s - bf[0])
                .abs()
                .max((out.command.right_rad_s - bf[1]).abs());
            eprintln!(
                "{shooting:?} k={k}: first move ({:.6}, {:.6}) brute force ({:.6}, {:.6}), |err| {err:.1e}, slack {:.3}",
                out.command.left_rad_s, out.command.right_rad_s, bf[0], bf[1], out.slack
            );
            assert!(err < 1e-5, "{shooting:?} k={k}: {err:e}");
        }
    }
}

#[test]
fn zero_error_on_consistent_reference_equals_ltv_mpc() {
    let v = vehicle();
    let r = EulerReference::case1(&v, 1.0, 1.0, 12.0);
    // rate limit wide enough for the reference's own turn entry (0.6 rad/s)
    let lim = InputLimits::symmetric(5.0, 1.0, 1.0);
    let c = mpc_cfg(10, 5);
    let mut ltv = LtvMpc::new(v, &c, lim, Duration::from_secs(1)).unwrap();
    for shooting in [Shooting::Single, Shooting::Multiple] {
        let mut n = nmpc(&c, shooting, lim, 1.0);
        let mut rt = rti(&c, shooting, lim, 1.0);
        for k in [0, 10, 20, 24, 34, 40, 60, 80] {
            let w = r.window(k, 10).unwrap();
            let (x, u) = (w.poses[0], w.inputs[0]);
            let a = ltv.step(&x, u, &w);
            assert_eq!(a.outcome, SolveOutcome::Solved);
            for out in [n.step(&x, u, &w), rt.step(&x, u, &w)] {
                assert_eq!(out.outcome, SolveOutcome::Solved, "{shooting:?} k={k}");
                assert!((out.command.left_rad_s - a.command.left_rad_s).abs() < 1e-7);
                assert!((out.command.right_rad_s - a.command.right_rad_s).abs() < 1e-7);
                assert!((out.slack - a.slack).abs() < 1e-7);
                for (p, q) in out.predicted.iter().zip(&a.predicted) {
                    assert!(
                        p.distance_to(q) < 1e-7 && (p.heading_rad - q.heading_rad).abs() < 1e-7
                    );
                }
            }
            // the warm start is the reference itself: one QP, zero step
            let rep = n.last_report().unwrap();
            assert_eq!(
                (rep.stop, rep.sqp_iterations),
                (SqpStop::Converged, 1),
                "k={k}"
            );
        }
    }
}

/// Nonlinear rollout of an LTV-MPC plan (deviation from the reference held after Nc).
fn rollout_plan(w: &ReferenceWindow, state: Pose, plan: &Plan, np: usize, dt_s: f64) -> Vec<Pose> {
    let nc = plan.inputs.len();
    let last = plan.inputs[nc - 1];
    let r_last = w.inputs[nc];
    let mut x = state;
    (0..np)
        .map(|i| {
            let u = if i < nc {
                plan.inputs[i]
            } else {
                let r = w.inputs[i + 1];
                WheelSpeeds::new(
                    r.left_rad_s + last.left_rad_s - r_last.left_rad_s,
                    r.right_rad_s + last.right_rad_s - r_last.right_rad_s,
                )
            };
            x = vehicle().euler_step(x, u, dt_s);
            x
        })
        .collect()
}

fn prediction_error(pred: &[Pose], truth: &[Pose]) -> f64 {
    pred.iter()
        .zip(truth)
        .map(|(p, t)| p.distance_to(t))
        .fold(0.0, f64::max)
}

#[test]
fn tight_turn_prediction_is_exact_where_ltv_drifts() {
    let v = vehicle();
    // radius 4 m at 1 m/s: 0.25 rad/s, wheels 1.83 / 4.83 rad/s
    let r = EulerReference::straight_then_arc(&v, 3.0, 4.0, 1.0, 1.0, 0.0, 40);
    let lim = limits(1.0);
    let c = mpc_cfg(10, 5);
    let mut ltv = LtvMpc::new(v, &c, lim, Duration::from_secs(1)).unwrap();
    let mut n = nmpc(&c, Shooting::Auto, lim, 1.0);
    let mut rt = rti(&c, Shooting::Auto, lim, 1.0);
    for (k, dy, dphi) in [(2, 0.4, 0.2), (6, -0.5, -0.3), (10, 0.3, 0.35)] {
        let w = r.window(k, 10).unwrap();
        let state = offset(w.poses[0], 0.0, dy, dphi);
        let u = w.inputs[0];
        let a = ltv.step(&state, u, &w);
        let e_ltv = prediction_error(
            &a.predicted,
            &rollout_plan(&w, state, ltv.plan().unwrap(), 10, 1.0),
        );
        let b = n.step(&state, u, &w);
        let e_nmpc = prediction_error(
            &b.predicted,
            &rollout_plan(&w, state, n.plan().unwrap(), 10, 1.0),
        );
        rt.reset();
        let q = rt.step(&state, u, &w);
        let e_rti = prediction_error(
            &q.predicted,
            &rollout_plan(&w, state, rt.plan().unwrap(), 10, 1.0),
        );
        eprintln!(
            "k={k}: predicted-vs-model error LTV {e_ltv:.3} m, NMPC {e_nmpc:.1e} m, RTI {e_rti:.1e} m"
        );
        assert!(
            e_ltv > 0.05,
            "k={k}: the LTV prediction drifts in the turn ({e_ltv})"
        );
        assert!(e_nmpc < 1e-9 && e_rti < 1e-9);
    }
}
