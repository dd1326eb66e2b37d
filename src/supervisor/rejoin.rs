//! Joining the route at the start of a mission from a pose beside it (`route::join`): the
//! reference is re-sampled from the join path plus the rest of the route before the first
//! driving tick tracks anything.

use super::Supervisor;
use crate::model::{Pose, wrap_angle};
use crate::route::join::{self, JoinConfig};
use crate::route::path::{Path, Reference};
use serde::Serialize;

/// What the supervisor needs to join its route.
pub(super) struct JoinSetup {
    pub cfg: JoinConfig,
    /// The route as planned (the re-planner's, when re-planning is on, is used instead).
    pub route: Path,
    pub speed_mps: f64,
}

/// The join the mission started with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct JoinReport {
    /// Distance from the start pose to the route (m).
    pub offset_m: f64,
    /// Heading error at the start against the route's first sample (rad).
    pub heading_err_rad: f64,
    /// Length of the join path (m) and where on the route it meets it (m).
    pub join_length_m: f64,
    pub joined_at_route_m: f64,
    /// First cycle of the route proper on the joined reference.
    pub joined_cycle: usize,
}

impl Supervisor {
    /// Joins the planned route from the start pose, when it is beside the route (see
    /// [`JoinConfig::wants_join`]). Once per mission, at the first start; a refusal (too far,
    /// no path) blocks the route: the start becomes a stop (`route_blocked`).
    pub(super) fn join_at_start(&mut self, pose: Option<&Pose>) {
        if self.joined.is_some() || self.clock.cycle() != 0 || self.resumed() {
            return;
        }
        // A start after a fault reset tries again from where the vehicle is now.
        self.join_blocked = false;
        let (Some(js), Some(p)) = (self.join.as_ref(), pose.filter(|p| p.is_finite())) else {
            return;
        };
        let first = self.reference.pose(0);
        let (along, cross) = p.along_cross_error(&first);
        let offset = along.hypot(cross);
        let heading_err = wrap_angle(p.heading_rad - first.heading_rad);
        if !js.cfg.wants_join(offset, heading_err) {
            return;
        }
        let route = self
            .replan
            .as_ref()
            .map_or_else(|| js.route.clone(), |r| r.replanner.path().clone());
        let step_m = js.speed_mps * self.cfg.period.as_secs_f64();
        let speed_mps = js.speed_mps;
        let planned = join::plan(&route, p, &js.cfg.params()).and_then(|j| {
            self.install_joined(
                &j.path,
                j.joined_at_route_m,
                j.join_length_m,
                speed_mps,
                false,
            )?;
            Ok(j)
        });
        match planned {
            Ok(j) => {
                tracing::info!(
                    offset_m = offset,
                    heading_err_deg = heading_err.to_degrees(),
                    join_length_m = j.join_length_m,
                    joined_at_route_m = j.joined_at_route_m,
                    "starting beside the route: joining it"
                );
                self.joined = Some(JoinReport {
                    offset_m: offset,
                    heading_err_rad: heading_err,
                    join_length_m: j.join_length_m,
                    joined_at_route_m: j.joined_at_route_m,
                    joined_cycle: (j.join_length_m / step_m).ceil() as usize,
                });
            }
            Err(e) => {
                tracing::error!(error = %e, "cannot join the route from the start pose");
                self.join_blocked = true;
            }
        }
    }

    /// Tracks `path` from now on: a join of `join_length_m`, then the route from `joined_at_m`
    /// on. Its length in cycles is the mission's, less the route skipped, plus the join; its
    /// segment ends replace the route's, and the re-planner continues on it. `from_rest`: the
    /// reference accelerates from zero at 40 % of the wheels' rate limit (and is that much
    /// longer), for a vehicle that starts standing anywhere on the route: in a 10 m turn the
    /// outer track needs ~1.2× that, and the MPC keeps the rest to correct with.
    pub(super) fn install_joined(
        &mut self,
        path: &Path,
        joined_at_m: f64,
        join_length_m: f64,
        speed_mps: f64,
        from_rest: bool,
    ) -> Result<(), crate::route::path::RouteError> {
        let period_s = self.cfg.period.as_secs_f64();
        let step_m = speed_mps * period_s;
        let skipped = (joined_at_m / step_m).round() as usize;
        let accel_mps2 =
            0.4 * self.cfg.limits.du_max_rad_s / period_s * self.cfg.vehicle.wheel_radius_m;
        // A ramp to v at a costs v / (2a) against driving at v from the start.
        let ramp_cycles = if from_rest {
            (speed_mps / (2.0 * accel_mps2) / period_s).ceil() as usize
        } else {
            0
        };
        let cycles = self
            .reference
            .cycles()
            .saturating_sub(skipped)
            .saturating_add((join_length_m / step_m).ceil() as usize)
            .saturating_add(ramp_cycles)
            .max(1);
        let pad = self.reference.len().saturating_sub(self.reference.cycles());
        let (vehicle, period) = (&self.cfg.vehicle, period_s);
        let reference = if from_rest {
            Reference::sample_from_rest(path, vehicle, speed_mps, period, cycles, pad, accel_mps2)?
        } else {
            Reference::sample(path, vehicle, speed_mps, period, cycles, pad)?
        };
        self.segment_ends = path.segment_end_cycles(step_m, reference.cycles());
        if let Some(rp) = self.replan.as_mut() {
            rp.replanner.restart_on(path.clone());
        }
        self.reference = reference;
        Ok(())
    }

    /// The join the mission started with; `None` when it started on the route.
    pub fn join_report(&self) -> Option<JoinReport> {
        self.joined
    }
}
