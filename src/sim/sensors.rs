//! Simulated sensors: encoders, INS attitude and position, USBL — truth plus errors, stamped on arrival.
//!
//! The runner calls [`Sensors::poll`] after every plant substep. A periodic sensor samples the
//! plant at the first poll at or after its due time and is stamped with that poll time (so the
//! reported value and its time agree exactly); its schedule advances by whole periods, so a
//! substep no longer than the shortest period (20 ms at 50 Hz) gives the full rate. The first
//! sample of every periodic sensor is due at t = 0. USBL fixes are stamped `valid_at` = the
//! sampling time and wait in a queue until their arrival time.

use super::plant::PlantState;
use super::sensor_config::{
    AttitudeConfig, EncoderConfig, InsPositionConfig, SensorConfig, UsblConfig,
};
use super::{SimError, Stream, stream_rng};
use crate::inputs::{SensorInput, Stamped, Track};
use crate::model::{VehicleParams, wrap_angle};
use rand::{Rng, RngCore};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use std::collections::VecDeque;
use std::f64::consts::TAU;
use std::time::Duration;

/// What the sensors did, for run reports (ground truth the supervisor never sees).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SensorCounters {
    pub usbl_fixes: u64,
    pub usbl_outliers: u64,
    /// Periodic samples lost because polls were further apart than the sensor period.
    pub skipped_samples: u64,
}

fn period_of(rate_hz: f64) -> Duration {
    Duration::from_nanos((1e9 / rate_hz).round().max(1.0) as u64)
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// A fixed-rate schedule on integer nanoseconds, so 50 Hz stays exactly 20 ms apart.
#[derive(Debug, Clone)]
struct Schedule {
    period: Duration,
    next_due: Duration,
}

impl Schedule {
    fn new(rate_hz: f64) -> Self {
        Self {
            period: period_of(rate_hz),
            next_due: Duration::ZERO,
        }
    }

    fn take_due(&mut self, now: Duration, skipped: &mut u64) -> bool {
        if now < self.next_due {
            return false;
        }
        self.next_due = self.next_due.saturating_add(self.period);
        while self.next_due <= now {
            self.next_due = self.next_due.saturating_add(self.period);
            *skipped = skipped.saturating_add(1);
        }
        true
    }
}

#[derive(Debug, Clone)]
struct EncoderSim {
    track: Track,
    schedule: Schedule,
    ticks_per_rad: f64,
    rad_per_tick: f64,
    sigma_rad_s: f64,
    /// Counter value at zero wheel angle: a free-running counter starts anywhere.
    offset: i64,
    last: Option<(i64, Duration)>,
    rng: ChaCha8Rng,
}

impl EncoderSim {
    fn new(cfg: &EncoderConfig, track: Track, mut rng: ChaCha8Rng) -> Self {
        let offset = i64::from(rng.next_u32());
        let n = f64::from(cfg.ticks_per_rev);
        Self {
            track,
            schedule: Schedule::new(cfg.rate_hz),
            ticks_per_rad: n / TAU,
            rad_per_tick: TAU / n,
            sigma_rad_s: cfg.speed_sigma_rad_s,
            offset,
            last: None,
            rng,
        }
    }

    fn sample(&mut self, now: Duration, angle_rad: f64, true_speed_rad_s: f64) -> SensorInput {
        let ticks = ((angle_rad * self.ticks_per_rad).floor() as i64).wrapping_add(self.offset);
        let noise = self.sigma_rad_s * normal(&mut self.rng);
        // The first sample has no previous count: the encoder node reports its own estimate.
        let speed = match self.last {
            Some((t0, at0)) if now > at0 => {
                ticks.wrapping_sub(t0) as f64 * self.rad_per_tick / (now - at0).as_secs_f64()
            }
            _ => true_speed_rad_s,
        };
        self.last = Some((ticks, now));
        SensorInput::Encoder {
            track: self.track,
            wheel_speed_rad_s: speed + noise,
            // Truncation keeps the low 32 bits: the counter wraps like the hardware one.
            ticks: ticks as u32,
        }
    }
}

#[derive(Debug, Clone)]
struct AttitudeSim {
    schedule: Schedule,
    cfg: AttitudeConfig,
    rng: ChaCha8Rng,
}

impl AttitudeSim {
    fn sample(&mut self, plant: &PlantState) -> SensorInput {
        let nh = normal(&mut self.rng);
        let nr = normal(&mut self.rng);
        SensorInput::InsAttitude {
            heading_rad: wrap_angle(
                plant.pose.heading_rad
                    + self.cfg.heading_bias_rad
                    + self.cfg.heading_sigma_rad * nh,
            ),
            yaw_rate_rad_s: plant.body.yaw_rate_rad_s + self.cfg.yaw_rate_sigma_rad_s * nr,
            heading_sigma_rad: self.cfg.heading_sigma_rad,
        }
    }
}

#[derive(Debug, Clone)]
struct InsPositionSim {
    schedule: Schedule,
    cfg: InsPositionConfig,
    drift_angle0_rad: f64,
    drift_turn_rad_s: f64,
    rng: ChaCha8Rng,
}

impl InsPositionSim {
    fn new(cfg: &InsPositionConfig, mut rng: ChaCha8Rng) -> Self {
        let drift_angle0_rad = rng.random::<f64>() * TAU;
        let sense = if rng.random::<bool>() { 1.0 } else { -1.0 };
        Self {
            schedule: Schedule::new(cfg.rate_hz),
            cfg: cfg.clone(),
            drift_angle0_rad,
            drift_turn_rad_s: sense * TAU / cfg.drift_rotation_period_s,
            rng,
        }
    }

    fn sample(&mut self, now: Duration, plant: &PlantState) -> SensorInput {
        let ne = normal(&mut self.rng);
        let nn = normal(&mut self.rng);
        let bias_m = self.cfg.drift_fraction * plant.distance_m;
        let (s, c) = (self.drift_angle0_rad + self.drift_turn_rad_s * now.as_secs_f64()).sin_cos();
        SensorInput::InsPosition {
            east_m: plant.pose.x_m + bias_m * c + self.cfg.sigma_m * ne,
            north_m: plant.pose.y_m + bias_m * s + self.cfg.sigma_m * nn,
            // A real INS inflates its reported σ as it dead-reckons; it cannot know the bias.
            sigma_m: self.cfg.sigma_m.hypot(bias_m),
            valid_at: now,
        }
    }
}

#[derive(Debug, Clone)]
struct UsblSim {
    cfg: UsblConfig,
    next_due: Duration,
    rng: ChaCha8Rng,
}

impl UsblSim {
    fn new(cfg: &UsblConfig, mut rng: ChaCha8Rng) -> Self {
        let first = Self::interval(cfg, rng.random::<f64>());
        Self {
            cfg: cfg.clone(),
            next_due: first,
            rng,
        }
    }

    fn interval(cfg: &UsblConfig, u: f64) -> Duration {
        Duration::from_secs_f64(cfg.interval_s + cfg.interval_jitter_s * (2.0 * u - 1.0))
    }

    /// A fix valid at `now`, stamped with its arrival time; `true` if it is an outlier.
    fn sample(&mut self, now: Duration, plant: &PlantState) -> (Stamped, bool) {
        let c = &self.cfg;
        // A fixed number of draws per fix, so changing one probability does not reshuffle the rest.
        let ne = normal(&mut self.rng);
        let nn = normal(&mut self.rng);
        let u_outlier: f64 = self.rng.random();
        let u_size: f64 = self.rng.random();
        let u_dir: f64 = self.rng.random();
        let u_latency: f64 = self.rng.random();
        let u_next: f64 = self.rng.random();

        let (x, y) = (plant.pose.x_m, plant.pose.y_m);
        let horizontal = (x - c.transducer_east_m).hypot(y - c.transducer_north_m);
        let sigma = c.range_sigma_fraction * c.depth_m.hypot(horizontal);
        let outlier = u_outlier < c.outlier_probability;
        let (jx, jy) = if outlier {
            let size = c.outlier_min_m + (c.outlier_max_m - c.outlier_min_m) * u_size;
            let (s, co) = (TAU * u_dir).sin_cos();
            (size * co, size * s)
        } else {
            (0.0, 0.0)
        };
        let latency = Duration::from_secs_f64(
            c.latency_min_s + (c.latency_max_s - c.latency_min_s) * u_latency,
        );
        self.next_due = self.next_due.saturating_add(Self::interval(c, u_next));
        if self.next_due <= now {
            // Polls further apart than the interval: restart the cadence from now.
            self.next_due = now.saturating_add(Duration::from_secs_f64(c.interval_s));
        }
        let fix = Stamped {
            received_at: now.saturating_add(latency),
            input: SensorInput::UsblFix {
                east_m: x + sigma * ne + jx,
                north_m: y + sigma * nn + jy,
                sigma_m: sigma,
                valid_at: now,
            },
        };
        (fix, outlier)
    }
}

/// All simulated sensors of one run.
#[derive(Debug, Clone)]
pub struct Sensors {
    encoders: [Option<EncoderSim>; 2],
    attitude: Option<AttitudeSim>,
    ins_position: Option<InsPositionSim>,
    usbl: Option<UsblSim>,
    /// Delayed messages in arrival order.
    pending: VecDeque<Stamped>,
    counters: SensorCounters,
}

impl Sensors {
    /// Sensors for a validated config; every sensor draws from its own stream of `seed`.
    pub fn new(cfg: &SensorConfig, vehicle: VehicleParams, seed: u64) -> Result<Self, SimError> {
        vehicle.validate()?;
        cfg.validate()?;
        let enc = |track, stream| {
            cfg.encoder
                .enabled
                .then(|| EncoderSim::new(&cfg.encoder, track, stream_rng(seed, stream)))
        };
        Ok(Self {
            encoders: [
                enc(Track::Left, Stream::EncoderLeft),
                enc(Track::Right, Stream::EncoderRight),
            ],
            attitude: cfg.attitude.enabled.then(|| AttitudeSim {
                schedule: Schedule::new(cfg.attitude.rate_hz),
                cfg: cfg.attitude.clone(),
                rng: stream_rng(seed, Stream::Attitude),
            }),
            ins_position: cfg.ins_position.enabled.then(|| {
                InsPositionSim::new(&cfg.ins_position, stream_rng(seed, Stream::InsPosition))
            }),
            usbl: cfg
                .usbl
                .enabled
                .then(|| UsblSim::new(&cfg.usbl, stream_rng(seed, Stream::Usbl))),
            pending: VecDeque::with_capacity(8),
            counters: SensorCounters::default(),
        })
    }

    /// What the sensors did so far.
    pub fn counters(&self) -> SensorCounters {
        self.counters
    }

    /// Called by the runner after every plant substep with the current time; pushes every
    /// message that is due (by its arrival time) into `out`, in arrival order.
    pub fn poll(&mut self, now: Duration, plant: &PlantState, out: &mut Vec<Stamped>) {
        let skipped = &mut self.counters.skipped_samples;
        if let Some(u) = &mut self.usbl
            && now >= u.next_due
        {
            let (fix, outlier) = u.sample(now, plant);
            self.counters.usbl_fixes += 1;
            self.counters.usbl_outliers += u64::from(outlier);
            // Insert after every message arriving no later, keeping the queue sorted.
            let at = self
                .pending
                .iter()
                .position(|m| m.received_at > fix.received_at)
                .unwrap_or(self.pending.len());
            self.pending.insert(at, fix);
        }
        while let Some(m) = self.pending.front()
            && m.received_at <= now
        {
            out.extend(self.pending.pop_front());
        }
        let angles = [plant.wheel_angles.left_rad, plant.wheel_angles.right_rad];
        let speeds = [plant.wheels.left_rad_s, plant.wheels.right_rad_s];
        for (i, enc) in self.encoders.iter_mut().enumerate() {
            if let Some(e) = enc
                && e.schedule.take_due(now, skipped)
            {
                let input = e.sample(now, angles[i], speeds[i]);
                out.push(Stamped {
                    received_at: now,
                    input,
                });
            }
        }
        if let Some(a) = &mut self.attitude
            && a.schedule.take_due(now, skipped)
        {
            out.push(Stamped {
                received_at: now,
                input: a.sample(plant),
            });
        }
        if let Some(p) = &mut self.ins_position
            && p.schedule.take_due(now, skipped)
        {
            out.push(Stamped {
                received_at: now,
                input: p.sample(now, plant),
            });
        }
    }
}

#[cfg(test)]
#[path = "sensors_tests.rs"]
mod tests;
