//! Pure builders of the per-tick and per-frame JSON messages (no I/O): a control tick becomes
//! its tick record, estimate, reference, predicted trajectory and solver status; a received frame
//! its decoded signals.

use super::channels::{
    self, CanFrameMsg, ChannelSpec, FRAME_ID, FoxPose, PoseInFrame, PosesInFrame,
};
use crate::control::SolveOutcome;
use crate::node::core::Tick;
use crate::supervisor::Supervisor;
use crate::wire::dbc::Codec;
use crate::wire::frame::{Decoded, FaultBits, RawFrame};
use serde::Serialize;
use serde_json::json;
use std::time::Duration;

#[derive(Serialize)]
struct TickMsg<'a> {
    tick: u64,
    cycle: usize,
    mode: &'static str,
    stop_reason: Option<crate::safety::StopReason>,
    setpoint_left_rad_s: f64,
    setpoint_right_rad_s: f64,
    nominal_left_rad_s: f64,
    nominal_right_rad_s: f64,
    drive_enabled: bool,
    faults: u16,
    fault_names: Vec<&'a str>,
    inputs: usize,
    cross_track_m: Option<f64>,
    along_track_m: Option<f64>,
}

#[derive(Serialize)]
struct EstimateMsg {
    x_m: f64,
    y_m: f64,
    heading_rad: f64,
    covariance: Option<Vec<f64>>,
    sigma_x_m: Option<f64>,
    sigma_y_m: Option<f64>,
    sigma_heading_rad: Option<f64>,
}

#[derive(Serialize)]
struct SolverMsg {
    outcome: String,
    iterations: u32,
    solve_time_s: f64,
    slack_m: f64,
    consecutive_failures: u32,
    command_left_rad_s: f64,
    command_right_rad_s: f64,
}

pub fn fault_names(f: FaultBits) -> Vec<&'static str> {
    FaultBits::NAMED
        .iter()
        .filter(|(b, _)| f.contains(*b))
        .map(|(_, n)| *n)
        .collect()
}

fn to_vec<T: Serialize>(v: &T) -> Vec<u8> {
    // Plain structs of numbers and strings: serialisation cannot fail.
    serde_json::to_vec(v).unwrap_or_default()
}

fn outcome_name(o: &SolveOutcome) -> String {
    match o {
        SolveOutcome::Solved => "solved".into(),
        SolveOutcome::ReducedAccuracy => "reduced_accuracy".into(),
        SolveOutcome::Fallback(f) => format!("fallback:{f:?}"),
        SolveOutcome::Exhausted(f) => format!("exhausted:{f:?}"),
    }
}

/// The messages of one tick, in write order.
pub fn tick_messages(
    index: u64,
    now: Duration,
    t: &Tick,
    sup: &Supervisor,
) -> Vec<(ChannelSpec, Vec<u8>)> {
    let o = &t.out;
    let mut out = Vec::with_capacity(6);
    let (along, cross) = o
        .estimate
        .map(|p| p.along_cross_error(&o.reference))
        .map_or((None, None), |(a, c)| (Some(a), Some(c)));
    out.push((
        channels::TICKS,
        to_vec(&TickMsg {
            tick: index,
            cycle: o.cycle,
            mode: o.mode.as_str(),
            stop_reason: o.stop_reason,
            setpoint_left_rad_s: o.setpoints.left_rad_s,
            setpoint_right_rad_s: o.setpoints.right_rad_s,
            nominal_left_rad_s: o.nominal.left_rad_s,
            nominal_right_rad_s: o.nominal.right_rad_s,
            drive_enabled: o.drive_enabled,
            faults: o.faults.bits(),
            fault_names: fault_names(o.faults),
            inputs: t.inputs,
            cross_track_m: cross,
            along_track_m: along,
        }),
    ));
    if let Some(p) = &o.estimate {
        out.push((channels::ESTIMATE_POSE, to_vec(&PoseInFrame::new(now, p))));
        let cov = sup.estimate_covariance();
        let sd = |i: usize| cov.map(|c| c[i][i].max(0.0).sqrt());
        out.push((
            channels::ESTIMATE_STATE,
            to_vec(&EstimateMsg {
                x_m: p.x_m,
                y_m: p.y_m,
                heading_rad: p.heading_rad,
                covariance: cov.map(|c| c.iter().flatten().copied().collect()),
                sigma_x_m: sd(0),
                sigma_y_m: sd(1),
                sigma_heading_rad: sd(2),
            }),
        ));
    }
    out.push((
        channels::REFERENCE_POSE,
        to_vec(&PoseInFrame::new(now, &o.reference)),
    ));
    if let Some(c) = &o.control {
        out.push((
            channels::PREDICTED,
            to_vec(&PosesInFrame {
                timestamp: now.into(),
                frame_id: FRAME_ID,
                poses: c.predicted.iter().map(FoxPose::from).collect(),
            }),
        ));
        out.push((
            channels::SOLVER_STATUS,
            to_vec(&SolverMsg {
                outcome: outcome_name(&c.outcome),
                iterations: c.iterations,
                solve_time_s: c.solver_time.as_secs_f64(),
                slack_m: c.slack,
                consecutive_failures: c.consecutive_failures,
                command_left_rad_s: c.command.left_rad_s,
                command_right_rad_s: c.command.right_rad_s,
            }),
        ));
    }
    out
}

pub fn frame_message(f: &RawFrame) -> Vec<u8> {
    to_vec(&CanFrameMsg::from(f))
}

/// The decoded signals of a frame (or why it was refused).
pub fn decoded_message(codec: &Codec, f: &RawFrame, at: Duration) -> Option<Vec<u8>> {
    let kind = codec.kind_of(f.id)?;
    let message = kind.dbc_name();
    let v = match codec.decode(f, at) {
        Ok(Decoded::Sensor(s)) => json!({"id": f.id, "message": message, "ok": true,
            "value": serde_json::to_value(s).unwrap_or_default()}),
        Ok(Decoded::Command(c)) => json!({"id": f.id, "message": message, "ok": true,
            "value": {"mode_request": c.mode_request.dbc_name(), "estop": c.estop,
                      "clear_estop": c.clear_estop, "freshness_low": c.freshness_low,
                      "mac": c.mac}}),
        Ok(Decoded::Setpoint(s)) => json!({"id": f.id, "message": message, "ok": true,
            "value": {"left_rad_s": s.left_rad_s, "right_rad_s": s.right_rad_s,
                      "enable": s.enable, "counter": s.counter}}),
        Ok(Decoded::Status(s)) => json!({"id": f.id, "message": message, "ok": true,
            "value": {"mode": s.mode.dbc_name(), "faults": s.faults.bits(),
                      "lateral_deviation_m": s.lateral_deviation_m,
                      "solve_time_us": s.solve_time_us, "cycle": s.cycle}}),
        Ok(Decoded::Progress(p)) => json!({"id": f.id, "message": message, "ok": true,
            "value": {"progress_m": p.progress_m, "route_length_m": p.route_length_m,
                      "resume_state": p.resume.dbc_name(),
                      "segments_completed": p.segments_completed}}),
        Err(e) => json!({"id": f.id, "message": message, "ok": false, "error": e.to_string()}),
    };
    Some(to_vec(&v))
}
