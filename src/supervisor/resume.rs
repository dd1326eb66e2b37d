//! Mission progress that survives a restart: how far along the planned route the vehicle has
//! got (metres of the route as planned, never decreasing), the snapshot `benthic run` persists
//! (`runtime/mission_keeper.rs`), and what a restarted supervisor does with it — wait for the
//! surface, then resume near the saved progress (joining the route from there on, never a lane
//! already driven) or restart the mission as new.
//!
//! Progress is the vehicle's estimate projected onto the planned route within a short window
//! ahead of the progress so far: a lawnmower's neighbouring lane is never mistaken for the one
//! being driven, a detour or a join (off the route) advances it as it goes along, and noise
//! never moves it back.

use super::Supervisor;
use crate::correction::Calibration;
use crate::inputs::ModeRequest;
use crate::model::{Pose, wrap_angle};
use crate::route::join;
use crate::route::obstacle::Obstacle;
use crate::route::path::{Path, Reference, Segment};
use crate::safety::{CommandEvents, Mode, StopReason};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::time::Duration;

/// The snapshot format written by this version.
pub const SNAPSHOT_VERSION: u32 = 1;

/// Farther than this from the route (m), the estimate does not move the progress (a vehicle
/// pushed off its route has not driven it).
const TRACK_MAX_OFFSET_M: f64 = 15.0;

/// Where a mission stands, as persisted in the state directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionSnapshot {
    pub version: u32,
    /// [`route_id`] of the mission this is the progress of.
    pub route_id: String,
    pub route_length_m: f64,
    /// Planned route driven so far (m along it; never decreases).
    pub progress_m: f64,
    pub segments: usize,
    /// Segments of the planned route the progress has passed the end of.
    pub segments_completed: usize,
    /// Re-planned detours taken so far.
    pub detours: u64,
    /// Whether tracking had started (a mission saved before its first start is not resumed:
    /// it starts as a new one).
    pub started: bool,
    pub mode: Mode,
    pub stop_reason: Option<StopReason>,
    pub estop_latched: bool,
    pub pose: Option<Pose>,
    /// Run clock (s) and route cycle when saved.
    pub clock_s: f64,
    pub cycle: usize,
}

/// What a restarted supervisor is given from the state directory.
#[derive(Debug, Clone, PartialEq)]
pub enum SavedMission {
    Snapshot(MissionSnapshot),
    /// A state file for this route that cannot be used (damaged, another version): nothing can
    /// be resumed, so only `Restart` starts.
    Unusable(String),
}

/// Where the mission started from, as the surface sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ResumeStatus {
    /// A new mission (no saved progress for this route).
    Fresh,
    /// Saved progress found: waiting for `Resume` or `Restart`.
    Pending,
    /// `Resume` was refused (see `refusal`): still waiting.
    Refused,
    /// Resumed from the saved progress.
    Resumed,
    /// Started as new on the surface's `Restart` (saved progress dropped).
    Restarted,
    /// The saved mission had ended: Done until a `Restart`.
    Complete,
}

/// The resume part of the run summary and the status.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ResumeReport {
    pub status: ResumeStatus,
    /// Progress the state file held (m along the planned route).
    pub saved_progress_m: Option<f64>,
    /// Where the vehicle was from the saved progress point when it resumed or was refused (m).
    pub distance_m: Option<f64>,
    /// Where the resumed route meets the planned one (m along it) and the join driven there (m).
    pub resumed_at_m: Option<f64>,
    pub join_length_m: Option<f64>,
    pub refusal: Option<String>,
    /// `Track` requests ignored while the choice was pending.
    pub track_ignored: u64,
    pub restarts: u32,
}

/// The identity of a mission, hex SHA-256: the planned route, its speed and period, the
/// obstacles its terrain gives and the correction the setpoints go through (sampled from
/// -2 to 2 m/s, so that any change of the fit counts). A change of any of them makes a saved
/// progress meaningless.
pub fn route_id(
    path: &Path,
    speed_mps: f64,
    period: Duration,
    obstacles: &[Obstacle],
    calibration: &Calibration,
) -> String {
    let mut h = Sha256::new();
    let mut feed = |x: f64| h.update(x.to_bits().to_le_bytes());
    let s = path.start();
    feed(s.x_m);
    feed(s.y_m);
    feed(s.heading_rad);
    feed(path.segments().len() as f64);
    for seg in path.segments() {
        match *seg {
            Segment::Line { length_m } => {
                feed(0.0);
                feed(length_m);
            }
            Segment::Arc {
                radius_m,
                angle_deg,
            } => {
                feed(1.0);
                feed(radius_m);
                feed(angle_deg);
            }
        }
    }
    feed(speed_mps);
    feed(period.as_secs_f64());
    feed(obstacles.len() as f64);
    for o in obstacles {
        feed(o.centre_x_m);
        feed(o.centre_y_m);
        feed(o.radius_m);
    }
    for i in -40..=40 {
        let v = f64::from(i) * 0.05;
        feed(calibration.left.wheel_speed_for(v).wheel_speed_rad_s);
        feed(calibration.right.wheel_speed_for(v).wheel_speed_rad_s);
    }
    format!("{:x}", h.finalize())
}

/// The mission's progress for the bus ([`Supervisor::mission_progress`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProgressView {
    /// Planned route driven so far; the saved progress while the surface's choice is pending.
    pub progress_m: f64,
    pub route_length_m: f64,
    pub segments_completed: usize,
    pub status: ResumeStatus,
}

/// The supervisor's mission bookkeeping (`Supervisor::with_mission`).
pub(super) struct MissionTrack {
    id: String,
    route: Path,
    speed_mps: f64,
    progress_m: f64,
    detours: u64,
    /// The saved mission while the surface's choice is pending.
    saved: Option<SavedMission>,
    report: ResumeReport,
    /// The mission's reference and segment ends as planned: a `Restart` goes back to them.
    reference: Reference,
    segment_ends: Vec<usize>,
    resumed: bool,
    /// The latest finite estimate (for the snapshot).
    last_pose: Option<Pose>,
}

impl MissionTrack {
    /// A re-planned detour was taken.
    pub(super) fn count_detour(&mut self) {
        self.detours += 1;
    }

    fn segments_completed(&self) -> usize {
        self.route
            .segment_ends_m()
            .iter()
            .filter(|&&e| e <= self.progress_m + 1e-6)
            .count()
    }
}

impl Supervisor {
    /// Keeps the mission's progress along `route` (the planned route, sampled at `speed_mps`)
    /// for [`Self::mission_snapshot`], and takes up `saved`, the progress a previous run of the
    /// same mission (`id`, see [`route_id`]) left: a mission that had started waits for the
    /// surface's `Resume` or `Restart`; one that had ended is Done; a latched e-stop stays
    /// latched.
    pub fn with_mission(
        mut self,
        id: String,
        route: Path,
        speed_mps: f64,
        saved: Option<SavedMission>,
    ) -> Self {
        let mut report = ResumeReport {
            status: ResumeStatus::Fresh,
            saved_progress_m: None,
            distance_m: None,
            resumed_at_m: None,
            join_length_m: None,
            refusal: None,
            track_ignored: 0,
            restarts: 0,
        };
        let mut pending = None;
        match saved {
            Some(SavedMission::Snapshot(s)) => {
                if s.estop_latched {
                    self.modes.restore_estop();
                }
                if s.mode == Mode::Done {
                    self.modes
                        .restore_done(s.stop_reason.unwrap_or(StopReason::RouteComplete));
                    report.status = ResumeStatus::Complete;
                    report.saved_progress_m = Some(s.progress_m);
                } else if s.started {
                    report.status = ResumeStatus::Pending;
                    report.saved_progress_m = Some(s.progress_m);
                    pending = Some(SavedMission::Snapshot(s));
                }
            }
            Some(u @ SavedMission::Unusable(_)) => {
                report.status = ResumeStatus::Pending;
                pending = Some(u);
            }
            None => {}
        }
        if pending.is_some() {
            self.modes.await_choice(true);
            // The drive stopped when the last run ended: the first move starts from rest.
            self.u_prev = crate::model::WheelSpeeds::ZERO;
        }
        let progress_m = match &pending {
            Some(SavedMission::Snapshot(s)) => s.progress_m,
            _ => 0.0,
        };
        tracing::info!(
            route_id = %id,
            status = ?report.status,
            saved_progress_m = ?report.saved_progress_m,
            "mission"
        );
        self.mission = Some(MissionTrack {
            id,
            route,
            speed_mps,
            progress_m,
            detours: 0,
            saved: pending,
            report,
            reference: self.reference.clone(),
            segment_ends: self.segment_ends.clone(),
            resumed: false,
            last_pose: None,
        });
        self
    }

    /// Whether this mission was resumed from saved progress (the start-of-mission join is then
    /// already done).
    pub(super) fn resumed(&self) -> bool {
        self.mission.as_ref().is_some_and(|m| m.resumed)
    }

    /// Moves the progress on to where the estimate projects onto the route, within a window a
    /// few samples ahead of the progress so far.
    pub(super) fn track_progress(&mut self, pose: Option<&Pose>, driving: bool) {
        let (Some(m), Some(p)) = (self.mission.as_mut(), pose.filter(|p| p.is_finite())) else {
            return;
        };
        m.last_pose = Some(*p);
        if !driving {
            return;
        }
        let step_m = m.speed_mps * self.cfg.period.as_secs_f64();
        let (lo, hi) = (m.progress_m, m.progress_m + 4.0 * step_m + 1.0);
        let (s, d) = join::nearest_point_in(&m.route, p, lo, hi, (step_m / 4.0).clamp(0.05, 0.5));
        if d <= TRACK_MAX_OFFSET_M && s > m.progress_m {
            m.progress_m = s;
        }
    }

    /// Acts on `Resume` and `Restart` before the mode machine sees them: a restart goes back
    /// to the planned route; a resume from saved progress re-plans the route from there, or is
    /// refused (the request is dropped and the choice stays pending). `ready` is the mode
    /// machine's start condition (a pose and fresh sensors).
    pub(super) fn mission_gate(
        &mut self,
        command: &mut CommandEvents,
        pose: Option<&Pose>,
        ready: bool,
    ) {
        if self.mission.is_none() {
            // Without mission bookkeeping (`benthic sim`, a replay of an older recording) there
            // is nothing to go back to: Restart is ignored, Resume is a Track.
            if command.request == Some(ModeRequest::Restart) {
                tracing::debug!("Restart ignored: this run keeps no mission state");
                command.request = None;
            }
            return;
        }
        if self.modes.estop_latched() || command.estop {
            return;
        }
        let mode = self.modes.mode();
        match command.request {
            Some(ModeRequest::Restart) if matches!(mode, Mode::Standby | Mode::Done) => {
                self.restart_mission();
            }
            Some(ModeRequest::Resume) if mode == Mode::Standby && self.modes.awaiting_choice() => {
                let Some(p) = pose.filter(|p| ready && p.is_finite()) else {
                    // Not yet: the start needs a pose anyway; asked again with the next command.
                    return;
                };
                match self.resume_from_saved(p) {
                    Ok(()) => self.modes.await_choice(false),
                    Err(reason) => {
                        command.request = None;
                        if let Some(m) = self.mission.as_mut() {
                            if m.report.refusal.as_deref() != Some(reason.as_str()) {
                                tracing::error!(%reason, "resume refused: send Restart, or bring the vehicle back");
                            }
                            m.report.status = ResumeStatus::Refused;
                            m.report.refusal = Some(reason);
                        }
                    }
                }
            }
            Some(ModeRequest::Track) if mode == Mode::Standby && self.modes.awaiting_choice() => {
                if let Some(m) = self.mission.as_mut() {
                    m.report.track_ignored += 1;
                    if crate::ratelimit::power_of_two_due(m.report.track_ignored) {
                        tracing::warn!(
                            ignored = m.report.track_ignored,
                            saved_progress_m = ?m.report.saved_progress_m,
                            "Track ignored: a saved mission awaits Resume or Restart"
                        );
                    }
                }
            }
            _ => {}
        }
    }

    /// Back to the mission as planned, started as new: joined from where the vehicle is, as at a
    /// first start.
    fn restart_mission(&mut self) {
        let Some(m) = self.mission.as_mut() else {
            return;
        };
        tracing::warn!(
            progress_m = m.progress_m,
            "mission restart: the saved progress dropped, the mission starts as new"
        );
        m.progress_m = 0.0;
        m.saved = None;
        m.resumed = false;
        m.report.status = ResumeStatus::Restarted;
        m.report.restarts += 1;
        self.reference = m.reference.clone();
        self.segment_ends = m.segment_ends.clone();
        if let Some(rp) = self.replan.as_mut() {
            rp.replanner.restart_on(m.route.clone());
            rp.blocked = false;
        }
        self.clock = super::progress::RouteClock::default();
        self.joined = None;
        self.join_blocked = false;
        self.modes.await_choice(false);
    }

    /// The route from the saved progress on, joined from `pose`; an error says why not.
    fn resume_from_saved(&mut self, pose: &Pose) -> Result<(), String> {
        let Some(m) = self.mission.as_ref() else {
            return Err("no mission".into());
        };
        let saved_m = match &m.saved {
            Some(SavedMission::Snapshot(s)) => s.progress_m,
            Some(SavedMission::Unusable(why)) => {
                return Err(format!("the saved mission state cannot be used ({why})"));
            }
            None => return Err("no saved progress".into()),
        };
        let cfg = self.join.as_ref().map(|j| j.cfg).unwrap_or_default();
        let anchor = m.route.pose_at(saved_m);
        let distance_m = anchor.distance_to(pose);
        let limit_m = cfg.max_offset_m.max(cfg.threshold_m);
        if distance_m > limit_m {
            return Err(format!(
                "the vehicle is {distance_m:.2} m from where the mission was saved ({saved_m:.2} m along the route); resuming is allowed within {limit_m} m ([join] max_offset_m)"
            ));
        }
        let (start, segs) = join::tail_from(&m.route, saved_m)
            .ok_or_else(|| format!("nothing of the route is left after {saved_m:.2} m"))?;
        let tail = Path::new(start, segs).map_err(|e| e.to_string())?;
        let step_m = m.speed_mps * self.cfg.period.as_secs_f64();
        let (near_m, offset_m) = join::nearest_point(&tail, pose, (step_m / 4.0).clamp(0.05, 0.5));
        let heading_err = wrap_angle(pose.heading_rad - tail.pose_at(near_m).heading_rad);
        let planned = cfg
            .wants_join(offset_m, heading_err)
            .then(|| join::plan(&tail, pose, &cfg.params()));
        let (path, join_length_m, joined_at_m) = match planned {
            Some(Ok(j)) => (j.path, j.join_length_m, j.joined_at_route_m),
            // Close to the route, a join that finds no room (the route's end is nearer than
            // two turn radii) is not a reason to refuse: the MPC takes up the offset.
            not_joined => {
                if let Some(Err(e)) = not_joined {
                    if offset_m > 2.0 * cfg.threshold_m.max(1.0) {
                        return Err(e.to_string());
                    }
                    tracing::warn!(error = %e, offset_m, "no join path: tracking the route from the nearest point");
                }
                let (start, segs) = join::tail_from(&tail, near_m)
                    .ok_or_else(|| format!("nothing of the route is left after {saved_m:.2} m"))?;
                (
                    Path::new(start, segs).map_err(|e| e.to_string())?,
                    0.0,
                    near_m,
                )
            }
        };
        let speed_mps = m.speed_mps;
        self.install_joined(&path, saved_m + joined_at_m, join_length_m, speed_mps, true)
            .map_err(|e| e.to_string())?;
        tracing::warn!(
            saved_progress_m = saved_m,
            distance_m,
            resumed_at_m = saved_m + joined_at_m,
            join_length_m,
            "mission resumed from its saved progress"
        );
        let m = self.mission.as_mut().expect("checked above");
        m.saved = None;
        m.resumed = true;
        m.report.status = ResumeStatus::Resumed;
        m.report.distance_m = Some(distance_m);
        m.report.resumed_at_m = Some(saved_m + joined_at_m);
        m.report.join_length_m = Some(join_length_m);
        m.report.refusal = None;
        Ok(())
    }

    /// The mission as it stands at `now`, for the state directory; `None` without
    /// [`Self::with_mission`].
    pub fn mission_snapshot(&self, now: Duration) -> Option<MissionSnapshot> {
        let m = self.mission.as_ref()?;
        // While the choice is pending the saved progress stands (nothing has been driven).
        let progress_m = self.mission_progress()?.progress_m;
        Some(MissionSnapshot {
            version: SNAPSHOT_VERSION,
            route_id: m.id.clone(),
            route_length_m: m.route.length_m(),
            progress_m,
            segments: m.route.segments().len(),
            segments_completed: m.segments_completed(),
            detours: m.detours,
            started: self.modes.started() || m.saved.is_some(),
            mode: self.modes.mode(),
            stop_reason: self.modes.reason(),
            estop_latched: self.modes.estop_latched(),
            pose: m.last_pose,
            clock_s: now.as_secs_f64(),
            cycle: self.clock.cycle(),
        })
    }

    /// What `MissionProgress` reports: as [`Self::mission_snapshot`] without building one.
    pub fn mission_progress(&self) -> Option<ProgressView> {
        let m = self.mission.as_ref()?;
        Some(ProgressView {
            progress_m: match &m.saved {
                Some(SavedMission::Snapshot(s)) => s.progress_m.max(m.progress_m),
                _ => m.progress_m,
            },
            route_length_m: m.route.length_m(),
            segments_completed: m.segments_completed(),
            status: m.report.status,
        })
    }

    /// Where the mission started from and what the surface chose; `None` without
    /// [`Self::with_mission`].
    pub fn resume_report(&self) -> Option<&ResumeReport> {
        self.mission.as_ref().map(|m| &m.report)
    }

    /// Planned route driven so far (m); `None` without [`Self::with_mission`].
    pub fn route_progress_m(&self) -> Option<f64> {
        self.mission.as_ref().map(|m| m.progress_m)
    }
}
