//! Criterion benches of one step of every controller in closed loop on the paper's Case 1 (scenarios/case1.toml),
//! per horizon: the LTV-MPC on Clarabel (Auto form) and on the dense fast path, MPC+KF and
//! MPC+AKF (a pose-filter cycle — odometry prediction, INS heading and position update
//! with seeded noise — plus the MPC step on the estimate), NMPC and NMPC-RTI (every SQP
//! iteration: rollout, linearisation, QP assembly, Clarabel solve, line search) in both
//! shooting forms. T = 1 s at (10,5), T = 0.1 s at (20,10), (40,20) and (80,40).
//!
//! `cargo bench --bench nmpc` (all) or e.g. `cargo bench --bench nmpc -- "(10,5)"`;
//! docs/performance.md and `scripts/perf-plot.sh` read the `controller_step` group.

use std::hint::black_box;
use std::time::Duration;

use benthic::control::refgen::EulerReference;
use benthic::control::{
    Controller, Disturbance, InputLimits, LtvMpc, MpcConfig, Nmpc, NmpcConfig, NmpcRti, QpSolver,
    Shooting,
};
use benthic::estimate::{EstimatorConfig, EstimatorKind, PoseFilter, PositionSource};
use benthic::model::{Pose, VehicleParams, WheelSpeeds};
use criterion::{Criterion, criterion_group, criterion_main};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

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

/// The pose filter of MPC+KF / MPC+AKF with its simulated sensors (INS heading σ 0.01 rad,
/// position σ 0.1 m, one fix of each per control cycle).
struct Filtered {
    filter: PoseFilter,
    kind: EstimatorKind,
    rng: ChaCha8Rng,
    noise: Normal<f64>,
    t: Duration,
}

impl Filtered {
    fn new(kind: EstimatorKind, disturbance: bool, x: Pose) -> Self {
        let cfg = EstimatorConfig::default();
        let filter = if disturbance {
            let gauge_m = VehicleParams::default().gauge_m;
            PoseFilter::with_disturbance(kind, &cfg, gauge_m, x, None, Duration::ZERO)
        } else {
            PoseFilter::new(kind, &cfg, x, None, Duration::ZERO)
        };
        Self {
            filter: filter.expect("valid defaults"),
            kind,
            rng: ChaCha8Rng::seed_from_u64(7),
            noise: Normal::new(0.0, 1.0).expect("unit normal"),
            t: Duration::ZERO,
        }
    }

    /// One estimator cycle: predict over the period with the applied wheel speeds, then
    /// fuse this cycle's heading and position fixes of the true pose.
    fn estimate(&mut self, v: &VehicleParams, u: WheelSpeeds, truth: Pose, dt: Duration) -> Pose {
        self.t += dt;
        self.filter.predict_to(self.t, v.body_rates(u));
        let n = |s: &mut Self, sd: f64| sd * s.noise.sample(&mut s.rng);
        let h = truth.heading_rad + n(self, 0.01);
        let _ = self.filter.update_heading(self.t, h, 0.01);
        let (x, y) = (truth.x_m + n(self, 0.1), truth.y_m + n(self, 0.1));
        let _ = self
            .filter
            .update_position(PositionSource::Ins, self.t, x, y, 0.1);
        self.filter.pose()
    }
}

struct Loop {
    ctrl: Ctrl,
    filter: Option<Filtered>,
    vehicle: VehicleParams,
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
    /// The LTV-MPC with no filter, the paper's KF/AKF, or (true) the AKF with disturbance
    /// states feeding the MPC's prediction (`mpc-akf-d`).
    Ltv(QpSolver, Option<EstimatorKind>, bool),
}

impl Loop {
    fn new(np: usize, nc: usize, dt_s: f64, kind: Kind) -> Self {
        let v = VehicleParams::default();
        let qp_solver = match kind {
            Kind::Ltv(s, ..) => s,
            _ => QpSolver::Clarabel,
        };
        let cfg = MpcConfig {
            np,
            nc,
            qp_solver,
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
            Kind::Ltv(..) => Ctrl::Ltv(LtvMpc::new(v, &cfg, limits, period).expect("config")),
        };
        let filter = match kind {
            Kind::Ltv(_, Some(k), d) => Some(Filtered::new(k, d, Pose::default())),
            _ => None,
        };
        let r = EulerReference::case1(&v, 1.0, dt_s, 2.0 * np as f64 * dt_s);
        let mut l = Self {
            ctrl,
            filter,
            vehicle: v,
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
        if let Some(f) = &mut self.filter {
            let d = f.filter.disturbance().is_some();
            *f = Filtered::new(f.kind, d, self.x);
        }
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
        let period = Duration::from_secs_f64(self.dt_s);
        let state = match &mut self.filter {
            Some(f) => f.estimate(&self.vehicle, self.u, self.x, period),
            None => self.x,
        };
        if let Some(d) = self.filter.as_ref().and_then(|f| f.filter.disturbance()) {
            self.ctrl.get().set_disturbance(Disturbance {
                current_east_mps: d.current_east_mps,
                current_north_mps: d.current_north_mps,
                slip_left: d.slip_left,
                slip_right: d.slip_right,
                yaw_efficiency: d.yaw_efficiency,
            });
        }
        let out = self.ctrl.get().step(&state, self.u, &w);
        self.u = out.command;
        self.x = self.plant.euler_step(self.x, self.u, self.dt_s);
        self.k += 1;
        (out.iterations, out.outcome.is_solution())
    }
}

fn bench_horizon(c: &mut Criterion, np: usize, nc: usize, dt_s: f64) {
    let mut g = c.benchmark_group(format!("controller_step/({np},{nc})"));
    g.sample_size(20);
    g.warm_up_time(Duration::from_secs(1));
    g.measurement_time(Duration::from_secs(4));
    let dense = MpcConfig::default().qp_solver;
    let variants = [
        ("nmpc_single", Kind::Nmpc(Shooting::Single)),
        ("nmpc_multiple", Kind::Nmpc(Shooting::Multiple)),
        ("rti_single", Kind::Rti(Shooting::Single)),
        ("rti_multiple", Kind::Rti(Shooting::Multiple)),
        ("mpc_clarabel", Kind::Ltv(QpSolver::Clarabel, None, false)),
        ("mpc_dense", Kind::Ltv(QpSolver::Dense, None, false)),
        (
            "mpc_kf",
            Kind::Ltv(dense, Some(EstimatorKind::Kalman), false),
        ),
        (
            "mpc_akf",
            Kind::Ltv(dense, Some(EstimatorKind::Adaptive), false),
        ),
        (
            "mpc_akf_d",
            Kind::Ltv(dense, Some(EstimatorKind::Adaptive), true),
        ),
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
            "({np},{nc}) {name}: {:.2} QPs and {:.1} solver iterations per step, {bad} cycles without a solution (of {n})",
            (l.ctrl.qps() - qps0) as f64 / n as f64,
            it as f64 / n as f64
        );
        l.restart();
        g.bench_function(name, |b| b.iter(|| black_box(l.cycle())));
    }
    g.finish();
}

fn controller_step(c: &mut Criterion) {
    bench_horizon(c, 10, 5, 1.0);
    bench_horizon(c, 20, 10, 0.1);
    bench_horizon(c, 40, 20, 0.1);
    bench_horizon(c, 80, 40, 0.1);
}

criterion_group!(benches, controller_step);
criterion_main!(benches);
