//! Cost of the truth model: 100 s of plant substeps (0.01 s) with every effect on and the abyssal sensors polled.

use benthic::model::{Pose, VehicleParams, WheelSpeeds};
use benthic::sim::{NominalTrack, Plant, SensorConfig, SensorProfileKind, Sensors, TruthConfig};
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Duration;

fn run_100_s(out: &mut Vec<benthic::inputs::Stamped>) -> usize {
    let vehicle = VehicleParams::default();
    let mut plant = Plant::new(
        vehicle,
        &TruthConfig::default(),
        Box::new(NominalTrack {
            wheel_radius_m: 0.3,
        }),
        Box::new(NominalTrack {
            wheel_radius_m: 0.3,
        }),
        Pose::default(),
        WheelSpeeds::ZERO,
        1,
    )
    .expect("valid defaults");
    let mut sensors = Sensors::new(
        &SensorConfig::profile(SensorProfileKind::Abyssal),
        vehicle,
        1,
    )
    .expect("valid profile");
    out.clear();
    for k in 1..=10_000u64 {
        let cmd = if k < 5000 {
            WheelSpeeds::new(3.3, 3.4)
        } else {
            WheelSpeeds::new(2.8, 3.9)
        };
        plant.step(cmd, 0.01);
        sensors.poll(Duration::from_millis(10 * k), plant.state(), out);
    }
    out.len()
}

fn bench(c: &mut Criterion) {
    let mut out = Vec::with_capacity(16_000);
    c.bench_function("sim_plant_and_abyssal_sensors_100s", |b| {
        b.iter(|| black_box(run_100_s(&mut out)))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
