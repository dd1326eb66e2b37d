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
        if self.joined.is_some() || self.clock.cycle() != 0 {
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
        let period_s = self.cfg.period.as_secs_f64();
        let step_m = js.speed_mps * period_s;
        let planned = join::plan(&route, p, &js.cfg.params()).and_then(|j| {
            // The mission's own length in cycles, less the route the join skips, plus the join.
            let skipped = (j.joined_at_route_m / step_m).round() as usize;
            let cycles = self
                .reference
                .cycles()
                .saturating_sub(skipped)
                .saturating_add((j.join_length_m / step_m).ceil() as usize)
                .max(1);
            let pad = self.reference.len().saturating_sub(self.reference.cycles());
            let r = Reference::sample(
                &j.path,
                &self.cfg.vehicle,
                js.speed_mps,
                period_s,
                cycles,
                pad,
            )?;
            Ok((j, r))
        });
        match planned {
            Ok((j, reference)) => {
                let joined_cycle = (j.join_length_m / step_m).ceil() as usize;
                self.segment_ends = j.path.segment_end_cycles(step_m, reference.cycles());
                if let Some(rp) = self.replan.as_mut() {
                    rp.replanner.restart_on(j.path.clone());
                }
                tracing::info!(
                    offset_m = offset,
                    heading_err_deg = heading_err.to_degrees(),
                    join_length_m = j.join_length_m,
                    joined_at_route_m = j.joined_at_route_m,
                    "starting beside the route: joining it"
                );
                self.reference = reference;
                self.joined = Some(JoinReport {
                    offset_m: offset,
                    heading_err_rad: heading_err,
                    join_length_m: j.join_length_m,
                    joined_at_route_m: j.joined_at_route_m,
                    joined_cycle,
                });
            }
            Err(e) => {
                tracing::error!(error = %e, "cannot join the route from the start pose");
                self.join_blocked = true;
            }
        }
    }

    /// The join the mission started with; `None` when it started on the route.
    pub fn join_report(&self) -> Option<JoinReport> {
        self.joined
    }
}
