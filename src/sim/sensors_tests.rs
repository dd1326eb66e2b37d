//! Tests of the simulated sensors: rates, statistics, ordering, determinism.

use super::*;
use crate::model::{Pose, WheelSpeeds};
use crate::sim::plant::{NominalTrack, Plant};
use crate::sim::sensor_config::SensorProfileKind;
use crate::sim::truth::TruthConfig;

fn plant(cfg: &TruthConfig, initial: Pose, seed: u64) -> Plant {
    Plant::new(
        VehicleParams::default(),
        cfg,
        Box::new(NominalTrack {
            wheel_radius_m: 0.3,
        }),
        Box::new(NominalTrack {
            wheel_radius_m: 0.3,
        }),
        initial,
        WheelSpeeds::ZERO,
        seed,
    )
    .unwrap()
}

/// Polls at t = 0 and after every substep; returns the messages and the truth at each poll.
fn drive(
    p: &mut Plant,
    s: &mut Sensors,
    cmd: WheelSpeeds,
    dt_ms: u64,
    steps: u64,
) -> (Vec<Stamped>, Vec<PlantState>) {
    let mut out = Vec::new();
    let mut truth = Vec::with_capacity(steps as usize + 1);
    s.poll(Duration::ZERO, p.state(), &mut out);
    truth.push(*p.state());
    for k in 1..=steps {
        p.step(cmd, dt_ms as f64 * 1e-3);
        s.poll(Duration::from_millis(k * dt_ms), p.state(), &mut out);
        truth.push(*p.state());
    }
    (out, truth)
}

fn truth_at(truth: &[PlantState], dt_ms: u64, at: Duration) -> &PlantState {
    &truth[(at.as_millis() as u64 / dt_ms) as usize]
}

fn only(cfg: &mut SensorConfig, keep: &str) {
    cfg.encoder.enabled = keep == "encoder";
    cfg.attitude.enabled = keep == "attitude";
    cfg.ins_position.enabled = keep == "ins_position";
    cfg.usbl.enabled = keep == "usbl";
}

fn std_dev(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    (
        m,
        (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt(),
    )
}

#[test]
fn abyssal_rates_and_arrival_order_over_100_s() {
    let cfg = SensorConfig::profile(SensorProfileKind::Abyssal);
    let mut p = plant(&TruthConfig::default(), Pose::default(), 1);
    let mut s = Sensors::new(&cfg, VehicleParams::default(), 1).unwrap();
    let (out, _) = drive(&mut p, &mut s, WheelSpeeds::new(3.0, 3.3), 10, 10_000);
    let times = |f: &dyn Fn(&SensorInput) -> bool| -> Vec<Duration> {
        out.iter()
            .filter(|m| f(&m.input))
            .map(|m| m.received_at)
            .collect()
    };
    let left = times(&|i| {
        matches!(
            i,
            SensorInput::Encoder {
                track: Track::Left,
                ..
            }
        )
    });
    let right = times(&|i| {
        matches!(
            i,
            SensorInput::Encoder {
                track: Track::Right,
                ..
            }
        )
    });
    let att = times(&|i| matches!(i, SensorInput::InsAttitude { .. }));
    let pos = times(&|i| matches!(i, SensorInput::InsPosition { .. }));
    let usbl = times(&|i| matches!(i, SensorInput::UsblFix { .. }));
    // Samples at 0, 20 ms, …, 100 s: 5001 at 50 Hz, 101 at 1 Hz.
    assert_eq!(
        (left.len(), right.len(), att.len(), pos.len()),
        (5001, 5001, 5001, 101)
    );
    for w in [&left, &right, &att] {
        assert!(
            w.windows(2)
                .all(|p| p[1] - p[0] == Duration::from_millis(20))
        );
    }
    assert!(
        pos.windows(2)
            .all(|p| p[1] - p[0] == Duration::from_secs(1))
    );
    // ~6 s cadence, first fix near 6 s, arrivals 3–7 s later: 14–16 arrive within 100 s.
    assert!((14..=16).contains(&usbl.len()), "{} USBL fixes", usbl.len());
    assert!(out.windows(2).all(|m| m[0].received_at <= m[1].received_at));
    assert_eq!(s.counters().skipped_samples, 0);
}

#[test]
fn usbl_interval_latency_and_noise_statistics() {
    let mut cfg = SensorConfig::profile(SensorProfileKind::Abyssal);
    only(&mut cfg, "usbl");
    cfg.usbl.outlier_probability = 0.0;
    let start = Pose::new(300.0, -400.0, 0.0);
    let mut p = plant(&TruthConfig::all_off(), start, 0);
    let mut s = Sensors::new(&cfg, VehicleParams::default(), 21).unwrap();
    let (out, _) = drive(&mut p, &mut s, WheelSpeeds::ZERO, 100, 300_000);
    let sigma_want = 0.0015 * 4500.0f64.hypot(500.0);
    let (mut valid, mut lat, mut ex, mut ey) = (vec![], vec![], vec![], vec![]);
    for m in &out {
        let SensorInput::UsblFix {
            east_m,
            north_m,
            sigma_m,
            valid_at,
        } = m.input
        else {
            panic!("only USBL is on");
        };
        assert!((sigma_m - sigma_want).abs() < 1e-9);
        valid.push(valid_at.as_secs_f64());
        lat.push((m.received_at - valid_at).as_secs_f64());
        ex.push(east_m - 300.0);
        ey.push(north_m + 400.0);
    }
    assert!(out.windows(2).all(|m| m[0].received_at <= m[1].received_at));
    let intervals: Vec<f64> = valid.windows(2).map(|w| w[1] - w[0]).collect();
    let (mi, _) = std_dev(&intervals);
    assert!((mi - 6.0).abs() < 0.06, "mean interval {mi}");
    // Jitter ±0.5 s, sampled on a 0.1 s poll grid.
    assert!(intervals.iter().all(|&d| (5.4..=6.6 + 1e-9).contains(&d)));
    assert!(lat.iter().all(|&l| (3.0..=7.0).contains(&l)));
    let (ml, sl) = std_dev(&lat);
    assert!((ml - 5.0).abs() < 0.06 && (sl - 4.0 / 12f64.sqrt()).abs() < 0.05);
    for e in [&ex, &ey] {
        let (m, sd) = std_dev(e);
        assert!(m.abs() < 0.3, "mean error {m}");
        assert!(
            (sd / sigma_want - 1.0).abs() < 0.04,
            "σ {sd} vs {sigma_want}"
        );
    }
    assert!(out.len() > 4900);
    assert_eq!(s.counters().usbl_outliers, 0);
}

#[test]
fn usbl_outlier_fraction_and_size() {
    let mut cfg = SensorConfig::profile(SensorProfileKind::Abyssal);
    only(&mut cfg, "usbl");
    // Shallow water (σ 0.15 m) so outliers separate cleanly from noise.
    cfg.usbl.depth_m = 100.0;
    let mut p = plant(&TruthConfig::all_off(), Pose::default(), 0);
    let mut s = Sensors::new(&cfg, VehicleParams::default(), 5).unwrap();
    let (out, _) = drive(&mut p, &mut s, WheelSpeeds::ZERO, 100, 300_000);
    let errs: Vec<f64> = out
        .iter()
        .filter_map(|m| match m.input {
            SensorInput::UsblFix {
                east_m, north_m, ..
            } => Some(east_m.hypot(north_m)),
            _ => None,
        })
        .collect();
    let outliers: Vec<f64> = errs.iter().copied().filter(|&e| e > 5.0).collect();
    let frac = outliers.len() as f64 / errs.len() as f64;
    assert!(
        (frac - 0.02).abs() < 0.006,
        "outlier fraction {frac} of {}",
        errs.len()
    );
    assert!(outliers.iter().all(|&e| (9.0..=31.0).contains(&e)));
    let (m, _) = std_dev(&outliers);
    assert!((m - 20.0).abs() < 2.0, "mean jump {m}");
    assert_eq!(s.counters().usbl_outliers, outliers.len() as u64);
    // Generated = delivered + still in flight at the end of the run.
    assert_eq!(
        s.counters().usbl_fixes,
        (errs.len() + s.pending.len()) as u64
    );
}

#[test]
fn ins_position_drifts_with_distance_and_rotates() {
    let mut cfg = SensorConfig::profile(SensorProfileKind::Abyssal);
    only(&mut cfg, "ins_position");
    let mut p = plant(&TruthConfig::all_off(), Pose::default(), 0);
    let mut s = Sensors::new(&cfg, VehicleParams::default(), 3).unwrap();
    let w = 1.0 / 0.3;
    let (out, truth) = drive(&mut p, &mut s, WheelSpeeds::new(w, w), 50, 40_000);
    assert_eq!(out.len(), 2001);
    let errs: Vec<(f64, f64, f64)> = out
        .iter()
        .map(|m| {
            let SensorInput::InsPosition {
                east_m,
                north_m,
                sigma_m,
                valid_at,
            } = m.input
            else {
                panic!("only INS position is on");
            };
            let t = truth_at(&truth, 50, valid_at);
            assert!((sigma_m - 0.1f64.hypot(0.002 * t.distance_m)).abs() < 1e-9);
            (east_m - t.pose.x_m, north_m - t.pose.y_m, t.distance_m)
        })
        .collect();
    // Bias magnitude 0.2 % of distance: ≈ 2 m at 1000 m, ≈ 4 m at 2000 m.
    let mean_err = |from: usize| {
        let w = &errs[from..from + 20];
        let (ex, ey) = w
            .iter()
            .fold((0.0, 0.0), |a, e| (a.0 + e.0 / 20.0, a.1 + e.1 / 20.0));
        (ex, ey, w[10].2)
    };
    let (ax, ay, da) = mean_err(990);
    let (bx, by, db) = mean_err(1980);
    assert!(
        (ax.hypot(ay) - 0.002 * da).abs() < 0.08,
        "{} vs {}",
        ax.hypot(ay),
        0.002 * da
    );
    assert!((bx.hypot(by) - 0.002 * db).abs() < 0.08);
    // One turn per hour: ≈ 990 s apart is ≈ 1.73 rad (either sense).
    let turned = wrap_angle(by.atan2(bx) - ay.atan2(ax)).abs();
    assert!(
        (turned - TAU * 990.0 / 3600.0).abs() < 0.05,
        "turned {turned}"
    );
    // Early on the error is the 0.1 m white noise.
    let early: Vec<f64> = errs[1..60].iter().map(|e| e.0).collect();
    assert!(std_dev(&early).1 < 0.2);
}

#[test]
fn attitude_heading_is_wrapped_with_configured_noise() {
    let mut cfg = SensorConfig::profile(SensorProfileKind::Paper);
    only(&mut cfg, "attitude");
    let mut p = plant(&TruthConfig::all_off(), Pose::default(), 0);
    let mut s = Sensors::new(&cfg, VehicleParams::default(), 8).unwrap();
    // Spin in place at 0.25 rad/s: the true heading reaches 25 rad.
    let (out, truth) = drive(&mut p, &mut s, WheelSpeeds::new(-1.5, 1.5), 10, 10_000);
    assert!(truth[truth.len() - 1].pose.heading_rad > 24.9);
    let (mut eh, mut er) = (vec![], vec![]);
    for m in &out {
        let SensorInput::InsAttitude {
            heading_rad,
            yaw_rate_rad_s,
            heading_sigma_rad,
        } = m.input
        else {
            panic!("only attitude is on");
        };
        assert!(heading_rad > -std::f64::consts::PI && heading_rad <= std::f64::consts::PI);
        assert_eq!(heading_sigma_rad, 0.01);
        let t = truth_at(&truth, 10, m.received_at);
        eh.push(wrap_angle(heading_rad - t.pose.heading_rad));
        er.push(yaw_rate_rad_s - t.body.yaw_rate_rad_s);
    }
    assert_eq!(eh.len(), 5001);
    let (mh, sh) = std_dev(&eh);
    assert!(
        mh.abs() < 5e-4 && (sh / 0.01 - 1.0).abs() < 0.05,
        "{mh} {sh}"
    );
    assert!((std_dev(&er).1 / 0.001 - 1.0).abs() < 0.05);
}

#[test]
fn encoder_speed_comes_from_quantised_wrapping_ticks() {
    let mut cfg = SensorConfig::profile(SensorProfileKind::Paper);
    only(&mut cfg, "encoder");
    let mut p = plant(&TruthConfig::all_off(), Pose::default(), 0);
    let mut s = Sensors::new(&cfg, VehicleParams::default(), 2).unwrap();
    // Start the left counter just below the wrap.
    if let Some(e) = &mut s.encoders[0] {
        e.offset = i64::from(u32::MAX) - 100;
    }
    let (out, _) = drive(&mut p, &mut s, WheelSpeeds::new(3.0, 2.0), 10, 5_000);
    let left: Vec<(f64, u32)> = out
        .iter()
        .filter_map(|m| match m.input {
            SensorInput::Encoder {
                track: Track::Left,
                wheel_speed_rad_s,
                ticks,
            } => Some((wheel_speed_rad_s, ticks)),
            _ => None,
        })
        .collect();
    assert_eq!(left[0].1, u32::MAX - 100);
    assert!(left[10].1 < 1000, "counter wrapped: {}", left[10].1);
    let quantum = TAU / (4096.0 * 0.02);
    let per_sample = 3.0 * 0.02 * 4096.0 / TAU;
    for w in left.windows(2) {
        let d = w[1].1.wrapping_sub(w[0].1);
        assert!(
            d == per_sample.floor() as u32 || d == per_sample.ceil() as u32,
            "{d}"
        );
        assert!((w[1].0 - f64::from(d) * quantum).abs() < 1e-9);
    }
    let speeds: Vec<f64> = left[1..].iter().map(|l| l.0).collect();
    let (m, sd) = std_dev(&speeds);
    assert!((m - 3.0).abs() < 1e-3, "mean {m}");
    assert!(sd > 0.01 && sd < quantum, "quantisation noise {sd}");
}

fn full_run(
    truth_cfg: &TruthConfig,
    sensors: &SensorConfig,
    seed: u64,
) -> (Vec<Stamped>, Vec<PlantState>) {
    let mut p = plant(truth_cfg, Pose::new(0.0, 0.0, 0.2), seed);
    let mut s = Sensors::new(sensors, VehicleParams::default(), seed).unwrap();
    drive(&mut p, &mut s, WheelSpeeds::new(3.0, 3.4), 10, 3_000)
}

#[test]
fn same_seed_bit_identical_other_seed_differs() {
    let abyssal = SensorConfig::profile(SensorProfileKind::Abyssal);
    let (a, ta) = full_run(&TruthConfig::default(), &abyssal, 7);
    let (b, tb) = full_run(&TruthConfig::default(), &abyssal, 7);
    let (c, _) = full_run(&TruthConfig::default(), &abyssal, 8);
    assert_eq!(a, b);
    assert_eq!(ta, tb);
    assert_ne!(a, c);
}

#[test]
fn current_off_leaves_sensor_noise_draws_identical() {
    let mut sensors = SensorConfig::profile(SensorProfileKind::Paper);
    sensors.usbl.enabled = true;
    sensors.encoder.speed_sigma_rad_s = 0.01;
    let on = TruthConfig::default();
    let mut off = on.clone();
    off.current.enabled = false;
    let (a, ta) = full_run(&on, &sensors, 11);
    let (b, tb) = full_run(&off, &sensors, 11);
    let (pa, pb) = (ta[ta.len() - 1].pose, tb[tb.len() - 1].pose);
    assert!(pa.distance_to(&pb) > 1.0, "the current moved the vehicle");
    assert_eq!(a.len(), b.len());
    for (ma, mb) in a.iter().zip(&b) {
        assert_eq!(ma.received_at, mb.received_at);
        let (xa, xb) = (
            truth_at(&ta, 10, ma.received_at),
            truth_at(&tb, 10, mb.received_at),
        );
        match (ma.input, mb.input) {
            // Wheel rotation does not depend on the current: encoder frames are bit-identical.
            (SensorInput::Encoder { .. }, SensorInput::Encoder { .. }) => assert_eq!(ma, mb),
            (
                SensorInput::InsAttitude {
                    heading_rad: ha,
                    yaw_rate_rad_s: ra,
                    ..
                },
                SensorInput::InsAttitude {
                    heading_rad: hb,
                    yaw_rate_rad_s: rb,
                    ..
                },
            ) => {
                let na = wrap_angle(ha - xa.pose.heading_rad);
                let nb = wrap_angle(hb - xb.pose.heading_rad);
                assert!((na - nb).abs() < 1e-12);
                assert!(
                    ((ra - xa.body.yaw_rate_rad_s) - (rb - xb.body.yaw_rate_rad_s)).abs() < 1e-12
                );
            }
            (
                SensorInput::InsPosition {
                    east_m: ea,
                    north_m: na,
                    ..
                },
                SensorInput::InsPosition {
                    east_m: eb,
                    north_m: nb,
                    ..
                },
            ) => {
                assert!(((ea - xa.pose.x_m) - (eb - xb.pose.x_m)).abs() < 1e-9);
                assert!(((na - xa.pose.y_m) - (nb - xb.pose.y_m)).abs() < 1e-9);
            }
            (
                SensorInput::UsblFix {
                    east_m: ea,
                    sigma_m: sa,
                    valid_at: va,
                    ..
                },
                SensorInput::UsblFix {
                    east_m: eb,
                    sigma_m: sb,
                    valid_at: vb,
                    ..
                },
            ) => {
                let (ya, yb) = (truth_at(&ta, 10, va), truth_at(&tb, 10, vb));
                let za = (ea - ya.pose.x_m) / sa;
                let zb = (eb - yb.pose.x_m) / sb;
                assert!((za - zb).abs() < 1e-4, "{za} vs {zb}");
            }
            (x, y) => panic!("streams diverged: {x:?} vs {y:?}"),
        }
    }
}

#[test]
fn new_rejects_invalid_config() {
    let mut cfg = SensorConfig::default();
    cfg.usbl.interval_jitter_s = 5.0;
    let e = Sensors::new(&cfg, VehicleParams::default(), 0).unwrap_err();
    assert!(
        e.to_string().contains("sensors.usbl.interval_jitter_s = 5"),
        "{e}"
    );
}

#[test]
fn coarse_polls_skip_samples_and_count_them() {
    let mut s = Sensors::new(&SensorConfig::default(), VehicleParams::default(), 0).unwrap();
    let p = plant(&TruthConfig::all_off(), Pose::default(), 0);
    let mut out = Vec::new();
    s.poll(Duration::ZERO, p.state(), &mut out);
    s.poll(Duration::from_millis(100), p.state(), &mut out);
    // Two encoders and attitude each lost four 20 ms samples.
    assert_eq!(s.counters().skipped_samples, 12);
    assert_eq!(out.len(), 4 + 3);
    // A clock going backwards produces nothing and does not panic.
    s.poll(Duration::from_millis(50), p.state(), &mut out);
    assert_eq!(out.len(), 7);
}
