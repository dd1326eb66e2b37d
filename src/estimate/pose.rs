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
use super::{Channel, EstimateError, EstimatorKind, FilterStats, UpdateOutcome};
use crate::model::{BodyRates, Pose, wrap_angle};
use nalgebra::{Matrix1x3, Matrix2, Matrix2x3, Matrix3, Vector1, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use std::time::Duration;
use tracing::{debug, warn};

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
struct ProcessNoise {
    along_m2_per_m: f64,
    cross_m2_per_m: f64,
    position_m2_per_s: f64,
    heading_rad2_per_s: f64,
    heading_rad2_per_rad: f64,
}

impl ProcessNoise {
    fn of(cfg: &EstimatorConfig) -> Self {
        Self {
            along_m2_per_m: cfg.along_track_var_m2_per_m,
            cross_m2_per_m: cfg.cross_track_var_m2_per_m,
            position_m2_per_s: cfg.position_var_m2_per_s,
            heading_rad2_per_s: cfg.heading_var_rad2_per_s,
            heading_rad2_per_rad: cfg.heading_var_rad2_per_rad,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Params {
    kind: EstimatorKind,
    process: ProcessNoise,
    heading: ChannelParams,
    ins: ChannelParams,
    usbl: ChannelParams,
    history: Duration,
}

/// Everything that evolves with events; snapshotted after each one.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Core {
    t: Duration,
    kf: LinearKf<3>,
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

const H_HEADING: Matrix1x3<f64> = Matrix1x3::new(0.0, 0.0, 1.0);
const H_POSITION: Matrix2x3<f64> = Matrix2x3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0);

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
                propagate(&mut self.kf, &p.process, rates, dt_s).map(|()| None)
            }
            Event::Heading {
                heading_rad,
                sigma_rad,
            } => {
                let eps = Vector1::new(wrap_angle(heading_rad - self.kf.state()[2]));
                self.heading
                    .process(p.kind, &p.heading, &mut self.kf, eps, &H_HEADING, sigma_rad)
                    .map(Some)
            }
            Event::Position {
                source,
                east_m,
                north_m,
                sigma_m,
            } => {
                let x = self.kf.state();
                let eps = Vector2::new(east_m - x[0], north_m - x[1]);
                let (ch, cp) = match source {
                    PositionSource::Ins => (&mut self.ins, &p.ins),
                    PositionSource::Usbl => (&mut self.usbl, &p.usbl),
                };
                ch.process(p.kind, cp, &mut self.kf, eps, &H_POSITION, sigma_m)
                    .map(Some)
            }
        }
    }
}

/// Exact arc for constant (v, φ̇) over `dt_s`, covariance through its Jacobian.
fn propagate(
    kf: &mut LinearKf<3>,
    q: &ProcessNoise,
    rates: BodyRates,
    dt_s: f64,
) -> Result<(), EstimateError> {
    if dt_s <= 0.0 {
        return Ok(());
    }
    let x = *kf.state();
    let dist_m = rates.speed_mps * dt_s;
    let dphi = rates.yaw_rate_rad_s * dt_s;
    let half = 0.5 * dphi;
    // sin(h)/h; the series is exact to rounding below 1e-4.
    let sinc = if half.abs() < 1e-4 {
        1.0 - half * half / 6.0
    } else {
        half.sin() / half
    };
    let (s, c) = (x[2] + half).sin_cos();
    let dx = dist_m * sinc * c;
    let dy = dist_m * sinc * s;
    let x_pred = Vector3::new(x[0] + dx, x[1] + dy, x[2] + dphi);
    let f = Matrix3::new(1.0, 0.0, -dy, 0.0, 1.0, dx, 0.0, 0.0, 1.0);
    let along = q.along_m2_per_m * dist_m.abs() + q.position_m2_per_s * dt_s;
    let cross = q.cross_m2_per_m * dist_m.abs() + q.position_m2_per_s * dt_s;
    let head = q.heading_rad2_per_s * dt_s + q.heading_rad2_per_rad * dphi.abs();
    // Along/cross-track variances rotated into east/north at the mid-step heading.
    let qxy = c * s * (along - cross);
    let qm = Matrix3::new(
        c * c * along + s * s * cross,
        qxy,
        0.0,
        qxy,
        s * s * along + c * c * cross,
        0.0,
        0.0,
        0.0,
        head,
    );
    kf.predict_with_mean(x_pred, &f, &qm)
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
    /// `initial_sigma` (east m, north m, heading rad) overrides the config's initial sigmas.
    pub fn new(
        kind: EstimatorKind,
        cfg: &EstimatorConfig,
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
        let p0 = Matrix3::from_diagonal(&Vector3::from(sigma.map(|s| s * s)));
        let x0 = Vector3::new(initial.x_m, initial.y_m, initial.heading_rad);
        let params = Params {
            kind,
            process: ProcessNoise::of(cfg),
            heading: cfg.heading_params(),
            ins: cfg.position_params(&cfg.ins_position),
            usbl: cfg.position_params(&cfg.usbl),
            history: Duration::from_secs_f64(cfg.history_s),
        };
        let core = Core {
            t: t0,
            kf: LinearKf::new(x0, p0)?,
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
        self.params.process = ProcessNoise::of(cfg);
        Ok(())
    }

    /// Propagates from the filter's time to `t` with `odometry` (from the corrected track speeds)
    /// held constant since the previous call. Earlier `t` or non-finite odometry: ignored, counted.
    pub fn predict_to(&mut self, t: Duration, odometry: BodyRates) {
        if !(odometry.speed_mps.is_finite() && odometry.yaw_rate_rad_s.is_finite()) {
            self.stats.invalid_predicts += 1;
            warn!(
                speed_mps = odometry.speed_mps,
                yaw_rate_rad_s = odometry.yaw_rate_rad_s,
                "estimator: non-finite odometry ignored"
            );
            return;
        }
        if t < self.core.t {
            self.stats.stale_predicts += 1;
            warn!(
                t_s = t.as_secs_f64(),
                filter_t_s = self.core.t.as_secs_f64(),
                "estimator: odometry older than the filter time ignored"
            );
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
        self.history.make_room(1);
        self.history.push(Entry {
            t,
            event: ev,
            after: self.core,
        });
        self.history
            .forget_before(t.saturating_sub(self.params.history));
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

    fn invalid_input(&mut self, channel: Channel) -> UpdateOutcome {
        self.stats.channel_mut(channel).invalid += 1;
        UpdateOutcome::Invalid
    }

    fn too_old(&mut self, channel: Channel, t: Duration) -> UpdateOutcome {
        self.stats.channel_mut(channel).too_old += 1;
        warn!(
            ?channel,
            valid_at_s = t.as_secs_f64(),
            filter_t_s = self.core.t.as_secs_f64(),
            "estimator: measurement older than the history ignored"
        );
        UpdateOutcome::TooOld
    }

    /// Inserts a measurement at `t` (clamped to the filter time) and replays what follows.
    fn measure(&mut self, channel: Channel, t: Duration, event: Event) -> UpdateOutcome {
        let now = self.core.t;
        if t.saturating_add(self.params.history) < now {
            return self.too_old(channel, t);
        }
        let t = t.min(now);
        self.history.make_room(2);
        if t < self.history.base_time() {
            return self.too_old(channel, t);
        }
        let i = self.history.index_after(t);
        let delayed = i < self.history.len();
        let prev = self.history.state_before(i);
        let mut at = i;
        if prev.t < t {
            // t falls inside an odometry step: split it with the same rates.
            let Some(&Entry {
                event: Event::Predict(rates),
                ..
            }) = self
                .history
                .find_from(i, |e| matches!(e, Event::Predict(_)))
            else {
                warn!(?channel, "estimator: no odometry step spans the fix time");
                self.stats.channel_mut(channel).invalid += 1;
                return UpdateOutcome::Invalid;
            };
            let split = Entry {
                t,
                event: Event::Predict(rates),
                after: prev,
            };
            if !self.history.insert(i, split) {
                self.stats.channel_mut(channel).invalid += 1;
                return UpdateOutcome::Invalid;
            }
            at = i + 1;
        }
        if !self.history.insert(
            at,
            Entry {
                t,
                event,
                after: prev,
            },
        ) {
            self.stats.channel_mut(channel).invalid += 1;
            return UpdateOutcome::Invalid;
        }
        let params = self.params;
        let mut verdict = None;
        let mut replayed = 0u64;
        self.core = self.history.replay_from(i, |k, t_k, ev, core| {
            let r = core.apply(&params, t_k, ev);
            if k == at {
                verdict = Some(r);
            } else {
                replayed += 1;
            }
        });
        self.stats.replayed_events += replayed;
        self.record(channel, t, delayed, verdict)
    }

    fn record(
        &mut self,
        channel: Channel,
        t: Duration,
        delayed: bool,
        verdict: Option<Result<Option<ChannelOutcome>, EstimateError>>,
    ) -> UpdateOutcome {
        let gate = match channel {
            Channel::Heading => self.params.heading.gate_nis,
            Channel::InsPosition => self.params.ins.gate_nis,
            Channel::Usbl => self.params.usbl.gate_nis,
        };
        let st = self.stats.channel_mut(channel);
        match verdict {
            Some(Ok(Some(ChannelOutcome::Accepted { nis, forced }))) => {
                st.accepted += 1;
                st.delayed += u64::from(delayed);
                if forced {
                    st.forced_accepts += 1;
                    warn!(
                        ?channel,
                        nis, gate, "estimator: re-acquiring after consecutive rejections"
                    );
                }
                UpdateOutcome::Accepted { nis }
            }
            Some(Ok(Some(ChannelOutcome::Rejected { nis }))) => {
                st.rejected_outliers += 1;
                if channel == Channel::Heading {
                    debug!(nis, gate, "estimator: heading outlier rejected");
                } else {
                    warn!(
                        ?channel,
                        nis,
                        gate,
                        valid_at_s = t.as_secs_f64(),
                        "estimator: position outlier rejected"
                    );
                }
                UpdateOutcome::RejectedOutlier { nis }
            }
            Some(Err(e)) => {
                st.invalid += 1;
                warn!(?channel, error = %e, "estimator: update failed; state kept");
                UpdateOutcome::Invalid
            }
            Some(Ok(None)) | None => {
                st.invalid += 1;
                warn!(?channel, "estimator: measurement was not applied");
                UpdateOutcome::Invalid
            }
        }
    }

    /// Current estimate; the heading is continuous (not wrapped).
    pub fn pose(&self) -> Pose {
        let x = self.core.kf.state();
        Pose::new(x[0], x[1], x[2])
    }

    pub fn covariance(&self) -> Matrix3<f64> {
        *self.core.kf.covariance()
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
mod tests;
