//! Criterion benches of one LTV-MPC step (linearise + assemble + Clarabel solve) in closed
//! loop on DESIGN §5 Case 1 (34 m lane, 180° turn of radius 10 m, lane back, 1 m/s), per
//! horizon and QP form. T = 1 s at (10,5), T = 0.1 s at (20,10) and (40,20). Limits as
//! the Python peers: |ω| ≤ 5 rad/s, |Δω| ≤ 0.5 rad/s per step.

use std::hint::black_box;
use std::time::Duration;

use benthic::control::refgen::EulerReference;
use benthic::control::{Controller, InputLimits, LtvMpc, MpcConfig, QpForm};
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
    fn new(np: usize, nc: usize, dt_s: f64, form: QpForm, corridor_points: usize) -> Self {
        let v = VehicleParams::default();
        let cfg = MpcConfig {
            np,
            nc,
            qp_form: form,
            corridor_points,
            ..MpcConfig::default()
        };
        // the peers' limits: |ω| ≤ 5 rad/s, |Δω| ≤ 0.5 rad/s per step at any T
        let limits = InputLimits::symmetric(5.0, 0.5, 1.0);
        let mpc = LtvMpc::new(v, &cfg, limits, Duration::from_secs_f64(dt_s)).expect("config");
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
    let variants: Vec<(String, QpForm, usize)> = vec![
        ("condensed_lean3".into(), QpForm::Condensed, 3),
        ("condensed_lean5".into(), QpForm::Condensed, 5),
        ("condensed_full".into(), QpForm::Condensed, np - 1),
        ("sparse_lean3".into(), QpForm::Sparse, 3),
        ("sparse_full".into(), QpForm::Sparse, np - 1),
        ("no_corridor".into(), QpForm::Auto, 0),
        (
            "auto_default".into(),
            QpForm::Auto,
            MpcConfig::default().corridor_points,
        ),
    ];
    for (name, form, pts) in variants {
        let mut l = Loop::new(np, nc, dt_s, form, pts);
        // one pass for the iteration statistics
        let n = l.r.len() - np - 1;
        let (mut it, mut t) = (0u64, Duration::ZERO);
        for _ in 0..n {
            let (i, s) = l.cycle();
            it += i as u64;
            t += s;
        }
        eprintln!(
            "({np},{nc}) {name}: {:.1} iterations, Clarabel {:.1} µs per step (mean of {n})",
            it as f64 / n as f64,
            t.as_secs_f64() * 1e6 / n as f64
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
}

criterion_group!(benches, mpc_step);
criterion_main!(benches);
