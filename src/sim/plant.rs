//! The truth plant: wheel commands → actuator → track speeds (response, factor, sinkage) → skid-steer
//! body motion plus ocean current, integrated exactly per substep.
//!
//! Per substep of length h with the command held, the body-frame velocities (v, v_y) and yaw
//! rate φ̇ are taken constant (from the exact time-mean wheel speed of the actuator), so the
//! motion is an exact arc: Δp = h·sinc(φ̇h/2)·R(φ + φ̇h/2)·(v, v_y) + h·c. With every effect off
//! and [`NominalTrack`] this is the nominal model integrated exactly.

use super::actuator::Lag;
use super::current::Current;
use super::sinkage::{CornerCache, SinkageField};
use super::truth::TruthConfig;
use super::{SimError, count_and_warn};
use crate::model::{BodyRates, Pose, VehicleParams, WheelSpeeds};
use serde::Serialize;

/// Track speed from which the whole current (its coupling) reaches the vehicle (m/s); below it
/// the share falls in proportion, to none at rest. Every scenario here drives at 1 m/s, so
/// while it cruises the current acts as it always has.
const CURRENT_FULL_FROM_MPS: f64 = 0.5;

/// Maps a drive-wheel angular speed to the track's speed over ground before sinkage/skid effects
/// (the lead implements it for the calibration polynomial type).
pub trait TrackResponse {
    fn track_speed_mps(&self, wheel_rad_s: f64) -> f64;
}

/// The nominal response v = r·ω.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NominalTrack {
    pub wheel_radius_m: f64,
}

impl TrackResponse for NominalTrack {
    fn track_speed_mps(&self, wheel_rad_s: f64) -> f64 {
        self.wheel_radius_m * wheel_rad_s
    }
}

/// Integrated drive-wheel rotation (what the encoders count), unwrapped.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct WheelAngles {
    pub left_rad: f64,
    pub right_rad: f64,
}

/// Bad inputs the plant absorbed instead of failing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct PlantFaults {
    /// Commands with a NaN/inf component, replaced by a zero command.
    pub nonfinite_commands: u64,
    /// `step` calls with a non-finite or non-positive `dt_s`, ignored.
    pub rejected_steps: u64,
    /// Non-finite outputs of a [`TrackResponse`], replaced by 0 m/s.
    pub nonfinite_track_speeds: u64,
}

/// The true state after the last substep. Velocities are the substep means.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct PlantState {
    /// Simulated time since the plant was built.
    pub time_s: f64,
    /// True pose; the heading is continuous (not wrapped).
    pub pose: Pose,
    /// True drive-wheel speeds after the actuator.
    pub wheels: WheelSpeeds,
    pub wheel_angles: WheelAngles,
    /// Track speeds over ground (response × factor × (1 − sinkage)).
    pub left_track_mps: f64,
    pub right_track_mps: f64,
    /// Forward speed (relative to the bed, before current) and true yaw rate.
    pub body: BodyRates,
    /// Body-frame lateral velocity from skid, positive to the left.
    pub side_slip_mps: f64,
    /// Current velocity transmitted to the vehicle (after coupling).
    pub current_east_mps: f64,
    pub current_north_mps: f64,
    /// Total velocity over ground (skid motion plus current).
    pub ground_east_mps: f64,
    pub ground_north_mps: f64,
    /// Sinkage fraction under each track.
    pub left_sinkage_fraction: f64,
    pub right_sinkage_fraction: f64,
    /// Path length over ground.
    pub distance_m: f64,
    pub faults: PlantFaults,
}

/// sin(x)/x given sin(x), with its series near 0 where the quotient loses precision.
fn sinc(x: f64, sin_x: f64) -> f64 {
    if x.abs() < 1e-4 {
        1.0 - x * x / 6.0
    } else {
        sin_x / x
    }
}

/// The simulated vehicle.
pub struct Plant {
    half_gauge_m: f64,
    /// χ·B: the effective gauge of the skid-steer yaw rate.
    yaw_gauge_m: f64,
    side_slip_gain_s: f64,
    factor: [f64; 2],
    lag: Option<Lag>,
    sinkage: Option<SinkageField>,
    sinkage_cache: [CornerCache; 2],
    /// (sin, cos) of the current heading, carried from the last arc.
    heading_sc: (f64, f64),
    current: Option<Current>,
    left: Box<dyn TrackResponse + Send>,
    right: Box<dyn TrackResponse + Send>,
    state: PlantState,
}

impl std::fmt::Debug for Plant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Plant")
            .field("state", &self.state)
            .finish_non_exhaustive()
    }
}

impl Plant {
    /// Builds the plant at `initial` with wheels turning at `initial_wheels` (clamped to the
    /// actuator range when the actuator is on).
    pub fn new(
        vehicle: VehicleParams,
        cfg: &TruthConfig,
        left: Box<dyn TrackResponse + Send>,
        right: Box<dyn TrackResponse + Send>,
        initial: Pose,
        initial_wheels: WheelSpeeds,
        seed: u64,
    ) -> Result<Self, SimError> {
        vehicle.validate()?;
        cfg.validate()?;
        if !initial.is_finite() {
            return Err(SimError::NonFiniteInitial { what: "pose" });
        }
        if !initial_wheels.is_finite() {
            return Err(SimError::NonFiniteInitial {
                what: "wheel speeds",
            });
        }
        let lag = cfg.actuator.enabled.then(|| Lag::new(&cfg.actuator));
        let wheels = match &lag {
            Some(l) => WheelSpeeds::new(
                l.clamp(initial_wheels.left_rad_s),
                l.clamp(initial_wheels.right_rad_s),
            ),
            None => initial_wheels,
        };
        let chi = if cfg.skid.enabled {
            cfg.skid.steering_efficiency
        } else {
            1.0
        };
        let mut plant = Self {
            half_gauge_m: vehicle.gauge_m / 2.0,
            yaw_gauge_m: chi * vehicle.gauge_m,
            side_slip_gain_s: if cfg.skid.enabled {
                cfg.skid.side_slip_gain_s
            } else {
                0.0
            },
            factor: if cfg.track_factor.enabled {
                [cfg.track_factor.left, cfg.track_factor.right]
            } else {
                [1.0, 1.0]
            },
            lag,
            sinkage: cfg
                .sinkage
                .enabled
                .then(|| SinkageField::new(&cfg.sinkage, seed)),
            sinkage_cache: [CornerCache::default(); 2],
            heading_sc: initial.heading_rad.sin_cos(),
            current: cfg
                .current
                .enabled
                .then(|| Current::new(&cfg.current, seed)),
            left,
            right,
            state: PlantState {
                pose: initial,
                wheels,
                ..PlantState::default()
            },
        };
        // Fill speeds and velocities so `state()` is consistent before the first step.
        let m = plant.motion(wheels);
        let (s, c) = plant.heading_sc;
        let ground = [
            c * m.speed_mps - s * m.side_slip_mps + m.current[0],
            s * m.speed_mps + c * m.side_slip_mps + m.current[1],
        ];
        plant.record_velocities(&m, ground);
        Ok(plant)
    }

    /// The true state after the last substep.
    pub fn state(&self) -> &PlantState {
        &self.state
    }

    /// Advances by `dt_s` (the runner calls it with ~0.01 s) holding the wheel-speed command.
    /// A non-finite command is replaced by a zero command and counted; a non-finite or
    /// non-positive `dt_s` leaves the plant unchanged and is counted.
    pub fn step(&mut self, command: WheelSpeeds, dt_s: f64) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            count_and_warn(
                &mut self.state.faults.rejected_steps,
                "plant step with invalid dt ignored",
            );
            return;
        }
        let command = if command.is_finite() {
            command
        } else {
            count_and_warn(
                &mut self.state.faults.nonfinite_commands,
                "non-finite wheel command replaced by zero",
            );
            WheelSpeeds::ZERO
        };
        let h = dt_s;
        let w0 = self.state.wheels;
        let (end, mean) = match &mut self.lag {
            Some(l) => {
                let a = l.advance(w0.left_rad_s, command.left_rad_s, h);
                let b = l.advance(w0.right_rad_s, command.right_rad_s, h);
                (
                    WheelSpeeds::new(a.end_rad_s, b.end_rad_s),
                    WheelSpeeds::new(a.mean_rad_s, b.mean_rad_s),
                )
            }
            None => (command, command),
        };
        let m = self.motion(mean);

        let p = self.state.pose;
        let half = 0.5 * m.yaw_rate_rad_s * h;
        let (s, c) = (p.heading_rad + half).sin_cos();
        let (sh, ch) = half.sin_cos();
        let arc = h * sinc(half, sh);
        self.heading_sc = (s * ch + c * sh, c * ch - s * sh);
        let dx = arc * (c * m.speed_mps - s * m.side_slip_mps) + h * m.current[0];
        let dy = arc * (s * m.speed_mps + c * m.side_slip_mps) + h * m.current[1];

        let st = &mut self.state;
        st.pose = Pose::new(p.x_m + dx, p.y_m + dy, p.heading_rad + 2.0 * half);
        st.wheels = end;
        st.wheel_angles.left_rad += mean.left_rad_s * h;
        st.wheel_angles.right_rad += mean.right_rad_s * h;
        st.distance_m += (dx * dx + dy * dy).sqrt();
        st.time_s += h;
        self.record_velocities(&m, [dx / h, dy / h]);
        if let Some(cur) = &mut self.current {
            cur.advance(h);
        }
    }

    /// Track speeds and body velocities for the given wheel speeds at the current pose.
    fn motion(&mut self, w: WheelSpeeds) -> Motion {
        let p = self.state.pose;
        let (sinkage_l, sinkage_r) = match &self.sinkage {
            Some(f) => {
                // Each track samples the ground under its own centre line.
                let (s, c) = self.heading_sc;
                let (ox, oy) = (-s * self.half_gauge_m, c * self.half_gauge_m);
                let [cl, cr] = &mut self.sinkage_cache;
                (
                    f.fraction_cached(p.x_m + ox, p.y_m + oy, cl),
                    f.fraction_cached(p.x_m - ox, p.y_m - oy, cr),
                )
            }
            None => (0.0, 0.0),
        };
        let faults = &mut self.state.faults;
        let mut track = |resp: &dyn TrackResponse, w: f64, factor: f64, sink: f64| {
            let v = resp.track_speed_mps(w);
            if v.is_finite() {
                v * factor * (1.0 - sink)
            } else {
                count_and_warn(
                    &mut faults.nonfinite_track_speeds,
                    "track response returned a non-finite speed; using 0",
                );
                0.0
            }
        };
        let vl = track(self.left.as_ref(), w.left_rad_s, self.factor[0], sinkage_l);
        let vr = track(
            self.right.as_ref(),
            w.right_rad_s,
            self.factor[1],
            sinkage_r,
        );
        let speed = 0.5 * (vl + vr);
        let yaw_rate = (vr - vl) / self.yaw_gauge_m;
        // The vehicle is held on the bed by the shear resistance of its tracks; a small side
        // force (the current's drag) only tilts the direction in which sliding tracks slip, so
        // the drift it causes grows with the tracks' speed and vanishes at rest.
        let held = (vl.abs().max(vr.abs()) / CURRENT_FULL_FROM_MPS).min(1.0);
        let current = self
            .current
            .as_ref()
            .map_or([0.0; 2], |c| c.velocity_mps().map(|v| v * held));
        let side_slip = -self.side_slip_gain_s * speed * yaw_rate;
        Motion {
            left_mps: vl,
            right_mps: vr,
            sinkage: [sinkage_l, sinkage_r],
            speed_mps: speed,
            yaw_rate_rad_s: yaw_rate,
            side_slip_mps: side_slip,
            current,
        }
    }

    fn record_velocities(&mut self, m: &Motion, ground: [f64; 2]) {
        let st = &mut self.state;
        st.left_track_mps = m.left_mps;
        st.right_track_mps = m.right_mps;
        st.left_sinkage_fraction = m.sinkage[0];
        st.right_sinkage_fraction = m.sinkage[1];
        st.body = BodyRates {
            speed_mps: m.speed_mps,
            yaw_rate_rad_s: m.yaw_rate_rad_s,
        };
        st.side_slip_mps = m.side_slip_mps;
        st.current_east_mps = m.current[0];
        st.current_north_mps = m.current[1];
        st.ground_east_mps = ground[0];
        st.ground_north_mps = ground[1];
    }
}

/// Velocities of one substep.
struct Motion {
    left_mps: f64,
    right_mps: f64,
    sinkage: [f64; 2],
    speed_mps: f64,
    yaw_rate_rad_s: f64,
    side_slip_mps: f64,
    current: [f64; 2],
}

#[cfg(test)]
#[path = "plant_tests.rs"]
mod tests;
