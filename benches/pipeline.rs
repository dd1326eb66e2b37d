//! Whole-loop costs: one AKF predict + update cycle, and a complete Case 1 closed-loop run
//! (100 control cycles of the supervisor core plus the truth-model simulator).

use benthic::correction::Calibration;
use benthic::estimate::{EstimatorConfig, EstimatorKind, PoseFilter, PositionSource};
use benthic::model::{BodyRates, Pose};
use benthic::node::clock::ManualClock;
use benthic::node::runner::run_closed_loop;
use benthic::scenario::Scenario;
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

/// One second of Case 1 sensor traffic into the filter: both encoders at 50 Hz (the right one
/// 5 ms after the left, so each changes the odometry), the INS heading at 50 Hz and one INS
/// position fix: 150 odometry steps, 50 heading and 1 position update. `akf` is the paper's
/// 3-state filter, `akf-d` the 8-state one of `mpc-akf-d`.
fn estimator_second(c: &mut Criterion) {
    let cfg = EstimatorConfig::default();
    let mut g = c.benchmark_group("estimator_second");
    for name in ["akf", "akf-d"] {
        let start = Pose::default();
        let kind = EstimatorKind::Adaptive;
        let mut f = if name == "akf" {
            PoseFilter::new(kind, &cfg, start, None, Duration::ZERO)
        } else {
            PoseFilter::with_disturbance(kind, &cfg, 3.6, start, None, Duration::ZERO)
        }
        .expect("valid defaults");
        let mut second = 0u64;
        g.bench_function(name, |b| {
            b.iter(|| {
                second += 1;
                for k in 0..50u64 {
                    let t0 = Duration::from_millis(1000 * second + 20 * k);
                    let w = 0.05 + 0.001 * (k % 7) as f64;
                    let rates = |s: f64| BodyRates {
                        speed_mps: s,
                        yaw_rate_rad_s: w,
                    };
                    f.predict_to(t0, rates(1.0));
                    f.predict_to(t0 + Duration::from_millis(5), rates(1.01));
                    let t = t0 + Duration::from_millis(10);
                    f.predict_to(t, rates(1.01));
                    let p = f.pose();
                    black_box(f.update_heading(t, p.heading_rad + 0.001, 0.01));
                    if k == 0 {
                        let (x, y) = (p.x_m + 0.05, p.y_m - 0.05);
                        black_box(f.update_position(PositionSource::Ins, t, x, y, 0.1));
                    }
                }
                black_box(f.pose())
            })
        });
    }
    g.finish();
}

fn case1_run(c: &mut Criterion) {
    let s = Scenario::builtin("case1").expect("builtin");
    let cal = Calibration::paper_2024();
    let clock = ManualClock::default();
    let mut g = c.benchmark_group("case1_run");
    g.sample_size(20);
    for ctl in [
        ControllerChoice::Mpc,
        ControllerChoice::MpcAkf,
        ControllerChoice::MpcAkfD,
    ] {
        g.bench_function(ctl.as_str(), |b| {
            b.iter(|| black_box(run_closed_loop(&s, ctl, true, &cal, &clock).expect("runs")))
        });
    }
    g.finish();
}

criterion_group!(benches, akf_step, estimator_second, case1_run);
criterion_main!(benches);
