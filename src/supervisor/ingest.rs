//! How the supervisor takes in sensor inputs: odometry, INS heading and position fixes into the
//! pose filter (or the raw pass-through with dead reckoning), feeding the watchdogs on the way.

use super::{Supervisor, SupervisorError};
use crate::estimate::{PoseFilter, PositionSource, UpdateOutcome};
use crate::inputs::{SensorInput, Stamped, Track};
use crate::model::{Pose, wrap_angle};
use std::time::Duration;

impl Supervisor {
    fn track_speed(&self, track: Track, wheel_rad_s: f64) -> f64 {
        if !self.cfg.correction {
            return self.cfg.vehicle.wheel_radius_m * wheel_rad_s;
        }
        match track {
            Track::Left => self.calibration.left.track_speed_mps(wheel_rad_s),
            Track::Right => self.calibration.right.track_speed_mps(wheel_rad_s),
        }
    }

    /// Takes in one sensor input as it arrives: the estimator runs at sensor rate, so the
    /// control tick (`step_with`) only advances it to the tick time and runs the controller.
    /// Feeding inputs here one by one or all at once to `step_with` gives the same result.
    pub fn ingest(&mut self, s: &Stamped) {
        let t = s.received_at;
        match s.input {
            SensorInput::Encoder {
                track,
                wheel_speed_rad_s,
                ..
            } => {
                if !wheel_speed_rad_s.is_finite() {
                    self.reject_invalid("encoder");
                    return;
                }
                match self.filter.as_mut() {
                    Some(f) => f.predict_to(t, self.odometry),
                    None => self.dead_reckon(t),
                }
                let i = match track {
                    Track::Left => 0,
                    Track::Right => 1,
                };
                self.watch.saw_encoder(track, t);
                self.latest.wheel_rad_s[i] = Some(wheel_speed_rad_s);
                if let [Some(l), Some(r)] = self.latest.wheel_rad_s {
                    let (vl, vr) = (
                        self.track_speed(Track::Left, l),
                        self.track_speed(Track::Right, r),
                    );
                    self.odometry = self.cfg.vehicle.body_rates_from_tracks(vl, vr);
                }
                self.counters.accepted += 1;
            }
            SensorInput::InsAttitude {
                heading_rad,
                heading_sigma_rad,
                ..
            } => {
                if !(heading_rad.is_finite() && heading_sigma_rad.is_finite()) {
                    self.reject_invalid("ins attitude");
                    return;
                }
                self.watch.saw_attitude(t);
                let h = match self.unwrapped_heading {
                    Some(prev) => prev + wrap_angle(heading_rad - prev),
                    None => heading_rad,
                };
                self.unwrapped_heading = Some(h);
                self.latest.heading_rad = Some(h);
                if let Some(f) = self.filter.as_mut() {
                    f.predict_to(t, self.odometry);
                    let out = f.update_heading(t, heading_rad, heading_sigma_rad);
                    self.count(out);
                } else {
                    self.counters.accepted += 1;
                }
            }
            SensorInput::InsPosition {
                east_m,
                north_m,
                sigma_m,
                valid_at,
            } => self.ingest_fix(t, PositionSource::Ins, valid_at, east_m, north_m, sigma_m),
            SensorInput::UsblFix {
                east_m,
                north_m,
                sigma_m,
                valid_at,
            } => self.ingest_fix(t, PositionSource::Usbl, valid_at, east_m, north_m, sigma_m),
        }
    }

    fn ingest_fix(
        &mut self,
        t: Duration,
        source: PositionSource,
        valid_at: Duration,
        east_m: f64,
        north_m: f64,
        sigma_m: f64,
    ) {
        if !(east_m.is_finite() && north_m.is_finite() && sigma_m.is_finite()) {
            self.reject_invalid("position fix");
            return;
        }
        self.watch.saw_fix(t);
        // The raw pass-through (plain MPC) trusts only the INS position; USBL fixes are late
        // and metres off, so without a filter they would make things worse.
        if matches!(source, PositionSource::Ins) || self.latest.position.is_none() {
            self.latest.position = Some((east_m, north_m));
            self.reckoned_to = t;
        }
        if let Some(f) = self.filter.as_mut() {
            f.predict_to(t, self.odometry);
            let out = f.update_position(source, valid_at, east_m, north_m, sigma_m);
            self.count(out);
        } else {
            self.counters.accepted += 1;
        }
    }

    /// Advances the raw position with the held odometry (pass-through mode only), so a 10 Hz
    /// control loop on 1 Hz fixes does not act on a position up to a second old.
    fn dead_reckon(&mut self, t: Duration) {
        if t <= self.reckoned_to {
            return;
        }
        let dt_s = (t - self.reckoned_to).as_secs_f64();
        self.reckoned_to = t;
        if let (Some((x, y)), Some(h)) = (self.latest.position, self.latest.heading_rad) {
            let p = crate::model::euler_step_rates(Pose::new(x, y, h), self.odometry, dt_s);
            self.latest.position = Some((p.x_m, p.y_m));
        }
    }

    fn reject_invalid(&mut self, what: &'static str) {
        self.counters.rejected_invalid += 1;
        tracing::warn!(input = what, "non-finite sensor value rejected");
    }

    fn count(&mut self, out: UpdateOutcome) {
        match out {
            UpdateOutcome::Accepted { .. } => self.counters.accepted += 1,
            UpdateOutcome::RejectedOutlier { .. } => self.counters.rejected_outlier += 1,
            UpdateOutcome::TooOld => self.counters.rejected_too_old += 1,
            UpdateOutcome::Invalid => self.counters.rejected_invalid += 1,
        }
    }

    /// Starts the filter once heading and position are both known.
    pub(super) fn try_initialise(&mut self, now: Duration) -> Result<(), SupervisorError> {
        if self.filter.is_some() {
            return Ok(());
        }
        let (Some(kind), Some(h), Some((x, y))) = (
            self.cfg.controller.estimator(),
            self.latest.heading_rad,
            self.latest.position,
        ) else {
            return Ok(());
        };
        let start = Pose::new(x, y, h);
        self.filter = Some(if self.cfg.controller.estimates_disturbance() {
            PoseFilter::with_disturbance(
                kind,
                &self.cfg.estimator,
                self.cfg.vehicle.gauge_m,
                start,
                None,
                now,
            )?
        } else {
            PoseFilter::new(kind, &self.cfg.estimator, start, None, now)?
        });
        Ok(())
    }

    pub(super) fn current_pose(&mut self, now: Duration) -> Option<Pose> {
        match self.filter.as_mut() {
            Some(f) => {
                f.predict_to(now, self.odometry);
                Some(f.pose())
            }
            None if self.cfg.controller.estimator().is_none() => {
                self.dead_reckon(now);
                let (x, y) = self.latest.position?;
                Some(Pose::new(x, y, self.latest.heading_rad?))
            }
            None => None,
        }
    }
}
