//! The deterministic replay: a fresh [`RuntimeCore`] built from the log's recipe is fed the
//! recorded events in their recorded order — each input frame with its recorded receive time,
//! each tick at its recorded time — as fast as possible (no sleeping; the core has no clock).
//! With `--check` every output is compared with the one the recorded run sent at that tick:
//!
//! - MCAP logs: the setpoint frame must be **bit-identical** (id, DLC, all bytes, so values,
//!   enable, counter and CRC); the status frame too, except its `SolveTime` signal (where the
//!   codec says it is), which is Clarabel's wall-clock solve time and differs between runs.
//! - candump logs: the decoded setpoints must agree within `tolerance_rad_s` on both tracks with
//!   the same enable bit (0 = identical frames); ticks are inferred from the setpoint lines.

use super::{Event, Format, Log, Loss, ReplayError};
use crate::node::clock::Clock;
use crate::node::core::RuntimeCore;
use crate::node::recipe::RunRecipe;
use crate::safety::Mode;
use crate::wire::frame::{Decoded, RawFrame};
use serde::Serialize;
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CheckOptions {
    pub check: bool,
    /// Setpoint tolerance for candump logs, rad/s (0: identical frames).
    pub tolerance_rad_s: f64,
}

/// The first output that differs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Difference {
    pub tick: usize,
    pub time_s: f64,
    pub frame: &'static str,
    pub recorded: String,
    pub replayed: String,
    pub recorded_value: String,
    pub replayed_value: String,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckResult {
    pub mode: &'static str,
    pub tolerance_rad_s: f64,
    pub setpoints_compared: u64,
    pub setpoints_identical: u64,
    pub setpoints_within_tolerance: u64,
    pub setpoint_max_diff_rad_s: f64,
    pub setpoint_rms_diff_rad_s: f64,
    pub statuses_compared: u64,
    pub statuses_identical: u64,
    /// Ticks whose recorded outputs are missing (a killed writer's last tick).
    pub unrecorded_ticks: u64,
    pub first_difference: Option<Difference>,
    pub passed: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplaySummary {
    pub format: Format,
    pub files: Vec<PathBuf>,
    pub node: Option<String>,
    pub messages: u64,
    pub rx_frames: u64,
    pub ticks: u64,
    pub duration_s: f64,
    pub wall_s: f64,
    /// Log time per wall time of the replay.
    pub speed_x: f64,
    pub final_mode: Mode,
    pub tracking_ticks: u64,
    /// Estimated cross-track error of the replayed run while tracking (estimate vs reference).
    pub cross_track_rms_m: f64,
    pub cross_track_max_m: f64,
    pub losses: Vec<(PathBuf, Loss)>,
    pub check: Option<CheckResult>,
}

fn describe(core: &RuntimeCore, f: &RawFrame) -> String {
    match core
        .codec()
        .decode(f, std::time::Duration::from_secs(1 << 20))
    {
        Ok(Decoded::Setpoint(s)) => format!(
            "left {:.3} rad/s, right {:.3} rad/s, enable {}, counter {}",
            s.left_rad_s, s.right_rad_s, s.enable, s.counter
        ),
        Ok(Decoded::Status(s)) => format!(
            "mode {}, faults {:#05x}, lateral {:.3} m, cycle {}",
            s.mode.dbc_name(),
            s.faults.bits(),
            s.lateral_deviation_m,
            s.cycle
        ),
        Ok(other) => format!("{other:?}"),
        Err(e) => format!("undecodable: {e}"),
    }
}

fn setpoint_values(core: &RuntimeCore, f: &RawFrame) -> Option<(f64, f64, bool)> {
    match core
        .codec()
        .decode(f, std::time::Duration::from_secs(1 << 20))
    {
        Ok(Decoded::Setpoint(s)) => Some((s.left_rad_s, s.right_rad_s, s.enable)),
        _ => None,
    }
}

struct Checker {
    r: CheckResult,
    sq: f64,
}

impl Checker {
    fn new(format: Format, tol: f64) -> Self {
        let exact = format == Format::Mcap || tol <= 0.0;
        Self {
            r: CheckResult {
                mode: if exact { "bit_exact" } else { "tolerance" },
                tolerance_rad_s: if exact { 0.0 } else { tol },
                setpoints_compared: 0,
                setpoints_identical: 0,
                setpoints_within_tolerance: 0,
                setpoint_max_diff_rad_s: 0.0,
                setpoint_rms_diff_rad_s: 0.0,
                statuses_compared: 0,
                statuses_identical: 0,
                unrecorded_ticks: 0,
                first_difference: None,
                passed: true,
            },
            sq: 0.0,
        }
    }

    fn differ(&mut self, core: &RuntimeCore, d: (usize, f64, &'static str, &RawFrame, &RawFrame)) {
        self.r.passed = false;
        if self.r.first_difference.is_none() {
            let (tick, time_s, frame, rec, rep) = d;
            self.r.first_difference = Some(Difference {
                tick,
                time_s,
                frame,
                recorded: rec.to_string(),
                replayed: rep.to_string(),
                recorded_value: describe(core, rec),
                replayed_value: describe(core, rep),
            });
        }
    }

    fn setpoint(
        &mut self,
        core: &RuntimeCore,
        tick: usize,
        t: f64,
        rec: &RawFrame,
        rep: &RawFrame,
    ) {
        self.r.setpoints_compared += 1;
        let identical = rec == rep;
        if identical {
            self.r.setpoints_identical += 1;
        }
        let diff = match (setpoint_values(core, rec), setpoint_values(core, rep)) {
            (Some(a), Some(b)) if a.2 == b.2 => (a.0 - b.0).abs().max((a.1 - b.1).abs()),
            _ => f64::INFINITY,
        };
        if diff.is_finite() {
            self.sq += diff * diff;
            self.r.setpoint_max_diff_rad_s = self.r.setpoint_max_diff_rad_s.max(diff);
        }
        let ok = if self.r.mode == "bit_exact" {
            identical
        } else {
            diff <= self.r.tolerance_rad_s + 1e-9
        };
        if ok {
            self.r.setpoints_within_tolerance += 1;
        } else {
            self.differ(core, (tick, t, "MotorSetpoint", rec, rep));
        }
    }

    fn status(&mut self, core: &RuntimeCore, tick: usize, t: f64, rec: &RawFrame, rep: &RawFrame) {
        self.r.statuses_compared += 1;
        let c = core.codec();
        if c.without_solve_time(rec) == c.without_solve_time(rep) {
            self.r.statuses_identical += 1;
        } else {
            self.differ(core, (tick, t, "SupervisorStatus", rec, rep));
        }
    }

    fn done(mut self) -> CheckResult {
        if self.r.setpoints_compared > 0 {
            self.r.setpoint_rms_diff_rad_s = (self.sq / self.r.setpoints_compared as f64).sqrt();
        } else {
            self.r.passed = false;
        }
        self.r
    }
}

/// Replays `log` through a core built from `recipe`. `progress` is called with the number of
/// ticks done every 256 ticks; `wall` only measures the replay's speed.
pub fn replay(
    log: &Log,
    recipe: &RunRecipe,
    opts: CheckOptions,
    wall: &dyn Clock,
    progress: &mut dyn FnMut(u64),
) -> Result<ReplaySummary, ReplayError> {
    replay_with(log, recipe, None, opts, wall, progress)
}

/// [`replay`] verifying the recorded surface commands with `keys` (see
/// [`RunRecipe::core_with`]).
pub fn replay_with(
    log: &Log,
    recipe: &RunRecipe,
    keys: Option<crate::auth::KeyRing>,
    opts: CheckOptions,
    wall: &dyn Clock,
    progress: &mut dyn FnMut(u64),
) -> Result<ReplaySummary, ReplayError> {
    let mut core = recipe.core_with(keys)?;
    let started = wall.now();
    let mut checker = opts
        .check
        .then(|| Checker::new(log.format, opts.tolerance_rad_s));
    let mut tick = 0usize;
    let mut rx = 0u64;
    let (mut tracking, mut sq, mut max) = (0u64, 0.0f64, 0.0f64);
    for e in &log.events {
        match *e {
            Event::Rx { frame, at } => {
                rx += 1;
                core.on_frame(&frame, at);
            }
            Event::Tick { now } => {
                let t = core.tick(now);
                if t.out.mode == Mode::Tracking
                    && let Some(p) = t.out.estimate
                {
                    let c = p.along_cross_error(&t.out.reference).1;
                    if c.is_finite() {
                        tracking += 1;
                        sq += c * c;
                        max = max.max(c.abs());
                    }
                }
                if let Some(ch) = checker.as_mut() {
                    let rec = log.outputs.get(tick).copied().unwrap_or_default();
                    let ts = now.as_secs_f64();
                    match rec.setpoint {
                        Some(s) => ch.setpoint(&core, tick, ts, &s, &t.setpoint),
                        None => ch.r.unrecorded_ticks += 1,
                    }
                    if log.format == Format::Mcap
                        && let (Some(a), Some(b)) = (rec.status, t.status)
                    {
                        ch.status(&core, tick, ts, &a, &b);
                    }
                }
                tick += 1;
                if tick.is_multiple_of(256) {
                    progress(tick as u64);
                }
            }
        }
    }
    progress(tick as u64);
    let wall_s = wall.now().saturating_sub(started).as_secs_f64();
    let duration_s = log.duration().as_secs_f64();
    Ok(ReplaySummary {
        format: log.format,
        files: log.files.clone(),
        node: log.node.clone(),
        messages: log.messages,
        rx_frames: rx,
        ticks: tick as u64,
        duration_s,
        wall_s,
        speed_x: if wall_s > 0.0 {
            duration_s / wall_s
        } else {
            0.0
        },
        final_mode: core.mode(),
        tracking_ticks: tracking,
        cross_track_rms_m: if tracking > 0 {
            (sq / tracking as f64).sqrt()
        } else {
            0.0
        },
        cross_track_max_m: max,
        losses: log.losses.clone(),
        check: checker.map(Checker::done),
    })
}
