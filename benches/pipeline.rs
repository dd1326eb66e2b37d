//! Whole-loop costs: one AKF predict + update cycle, and a complete Case 1 closed-loop run
//! (100 control cycles of the supervisor core plus the truth-model simulator).

use benthic::correction::Calibration;
use benthic::estimate::{EstimatorConfig, EstimatorKind, PoseFilter, PositionSource};
use benthic::io::clock::ManualClock;
use benthic::model::{BodyRates, Pose};
use benthic::scenario::Scenario;
use benthic::sim::runner::run_closed_loop;
use benthic::supervisor::ControllerChoice;
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Duration;

fn akf_step(c: &mut Criterion) {
    let cfg = EstimatorConfig::default();
    let mut f = PoseFilter::new(
        EstimatorKind::Adaptive,
        &cfg,
        Pose::default(),
        None,
        Duration::ZERO,
    )
    .expect("valid defaults");
    let rates = BodyRates {
        speed_mps: 1.0,
        yaw_rate_rad_s: 0.05,
    };
    let mut k = 0u64;
    // One 20 ms odometry prediction, one heading update and one position update: the work of an
    // estimator cycle when a fix arrives.
    c.bench_function("akf_step/predict+heading+position", |b| {
        b.iter(|| {
            k += 1;
            let t = Duration::from_millis(20 * k);
            f.predict_to(t, rates);
            let p = f.pose();
            black_box(f.update_heading(t, p.heading_rad + 0.001, 0.01));
            black_box(f.update_position(PositionSource::Ins, t, p.x_m + 0.05, p.y_m - 0.05, 0.1))
        })
    });
}

fn case1_run(c: &mut Criterion) {
    let s = Scenario::builtin("case1").expect("builtin");
    let cal = Calibration::paper_2024();
    let clock = ManualClock::default();
    let mut g = c.benchmark_group("case1_run");
    g.sample_size(20);
    for ctl in [ControllerChoice::Mpc, ControllerChoice::MpcAkf] {
        g.bench_function(ctl.as_str(), |b| {
            b.iter(|| black_box(run_closed_loop(&s, ctl, true, &cal, &clock).expect("runs")))
        });
    }
    g.finish();
}

criterion_group!(benches, akf_step, case1_run);
criterion_main!(benches);
