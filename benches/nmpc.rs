//! Criterion benches of one NMPC and NMPC-RTI step (every SQP iteration: rollout,
//! linearisation, QP assembly, Clarabel solve, line search) in closed loop on DESIGN §5
//! Case 1, per horizon and shooting form, with the LTV-MPC (Auto form) in the same run as
//! the yardstick. T = 1 s at (10,5), T = 0.1 s at (20,10), (40,20) and (80,40).
//!
//! `cargo bench --bench nmpc` (all) or e.g. `cargo bench --bench nmpc -- "(10,5)"`.

use std::hint::black_box;
use std::time::Duration;

use benthic::control::refgen::EulerReference;
use benthic::control::{
    Controller, InputLimits, LtvMpc, MpcConfig, Nmpc, NmpcConfig, NmpcRti, Shooting,
};
use benthic::model::{Pose, VehicleParams, WheelSpeeds};
use criterion::{Criterion, criterion_group, criterion_main};

/// Closed loop: the controller drives an Euler plant whose wheels are 3 % small, from an
/// offset of 0.5 m; at the end of the route it restarts.
enum Ctrl {
    Nmpc(Nmpc),
    Rti(NmpcRti),
    Ltv(LtvMpc),
}

impl Ctrl {
    fn get(&mut self) -> &mut dyn Controller {
        match self {
            Ctrl::Nmpc(c) => c,
            Ctrl::Rti(c) => c,
            Ctrl::Ltv(c) => c,
        }
    }

    /// QP subproblems solved so far (one per cycle for the LTV-MPC).
    fn qps(&self) -> u64 {
        match self {
            Ctrl::Nmpc(c) => c.stats().sqp_iterations,
            Ctrl::Rti(c) => c.stats().sqp_iterations,
            Ctrl::Ltv(c) => c.stats().cycles,
        }
    }
}

struct Loop {
    ctrl: Ctrl,
    r: EulerReference,
    plant: VehicleParams,
    np: usize,
    dt_s: f64,
    k: usize,
    x: Pose,
    u: WheelSpeeds,
}

#[derive(Clone, Copy)]
enum Kind {
    Nmpc(Shooting),
    Rti(Shooting),
    Ltv,
}

impl Loop {
    fn new(np: usize, nc: usize, dt_s: f64, kind: Kind) -> Self {
        let v = VehicleParams::default();
        let cfg = MpcConfig {
            np,
            nc,
            ..MpcConfig::default()
        };
        let limits = InputLimits::symmetric(5.0, 0.5, dt_s);
        let period = Duration::from_secs_f64(dt_s);
        let nm = |s| NmpcConfig {
            shooting: s,
            ..NmpcConfig::default()
        };
        let ctrl = match kind {
            Kind::Nmpc(s) => {
                Ctrl::Nmpc(Nmpc::new(v, &cfg, &nm(s), limits, period).expect("config"))
            }
            Kind::Rti(s) => {
                Ctrl::Rti(NmpcRti::new(v, &cfg, &nm(s), limits, period).expect("config"))
            }
            Kind::Ltv => Ctrl::Ltv(LtvMpc::new(v, &cfg, limits, period).expect("config")),
        };
        let r = EulerReference::case1(&v, 1.0, dt_s, 2.0 * np as f64 * dt_s);
        let mut l = Self {
            ctrl,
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
        self.ctrl.get().reset();
    }

    /// One control cycle; returns (Clarabel iterations, solution applied).
    fn cycle(&mut self) -> (u32, bool) {
        if self.k + self.np + 1 >= self.r.len() {
            self.restart();
        }
        let Some(w) = self.r.window(self.k, self.np) else {
            self.restart();
            return (0, false);
        };
        let out = self.ctrl.get().step(&self.x, self.u, &w);
        self.u = out.command;
        self.x = self.plant.euler_step(self.x, self.u, self.dt_s);
        self.k += 1;
        (out.iterations, out.outcome.is_solution())
    }
}

fn bench_horizon(c: &mut Criterion, np: usize, nc: usize, dt_s: f64) {
    let mut g = c.benchmark_group(format!("nmpc_step/({np},{nc})"));
    g.sample_size(20);
    g.warm_up_time(Duration::from_secs(1));
    g.measurement_time(Duration::from_secs(4));
    let variants = [
        ("nmpc_single", Kind::Nmpc(Shooting::Single)),
        ("nmpc_multiple", Kind::Nmpc(Shooting::Multiple)),
        ("rti_single", Kind::Rti(Shooting::Single)),
        ("rti_multiple", Kind::Rti(Shooting::Multiple)),
        ("ltv_mpc_auto", Kind::Ltv),
    ];
    for (name, kind) in variants {
        let mut l = Loop::new(np, nc, dt_s, kind);
        // one pass over the route for the iteration statistics (a few cycles in the
        // `--test` smoke run, where a full pass at (80,40) would take tens of seconds)
        let smoke = std::env::args().any(|a| a == "--test");
        let n = if smoke { 3 } else { l.r.len() - np - 1 };
        let (mut it, mut bad) = (0u64, 0u32);
        let qps0 = l.ctrl.qps();
        for _ in 0..n {
            let (i, ok) = l.cycle();
            it += u64::from(i);
            bad += u32::from(!ok);
        }
        eprintln!(
            "({np},{nc}) {name}: {:.2} QPs and {:.1} Clarabel iterations per step, {bad} cycles without a solution (of {n})",
            (l.ctrl.qps() - qps0) as f64 / n as f64,
            it as f64 / n as f64
        );
        l.restart();
        g.bench_function(name, |b| b.iter(|| black_box(l.cycle())));
    }
    g.finish();
}

fn nmpc_step(c: &mut Criterion) {
    bench_horizon(c, 10, 5, 1.0);
    bench_horizon(c, 20, 10, 0.1);
    bench_horizon(c, 40, 20, 0.1);
    bench_horizon(c, 80, 40, 0.1);
}

criterion_group!(benches, nmpc_step);
criterion_main!(benches);
