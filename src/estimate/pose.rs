//! Vehicle pose filter, state [x, y, φ] (EKF form of the paper's KF/AKF, Eq. 13–20): odometry
//! prediction, INS heading and INS/USBL position updates with Mahalanobis gating, and replay of
//! delayed fixes from a bounded history.
//!
//! Prediction: the corrected track speeds give body rates (v, φ̇), held constant over the step;
//! the mean follows the exact arc of the unicycle (so one long step equals many short ones), the
//! covariance the arc's Jacobian F = [[1, 0, −Δy], [0, 1, Δx], [0, 0, 1]] — the paper's A_k with
//! T v sin φ replaced by the arc's displacement. The paper's B maps wheel speeds; here the input
//! is already body rates, so its uncertainty enters as along/cross-track and heading process
//! noise growing with distance, turned angle and time (see `EstimatorConfig`).
//!
//! Delayed fixes: every event (odometry step or measurement) is stored with the filter state
//! after it. A fix valid at `t` in the past is inserted after the events at ≤ t (splitting the
//! odometry step that spans t), and every later event — odometry and measurements, including
//! gating and adaptation — is re-applied. The result is the same, operation for operation, as if
//! the fix had arrived on time.

use super::adaptive::{ChannelOutcome, ChannelParams, ChannelState};
use super::config::EstimatorConfig;
use super::history::{Entry, History};
use super::kalman::LinearKf;
use super::motion::{
    self, CURRENT_E, CURRENT_N, DisturbanceModel, PHI, ProcessNoise, SLIP_L, SLIP_R, STATE,
    StateVec, X, Y, YAW_EFF,
};
use super::{Channel, EstimateError, EstimatorKind, FilterStats, UpdateOutcome};
use crate::model::{BodyRates, Pose, wrap_angle};
use nalgebra::Vector3;
use nalgebra::{Matrix2, Matrix3, SMatrix, Vector1, Vector2};
use serde::{Deserialize, Serialize};
use std::time::Duration;
use tracing::warn;

/// Which sensor a position fix comes from (each has its own noise channel).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PositionSource {
    Ins,
    Usbl,
}

impl PositionSource {
    pub fn channel(self) -> Channel {
        match self {
            PositionSource::Ins => Channel::InsPosition,
            PositionSource::Usbl => Channel::Usbl,
        }
    }
}

/// The R a channel would use for its next sample (stated like its last one), after adaptation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MeasurementNoise {
    Heading { var_rad2: f64 },
    Position { cov_m2: Matrix2<f64> },
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Params {
    kind: EstimatorKind,
    process: ProcessNoise,
    disturbance: Option<DisturbanceModel>,
    heading: ChannelParams,
    ins: ChannelParams,
    usbl: ChannelParams,
    history: Duration,
}

/// Everything that evolves with events; snapshotted after each one.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Core {
    t: Duration,
    kf: Kf,
    heading: ChannelState<1>,
    ins: ChannelState<2>,
    usbl: ChannelState<2>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Event {
    /// Odometry held over (previous event time, this event time].
    Predict(BodyRates),
    Heading {
        heading_rad: f64,
        sigma_rad: f64,
    },
    Position {
        source: PositionSource,
        east_m: f64,
        north_m: f64,
        sigma_m: f64,
    },
}

/// The filter proper: pose only (the paper's KF/AKF, 3 states) or pose and disturbances (8).
/// Stored by value in every history entry (a fixed ring, copied on replay): boxing the large
/// variant would allocate per event.
#[derive(Debug, Clone, Copy, PartialEq)]
#[allow(clippy::large_enum_variant)]
enum Kf {
    Pose(LinearKf<3>),
    Disturbed(LinearKf<STATE>),
}

/// H of the heading (picks φ) and of a position fix (picks x, y) for an N-state filter.
fn h_heading<const N: usize>() -> SMatrix<f64, 1, N> {
    let mut h = SMatrix::zeros();
    h[(0, PHI)] = 1.0;
    h
}

fn h_position<const N: usize>() -> SMatrix<f64, 2, N> {
    let mut h = SMatrix::zeros();
    h[(0, X)] = 1.0;
    h[(1, Y)] = 1.0;
    h
}

impl Kf {
    fn get(&self, i: usize) -> f64 {
        match self {
            Kf::Pose(k) => k.state()[i],
            Kf::Disturbed(k) => k.state()[i],
        }
    }

    fn var(&self, i: usize) -> f64 {
        match self {
            Kf::Pose(k) => k.covariance()[(i, i)],
            Kf::Disturbed(k) => k.covariance()[(i, i)],
        }
    }

    fn pose_covariance(&self) -> Matrix3<f64> {
        match self {
            Kf::Pose(k) => *k.covariance(),
            Kf::Disturbed(k) => k.covariance().fixed_view::<3, 3>(0, 0).into_owned(),
        }
    }
}

impl Core {
    /// Applies one event at time `t`: `Ok(None)` for odometry, the channel's verdict for a
    /// measurement. On error the state is unchanged (odometry still advances the time, so that
    /// later events keep their place).
    fn apply(
        &mut self,
        p: &Params,
        t: Duration,
        ev: &Event,
    ) -> Result<Option<ChannelOutcome>, EstimateError> {
        match *ev {
            Event::Predict(rates) => {
                let dt_s = t.saturating_sub(self.t).as_secs_f64();
                self.t = t;
                let d = p.disturbance.as_ref();
                match &mut self.kf {
                    Kf::Pose(k) => motion::propagate(k, &p.process, None, rates, dt_s),
                    Kf::Disturbed(k) => motion::propagate(k, &p.process, d, rates, dt_s),
                }
                .map(|()| None)
            }
            Event::Heading {
                heading_rad,
                sigma_rad,
            } => {
                let eps = Vector1::new(wrap_angle(heading_rad - self.kf.get(PHI)));
                let (ch, cp) = (&mut self.heading, &p.heading);
                match &mut self.kf {
                    Kf::Pose(k) => ch.process(p.kind, cp, k, eps, &h_heading(), sigma_rad),
                    Kf::Disturbed(k) => ch.process(p.kind, cp, k, eps, &h_heading(), sigma_rad),
                }
                .map(Some)
            }
            Event::Position {
                source,
                east_m,
                north_m,
                sigma_m,
            } => {
                let eps = Vector2::new(east_m - self.kf.get(X), north_m - self.kf.get(Y));
                let (ch, cp) = match source {
                    PositionSource::Ins => (&mut self.ins, &p.ins),
                    PositionSource::Usbl => (&mut self.usbl, &p.usbl),
                };
                match &mut self.kf {
                    Kf::Pose(k) => ch.process(p.kind, cp, k, eps, &h_position(), sigma_m),
                    Kf::Disturbed(k) => ch.process(p.kind, cp, k, eps, &h_position(), sigma_m),
                }
                .map(Some)
            }
        }
    }
}

/// Estimated disturbances (see `motion.rs`): current velocity over ground and the slip fraction
/// of each track (true track speed = (1 + slip)·corrected) and the skid-steering efficiency, each
/// with its 1-σ.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DisturbanceEstimate {
    pub current_east_mps: f64,
    pub current_north_mps: f64,
    pub slip_left: f64,
    pub slip_right: f64,
    /// Skid-steering efficiency: yaw rate = (1 + this)·(track-speed difference)/B.
    pub yaw_efficiency: f64,
    pub sigma_current_east_mps: f64,
    pub sigma_current_north_mps: f64,
    pub sigma_slip_left: f64,
    pub sigma_slip_right: f64,
    pub sigma_yaw_efficiency: f64,
}

/// The vehicle's pose estimator (KF or AKF). All methods are allocation-free: the history is a
/// fixed-capacity ring allocated in [`PoseFilter::new`].
#[derive(Debug, Clone)]
pub struct PoseFilter {
    params: Params,
    core: Core,
    history: History<Event, Core>,
    stats: FilterStats,
}

impl PoseFilter {
    /// The paper's pose filter. `initial_sigma` (east m, north m, heading rad) overrides the
    /// config's initial sigmas.
    pub fn new(
        kind: EstimatorKind,
        cfg: &EstimatorConfig,
        initial: Pose,
        initial_sigma: Option<[f64; 3]>,
        t0: Duration,
    ) -> Result<Self, EstimateError> {
        Self::build(kind, cfg, None, initial, initial_sigma, t0)
    }

    /// The offset-free filter: the pose plus the ocean current and per-track slip
    /// (`cfg.disturbance`), estimated from the same sensors. `gauge_m` splits odometry into
    /// track speeds.
    pub fn with_disturbance(
        kind: EstimatorKind,
        cfg: &EstimatorConfig,
        gauge_m: f64,
        initial: Pose,
        initial_sigma: Option<[f64; 3]>,
        t0: Duration,
    ) -> Result<Self, EstimateError> {
        let d = DisturbanceModel::new(&cfg.disturbance, gauge_m)?;
        Self::build(kind, cfg, Some(d), initial, initial_sigma, t0)
    }

    fn build(
        kind: EstimatorKind,
        cfg: &EstimatorConfig,
        disturbance: Option<DisturbanceModel>,
        initial: Pose,
        initial_sigma: Option<[f64; 3]>,
        t0: Duration,
    ) -> Result<Self, EstimateError> {
        cfg.validate()?;
        if !initial.is_finite() {
            return Err(EstimateError::NonFinite {
                what: "initial pose",
            });
        }
        let sigma = initial_sigma.unwrap_or([
            cfg.initial_sigma_position_m,
            cfg.initial_sigma_position_m,
            cfg.initial_sigma_heading_rad,
        ]);
        if let Some(&bad) = sigma.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
            return Err(EstimateError::OutOfRange {
                field: "initial_sigma",
                value: bad,
                allowed: "finite and > 0",
            });
        }
        let kf = match &disturbance {
            None => Kf::Pose(LinearKf::new(
                Vector3::new(initial.x_m, initial.y_m, initial.heading_rad),
                Matrix3::from_diagonal(&Vector3::from(sigma.map(|s| s * s))),
            )?),
            Some(d) => {
                let mut x0 = StateVec::zeros();
                x0[X] = initial.x_m;
                x0[Y] = initial.y_m;
                x0[PHI] = initial.heading_rad;
                Kf::Disturbed(LinearKf::new(
                    x0,
                    motion::initial_covariance(sigma, Some(d)),
                )?)
            }
        };
        let params = Params {
            kind,
            disturbance,
            process: ProcessNoise::of(cfg, disturbance.is_some()),
            heading: cfg.heading_params(),
            ins: cfg.position_params(&cfg.ins_position),
            usbl: cfg.position_params(&cfg.usbl),
            history: Duration::from_secs_f64(cfg.history_s),
        };
        let core = Core {
            t: t0,
            kf,
            heading: ChannelState::new(&params.heading)?,
            ins: ChannelState::new(&params.ins)?,
            usbl: ChannelState::new(&params.usbl)?,
        };
        Ok(Self {
            params,
            core,
            history: History::new(cfg.history_capacity, core, t0),
            stats: FilterStats::default(),
        })
    }

    /// New process noises (a reload): the state, covariance and history are kept; later
    /// predictions (and replays of delayed fixes) use the new values. Validated first.
    pub fn set_process_noise(&mut self, cfg: &EstimatorConfig) -> Result<(), EstimateError> {
        cfg.validate()?;
        self.params.process = ProcessNoise::of(cfg, self.params.disturbance.is_some());
        Ok(())
    }

    /// Propagates from the filter's time to `t` with `odometry` (from the corrected track speeds)
    /// held constant since the previous call. Earlier `t` or non-finite odometry: ignored, counted.
    pub fn predict_to(&mut self, t: Duration, odometry: BodyRates) {
        if !(odometry.speed_mps.is_finite() && odometry.yaw_rate_rad_s.is_finite()) {
            self.stats.invalid_predicts += 1;
            // Counted always, logged at counts 1, 2, 4, …: a stuck sender must not flood the log.
            if self.stats.invalid_predicts.is_power_of_two() {
                warn!(
                    speed_mps = odometry.speed_mps,
                    yaw_rate_rad_s = odometry.yaw_rate_rad_s,
                    count = self.stats.invalid_predicts,
                    "estimator: non-finite odometry ignored"
                );
            }
            return;
        }
        if t < self.core.t {
            self.stats.stale_predicts += 1;
            if self.stats.stale_predicts.is_power_of_two() {
                warn!(
                    t_s = t.as_secs_f64(),
                    filter_t_s = self.core.t.as_secs_f64(),
                    count = self.stats.stale_predicts,
                    "estimator: odometry older than the filter time ignored"
                );
            }
            return;
        }
        if t == self.core.t {
            return;
        }
        let ev = Event::Predict(odometry);
        if let Err(e) = self.core.apply(&self.params, t, &ev) {
            self.stats.invalid_predicts += 1;
            warn!(error = %e, "estimator: prediction failed; state kept");
        }
        self.push_event(t, ev);
    }

    /// Appends an event that was applied at the end of the history, and folds what has left
    /// the history window — in batches: events are kept up to `FOLD_SLACK` longer, so that the
    /// ~1 KB base snapshot is copied once per batch instead of once per event. Measurements are
    /// still refused by the window itself (`measure`), so the slack changes no result.
    fn push_event(&mut self, t: Duration, event: Event) {
        const FOLD_SLACK: Duration = Duration::from_millis(500);
        self.history.make_room(1);
        self.history.push(Entry {
            t,
            event,
            after: self.core,
        });
        let cutoff = t.saturating_sub(self.params.history);
        if self.history.oldest_time().saturating_add(FOLD_SLACK) < cutoff {
            self.history.forget_before(cutoff);
        }
    }

    /// INS heading (any 2π branch; the innovation is wrapped to (−π, π]) valid at `t`. A `t`
    /// in the past is handled like a delayed fix; a `t` ahead of the filter time (odometry not
    /// yet there) is applied at the filter time.
    pub fn update_heading(
        &mut self,
        t: Duration,
        heading_rad: f64,
        sigma_rad: f64,
    ) -> UpdateOutcome {
        if !(heading_rad.is_finite() && sigma_rad.is_finite() && sigma_rad > 0.0) {
            warn!(heading_rad, sigma_rad, "estimator: invalid heading ignored");
            return self.invalid_input(Channel::Heading);
        }
        self.measure(
            Channel::Heading,
            t,
            Event::Heading {
                heading_rad,
                sigma_rad,
            },
        )
    }

    /// Position fix describing the moment `valid_at` (USBL fixes arrive 3–7 s late): applied in
    /// the past and re-propagated to the present. Older than the history: `TooOld`; ahead of the
    /// filter time: applied at the filter time. Replayed later measurements are re-gated (their
    /// verdict may change; the statistics keep the first verdict).
    pub fn update_position(
        &mut self,
        source: PositionSource,
        valid_at: Duration,
        east_m: f64,
        north_m: f64,
        sigma_m: f64,
    ) -> UpdateOutcome {
        let channel = source.channel();
        if !(east_m.is_finite() && north_m.is_finite() && sigma_m.is_finite() && sigma_m > 0.0) {
            warn!(
                ?source,
                east_m, north_m, sigma_m, "estimator: invalid position fix ignored"
            );
            return self.invalid_input(channel);
        }
        self.measure(
            channel,
            valid_at,
            Event::Position {
                source,
                east_m,
                north_m,
                sigma_m,
            },
        )
    }

    /// Current estimate; the heading is continuous (not wrapped).
    pub fn pose(&self) -> Pose {
        let k = &self.core.kf;
        Pose::new(k.get(X), k.get(Y), k.get(PHI))
    }

    /// Covariance of [x, y, φ].
    pub fn covariance(&self) -> Matrix3<f64> {
        self.core.kf.pose_covariance()
    }

    /// The current and slip estimates with their 1-σ, when the filter estimates them.
    pub fn disturbance(&self) -> Option<DisturbanceEstimate> {
        let Kf::Disturbed(_) = self.core.kf else {
            return None;
        };
        let k = &self.core.kf;
        let sd = |i: usize| k.var(i).max(0.0).sqrt();
        Some(DisturbanceEstimate {
            current_east_mps: k.get(CURRENT_E),
            current_north_mps: k.get(CURRENT_N),
            slip_left: k.get(SLIP_L),
            slip_right: k.get(SLIP_R),
            yaw_efficiency: k.get(YAW_EFF),
            sigma_current_east_mps: sd(CURRENT_E),
            sigma_current_north_mps: sd(CURRENT_N),
            sigma_slip_left: sd(SLIP_L),
            sigma_slip_right: sd(SLIP_R),
            sigma_yaw_efficiency: sd(YAW_EFF),
        })
    }

    /// Covariance of the whole state (pose and disturbances), for observability checks.
    #[cfg(test)]
    pub(crate) fn state_covariance(&self) -> Option<&motion::StateMat> {
        match &self.core.kf {
            Kf::Disturbed(k) => Some(k.covariance()),
            Kf::Pose(_) => None,
        }
    }

    pub fn time(&self) -> Duration {
        self.core.t
    }

    pub fn kind(&self) -> EstimatorKind {
        self.params.kind
    }

    pub fn stats(&self) -> &FilterStats {
        &self.stats
    }

    /// The channel's current R (adapted in AKF mode); `None` before its first sample.
    pub fn measurement_noise(&self, channel: Channel) -> Option<MeasurementNoise> {
        let (p, c) = (&self.params, &self.core);
        match channel {
            Channel::Heading => {
                c.heading
                    .last_noise(p.kind, &p.heading)
                    .map(|r| MeasurementNoise::Heading {
                        var_rad2: r[(0, 0)],
                    })
            }
            Channel::InsPosition => c
                .ins
                .last_noise(p.kind, &p.ins)
                .map(|cov_m2| MeasurementNoise::Position { cov_m2 }),
            Channel::Usbl => c
                .usbl
                .last_noise(p.kind, &p.usbl)
                .map(|cov_m2| MeasurementNoise::Position { cov_m2 }),
        }
    }

    /// Stored events (bounded by the configured capacity).
    pub fn history_len(&self) -> usize {
        self.history.len()
    }

    pub fn history_capacity(&self) -> usize {
        self.history.capacity()
    }
}

#[cfg(test)]
#[path = "pose/consistency_tests.rs"]
mod consistency_tests;
#[cfg(test)]
#[path = "pose/disturbance_tests.rs"]
mod disturbance_tests;
#[path = "pose/measure.rs"]
mod measure;
#[cfg(test)]
mod tests;
