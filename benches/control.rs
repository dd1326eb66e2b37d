//! Criterion benches of one LTV-MPC step (linearise + assemble + QP solve) in closed
//! loop on the paper's Case 1 (scenarios/case1.toml: 34 m lane, 180° turn of radius 10 m, lane back, 1 m/s), per
//! horizon, QP form and solver (Clarabel; the dense fast path with its warm starts; the dense
//! path predicting with a disturbance estimate, as `mpc-akf-d` does).
//! T = 1 s at (10,5), T = 0.1 s at (20,10), (40,20) and (80,40). Limits as the Python
//! peers: |ω| ≤ 5 rad/s, |Δω| ≤ 0.5 rad/s per step.

use std::hint::black_box;
use std::time::Duration;

use benthic::control::dense::WarmStart;
use benthic::control::refgen::EulerReference;
use benthic::control::{Controller, Disturbance, InputLimits, LtvMpc, MpcConfig, QpForm, QpSolver};
use benthic::model::{Pose, VehicleParams, WheelSpeeds};
use criterion::{Criterion, criterion_group, criterion_main};

/// Closed loop: the controller drives an Euler plant whose wheels are 3 % small, from an
/// offset of 0.5 m; at the end of the route it restarts.
struct Loop {
    mpc: LtvMpc,
    r: EulerReference,
    plant: VehicleParams,
    np: usize,
    dt_s: f64,
    k: usize,
    x: Pose,
    u: WheelSpeeds,
}

impl Loop {
    fn new(cfg: &MpcConfig, dt_s: f64) -> Self {
        let v = VehicleParams::default();
        let np = cfg.np;
        // the peers' limits: |ω| ≤ 5 rad/s, |Δω| ≤ 0.5 rad/s per step at any T
        let limits = InputLimits::symmetric(5.0, 0.5, 1.0);
        let mpc = LtvMpc::new(v, cfg, limits, Duration::from_secs_f64(dt_s)).expect("config");
        let r = EulerReference::case1(&v, 1.0, dt_s, 2.0 * np as f64 * dt_s);
        let mut l = Self {
            mpc,
            plant: VehicleParams {
                wheel_radius_m: 0.3 * 0.97,
                ..v
            },
            np,
            dt_s,
            k: 0,
            x: Pose::default(),
            u: r.inputs_ext[0],
            r,
        };
        l.restart();
        l
    }

    fn restart(&mut self) {
        self.k = 0;
        self.x = Pose::new(-0.2, 0.5, 0.05);
        self.u = self.r.inputs_ext[0];
    }

    /// One control cycle; returns (iterations, solver time).
    fn cycle(&mut self) -> (u32, Duration) {
        if self.k + self.np + 1 >= self.r.len() {
            self.restart();
        }
        let Some(w) = self.r.window(self.k, self.np) else {
            self.restart();
            return (0, Duration::ZERO);
        };
        let out = self.mpc.step(&self.x, self.u, &w);
        self.u = out.command;
        self.x = self.plant.euler_step(self.x, self.u, self.dt_s);
        self.k += 1;
        (out.iterations, out.solver_time)
    }
}

fn bench_horizon(c: &mut Criterion, np: usize, nc: usize, dt_s: f64) {
    let mut g = c.benchmark_group(format!("mpc_step/({np},{nc})"));
    let base = MpcConfig {
        np,
        nc,
        qp_solver: QpSolver::Clarabel,
        ..MpcConfig::default()
    };
    let clarabel = |form, corridor_points| MpcConfig {
        qp_form: form,
        corridor_points,
        ..base.clone()
    };
    let dense = |warm| MpcConfig {
        qp_solver: QpSolver::Dense,
        dense_warm_start: warm,
        ..base.clone()
    };
    let mut variants: Vec<(&str, MpcConfig)> = vec![
        ("condensed_lean3", clarabel(QpForm::Condensed, 3)),
        ("condensed_lean5", clarabel(QpForm::Condensed, 5)),
        ("condensed_full", clarabel(QpForm::Condensed, np - 1)),
        ("sparse_lean3", clarabel(QpForm::Sparse, 3)),
        ("sparse_full", clarabel(QpForm::Sparse, np - 1)),
        ("no_corridor", clarabel(QpForm::Auto, 0)),
        ("auto_default", clarabel(QpForm::Auto, base.corridor_points)),
        ("dense_warm", dense(WarmStart::PrimalDual)),
        ("dense_primal_warm", dense(WarmStart::Primal)),
        ("dense_cold", dense(WarmStart::Cold)),
        (
            "dense_full",
            MpcConfig {
                corridor_points: np - 1,
                ..dense(WarmStart::PrimalDual)
            },
        ),
    ];
    if np > 40 {
        // the full-corridor and lean-5 Clarabel variants add nothing new at this size
        variants
            .retain(|(n, _)| !matches!(*n, "condensed_lean5" | "condensed_full" | "sparse_full"));
    }
    variants.push(("dense_disturbed", dense(WarmStart::PrimalDual)));
    for (name, cfg) in variants {
        let mut l = Loop::new(&cfg, dt_s);
        if name == "dense_disturbed" {
            // The controller of `mpc-akf-d`: the prediction carries the estimated current,
            // per-track slip and skid-steering efficiency (values of a soft-sediment run).
            l.mpc.set_disturbance(Disturbance {
                current_east_mps: 0.0,
                current_north_mps: 0.05,
                slip_left: -0.03,
                slip_right: 0.02,
                yaw_efficiency: -0.25,
            });
        }
        // one pass over the route for the iteration statistics (a few cycles in the `--test`
        // smoke run of scripts/test-all.sh)
        let smoke = std::env::args().any(|a| a == "--test");
        let n = if smoke { 3 } else { l.r.len() - np - 1 };
        let (mut it, mut t) = (0u64, Duration::ZERO);
        for _ in 0..n {
            let (i, s) = l.cycle();
            it += i as u64;
            t += s;
        }
        let st = l.mpc.stats();
        eprintln!(
            "({np},{nc}) {name}: {:.1} iterations, Clarabel {:.1} µs per step (mean of {n}), {} dense solves, {} re-solved by Clarabel",
            it as f64 / n as f64,
            t.as_secs_f64() * 1e6 / n as f64,
            st.dense_solved,
            st.dense_fallbacks
        );
        l.restart();
        g.bench_function(name, |b| b.iter(|| black_box(l.cycle())));
    }
    g.finish();
}

fn mpc_step(c: &mut Criterion) {
    bench_horizon(c, 10, 5, 1.0);
    bench_horizon(c, 20, 10, 0.1);
    bench_horizon(c, 40, 20, 0.1);
    bench_horizon(c, 80, 40, 0.1);
}

criterion_group!(benches, mpc_step);
criterion_main!(benches);
