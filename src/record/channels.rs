//! The recording's channels: topic, schema name and JSON Schema of each, and the pure builders
//! of their JSON messages. Foxglove's well-known schema names (`foxglove.PoseInFrame`,
//! `foxglove.PosesInFrame`, `foxglove.SceneUpdate`, `foxglove.Log`) are used where one fits, with
//! their field layout, so Foxglove Studio shows poses, the route and events without set-up.

use crate::model::Pose;
use crate::node::observe::Level;
use crate::wire::bus::TxOutcome;
use crate::wire::candump::{FrameKind, LogFrame};
use crate::wire::frame::RawFrame;
use serde::Serialize;
use std::time::Duration;

/// One channel of the recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChannelSpec {
    pub topic: &'static str,
    pub schema: &'static str,
    pub json_schema: &'static str,
}

const CAN_FRAME: &str = r#"{"title":"benthic.CanFrame","type":"object","properties":{"id":{"type":"integer","minimum":0,"maximum":536870911},"extended":{"type":"boolean"},"kind":{"type":"string","enum":["data","remote","error"]},"len":{"type":"integer","minimum":0,"maximum":8},"data":{"type":"string","description":"payload, hex"},"outcome":{"type":"string","enum":["dropped_link_down","dropped_no_buffer","failed"],"description":"/can/tx only: the frame did not reach the bus, and why (absent: sent)"}},"required":["id","extended","kind","len","data"]}"#;
const DECODED: &str = r#"{"title":"benthic.DecodedFrame","type":"object","properties":{"id":{"type":"integer"},"message":{"type":"string","description":"DBC message name"},"ok":{"type":"boolean"},"value":{"type":"object","description":"decoded signals (inputs, commands, setpoints, status)"},"error":{"type":"string"}},"required":["id","message","ok"]}"#;
const TICK: &str = r#"{"title":"benthic.Tick","type":"object","properties":{"tick":{"type":"integer"},"cycle":{"type":"integer"},"mode":{"type":"string"},"stop_reason":{"type":["string","null"]},"setpoint_left_rad_s":{"type":"number"},"setpoint_right_rad_s":{"type":"number"},"nominal_left_rad_s":{"type":"number"},"nominal_right_rad_s":{"type":"number"},"drive_enabled":{"type":"boolean"},"faults":{"type":"integer"},"fault_names":{"type":"array","items":{"type":"string"}},"inputs":{"type":"integer"},"cross_track_m":{"type":["number","null"]},"along_track_m":{"type":["number","null"]}},"required":["tick","cycle","mode","setpoint_left_rad_s","setpoint_right_rad_s","drive_enabled","faults"]}"#;
const ESTIMATE: &str = r#"{"title":"benthic.EstimatorState","type":"object","properties":{"x_m":{"type":"number"},"y_m":{"type":"number"},"heading_rad":{"type":"number"},"covariance":{"type":["array","null"],"description":"3x3 over (x, y, heading), row-major","items":{"type":"number"}},"sigma_x_m":{"type":["number","null"]},"sigma_y_m":{"type":["number","null"]},"sigma_heading_rad":{"type":["number","null"]}},"required":["x_m","y_m","heading_rad"]}"#;
const SOLVER: &str = r#"{"title":"benthic.SolverStatus","type":"object","properties":{"outcome":{"type":"string"},"iterations":{"type":"integer"},"solve_time_s":{"type":"number"},"slack_m":{"type":"number"},"consecutive_failures":{"type":"integer"},"command_left_rad_s":{"type":"number"},"command_right_rad_s":{"type":"number"}},"required":["outcome","iterations","solve_time_s"]}"#;
const TIME: &str = r#"{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}},"required":["sec","nsec"]}"#;
const POSE_IN_FRAME: &str = concat!(
    r#"{"title":"foxglove.PoseInFrame","type":"object","properties":{"timestamp":"#,
    r#"{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}},"required":["sec","nsec"]},"#,
    r#""frame_id":{"type":"string"},"pose":{"type":"object","properties":{"position":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},"orientation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}}}}"#
);
const POSES_IN_FRAME: &str = concat!(
    r#"{"title":"foxglove.PosesInFrame","type":"object","properties":{"timestamp":"#,
    r#"{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}},"required":["sec","nsec"]},"#,
    r#""frame_id":{"type":"string"},"poses":{"type":"array","items":{"type":"object","properties":{"position":{"type":"object"},"orientation":{"type":"object"}}}}}}"#
);
const SCENE_UPDATE: &str = r#"{"title":"foxglove.SceneUpdate","type":"object","properties":{"deletions":{"type":"array","items":{"type":"object"}},"entities":{"type":"array","items":{"type":"object","properties":{"timestamp":{"type":"object"},"frame_id":{"type":"string"},"id":{"type":"string"},"lifetime":{"type":"object"},"frame_locked":{"type":"boolean"},"metadata":{"type":"array"},"arrows":{"type":"array"},"cubes":{"type":"array"},"spheres":{"type":"array"},"cylinders":{"type":"array"},"lines":{"type":"array"},"triangles":{"type":"array"},"texts":{"type":"array"},"models":{"type":"array"}}}}}}"#;
const LOG: &str = r#"{"title":"foxglove.Log","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"level":{"type":"integer","description":"0 unknown, 1 debug, 2 info, 3 warning, 4 error, 5 fatal"},"message":{"type":"string"},"name":{"type":"string"},"file":{"type":"string"},"line":{"type":"integer"}},"required":["timestamp","level","message","name"]}"#;

pub const CAN_RX: ChannelSpec = ChannelSpec {
    topic: "/can/rx",
    schema: "benthic.CanFrame",
    json_schema: CAN_FRAME,
};
pub const CAN_TX: ChannelSpec = ChannelSpec {
    topic: "/can/tx",
    schema: "benthic.CanFrame",
    json_schema: CAN_FRAME,
};
pub const DECODED_RX: ChannelSpec = ChannelSpec {
    topic: "/can/decoded",
    schema: "benthic.DecodedFrame",
    json_schema: DECODED,
};
pub const TICKS: ChannelSpec = ChannelSpec {
    topic: "/supervisor/tick",
    schema: "benthic.Tick",
    json_schema: TICK,
};
pub const ESTIMATE_POSE: ChannelSpec = ChannelSpec {
    topic: "/estimate/pose",
    schema: "foxglove.PoseInFrame",
    json_schema: POSE_IN_FRAME,
};
pub const ESTIMATE_STATE: ChannelSpec = ChannelSpec {
    topic: "/estimate/state",
    schema: "benthic.EstimatorState",
    json_schema: ESTIMATE,
};
pub const REFERENCE_POSE: ChannelSpec = ChannelSpec {
    topic: "/reference/pose",
    schema: "foxglove.PoseInFrame",
    json_schema: POSE_IN_FRAME,
};
pub const PREDICTED: ChannelSpec = ChannelSpec {
    topic: "/mpc/predicted",
    schema: "foxglove.PosesInFrame",
    json_schema: POSES_IN_FRAME,
};
pub const SOLVER_STATUS: ChannelSpec = ChannelSpec {
    topic: "/mpc/solver",
    schema: "benthic.SolverStatus",
    json_schema: SOLVER,
};
pub const ROUTE: ChannelSpec = ChannelSpec {
    topic: "/route",
    schema: "foxglove.SceneUpdate",
    json_schema: SCENE_UPDATE,
};
pub const EVENTS: ChannelSpec = ChannelSpec {
    topic: "/events",
    schema: "foxglove.Log",
    json_schema: LOG,
};
pub const TRUTH_POSE: ChannelSpec = ChannelSpec {
    topic: "/truth/pose",
    schema: "foxglove.PoseInFrame",
    json_schema: POSE_IN_FRAME,
};

/// Every channel a recording may have (a vehicle-sim recording uses a subset).
pub const ALL: [ChannelSpec; 12] = [
    CAN_RX,
    CAN_TX,
    DECODED_RX,
    TICKS,
    ESTIMATE_POSE,
    ESTIMATE_STATE,
    REFERENCE_POSE,
    PREDICTED,
    SOLVER_STATUS,
    ROUTE,
    EVENTS,
    TRUTH_POSE,
];

/// The map frame of every pose (x east, y north, metres).
pub const FRAME_ID: &str = "map";

/// A standalone schema (for tests that validate the shape of the time stamp).
pub const TIME_SCHEMA: &str = TIME;

#[derive(Debug, Clone, Copy, Serialize)]
pub struct Time {
    pub sec: u64,
    pub nsec: u32,
}

impl From<Duration> for Time {
    fn from(d: Duration) -> Self {
        Self {
            sec: d.as_secs(),
            nsec: d.subsec_nanos(),
        }
    }
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct Vec3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct Quat {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct FoxPose {
    pub position: Vec3,
    pub orientation: Quat,
}

impl From<&Pose> for FoxPose {
    fn from(p: &Pose) -> Self {
        let h = p.heading_rad * 0.5;
        Self {
            position: Vec3 {
                x: p.x_m,
                y: p.y_m,
                z: 0.0,
            },
            orientation: Quat {
                x: 0.0,
                y: 0.0,
                z: h.sin(),
                w: h.cos(),
            },
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct PoseInFrame {
    pub timestamp: Time,
    pub frame_id: &'static str,
    pub pose: FoxPose,
}

impl PoseInFrame {
    pub fn new(at: Duration, p: &Pose) -> Self {
        Self {
            timestamp: at.into(),
            frame_id: FRAME_ID,
            pose: p.into(),
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct PosesInFrame {
    pub timestamp: Time,
    pub frame_id: &'static str,
    pub poses: Vec<FoxPose>,
}

#[derive(Debug, Clone, Serialize)]
pub struct CanFrameMsg {
    pub id: u32,
    pub extended: bool,
    pub kind: &'static str,
    pub len: u8,
    pub data: String,
    /// Set only on a sent frame that did not reach the bus ([`TxOutcome::as_str`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub outcome: Option<&'static str>,
}

fn hex(payload: &[u8]) -> String {
    let mut data = String::with_capacity(16);
    for b in payload {
        data.push_str(&format!("{b:02X}"));
    }
    data
}

impl From<&RawFrame> for CanFrameMsg {
    fn from(f: &RawFrame) -> Self {
        Self {
            id: u32::from(f.id),
            extended: false,
            kind: "data",
            len: f.len.min(8),
            data: hex(f.payload()),
            outcome: None,
        }
    }
}

impl From<&LogFrame> for CanFrameMsg {
    /// Any classic frame: 29-bit, remote (no data) and error frames (`id` = the error class).
    fn from(f: &LogFrame) -> Self {
        Self {
            id: f.id,
            extended: f.extended,
            kind: match f.kind {
                FrameKind::Data => "data",
                FrameKind::Remote => "remote",
                FrameKind::Error => "error",
            },
            len: f.len.min(8),
            data: if f.kind == FrameKind::Remote {
                String::new()
            } else {
                hex(f.payload())
            },
            outcome: None,
        }
    }
}

/// A dropped send as a `/can/tx` message.
pub fn dropped_frame(f: &RawFrame, outcome: TxOutcome) -> CanFrameMsg {
    CanFrameMsg {
        outcome: Some(outcome.as_str()),
        ..CanFrameMsg::from(f)
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct LogMsg {
    pub timestamp: Time,
    pub level: u8,
    pub message: String,
    pub name: &'static str,
    pub file: &'static str,
    pub line: u32,
}

impl LogMsg {
    pub fn new(at: Duration, level: Level, message: String) -> Self {
        Self {
            timestamp: at.into(),
            level: level as u8,
            message,
            name: "benthic",
            file: "",
            line: 0,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct Color {
    pub r: f64,
    pub g: f64,
    pub b: f64,
    pub a: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct LinePrimitive {
    /// 0 = LINE_STRIP.
    #[serde(rename = "type")]
    pub kind: u8,
    pub pose: FoxPose,
    pub thickness: f64,
    pub scale_invariant: bool,
    pub points: Vec<Vec3>,
    pub color: Color,
    pub colors: Vec<Color>,
    pub indices: Vec<u32>,
}

#[derive(Debug, Clone, Serialize)]
pub struct CylinderPrimitive {
    pub pose: FoxPose,
    pub size: Vec3,
    pub bottom_scale: f64,
    pub top_scale: f64,
    pub color: Color,
}

#[derive(Debug, Clone, Serialize)]
pub struct SceneEntity {
    pub timestamp: Time,
    pub frame_id: &'static str,
    pub id: String,
    pub lifetime: Time,
    pub frame_locked: bool,
    pub metadata: Vec<serde_json::Value>,
    pub arrows: Vec<serde_json::Value>,
    pub cubes: Vec<serde_json::Value>,
    pub spheres: Vec<serde_json::Value>,
    pub cylinders: Vec<CylinderPrimitive>,
    pub lines: Vec<LinePrimitive>,
    pub triangles: Vec<serde_json::Value>,
    pub texts: Vec<serde_json::Value>,
    pub models: Vec<serde_json::Value>,
}

#[derive(Debug, Clone, Serialize)]
pub struct SceneUpdate {
    pub deletions: Vec<serde_json::Value>,
    pub entities: Vec<SceneEntity>,
}

/// The route (the sampled reference as a line strip) and the obstacles (circles of their
/// radius, 1 m high) as one scene update.
pub fn route_scene(at: Duration, reference: &[Pose], obstacles: &[(f64, f64, f64)]) -> SceneUpdate {
    let flat = FoxPose::from(&Pose::new(0.0, 0.0, 0.0));
    let entity = |id: &str| SceneEntity {
        timestamp: at.into(),
        frame_id: FRAME_ID,
        id: id.to_string(),
        lifetime: Duration::ZERO.into(),
        frame_locked: false,
        metadata: vec![],
        arrows: vec![],
        cubes: vec![],
        spheres: vec![],
        cylinders: vec![],
        lines: vec![],
        triangles: vec![],
        texts: vec![],
        models: vec![],
    };
    let mut route = entity("route");
    route.lines.push(LinePrimitive {
        kind: 0,
        pose: flat,
        thickness: 0.3,
        scale_invariant: false,
        points: reference
            .iter()
            .map(|p| Vec3 {
                x: p.x_m,
                y: p.y_m,
                z: 0.0,
            })
            .collect(),
        color: Color {
            r: 0.2,
            g: 0.6,
            b: 1.0,
            a: 1.0,
        },
        colors: vec![],
        indices: vec![],
    });
    let mut obs = entity("obstacles");
    obs.cylinders = obstacles
        .iter()
        .map(|&(x, y, r)| CylinderPrimitive {
            pose: FoxPose::from(&Pose::new(x, y, 0.0)),
            size: Vec3 {
                x: 2.0 * r,
                y: 2.0 * r,
                z: 1.0,
            },
            bottom_scale: 1.0,
            top_scale: 1.0,
            color: Color {
                r: 1.0,
                g: 0.3,
                b: 0.2,
                a: 0.6,
            },
        })
        .collect();
    SceneUpdate {
        deletions: vec![],
        entities: vec![route, obs],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_schema_is_json_and_topics_are_unique() {
        let mut topics = std::collections::BTreeSet::new();
        for c in ALL {
            let v: serde_json::Value =
                serde_json::from_str(c.json_schema).unwrap_or_else(|e| panic!("{}: {e}", c.topic));
            assert_eq!(v["title"], c.schema, "{}", c.topic);
            assert!(topics.insert(c.topic), "{} twice", c.topic);
        }
        let _: serde_json::Value = serde_json::from_str(TIME_SCHEMA).expect("json");
    }

    #[test]
    fn poses_carry_the_heading_as_a_yaw_quaternion() {
        let p = PoseInFrame::new(
            Duration::new(3, 5),
            &Pose::new(1.0, 2.0, std::f64::consts::FRAC_PI_2),
        );
        let v = serde_json::to_value(&p).expect("json");
        assert_eq!(v["timestamp"]["sec"], 3);
        assert_eq!(v["timestamp"]["nsec"], 5);
        assert_eq!(v["frame_id"], "map");
        let q = &v["pose"]["orientation"];
        let z = q["z"].as_f64().expect("z");
        let w = q["w"].as_f64().expect("w");
        assert!((z - w).abs() < 1e-12 && (z * z + w * w - 1.0).abs() < 1e-12);
        let f = RawFrame::new(0x100, &[0xAB, 1]).expect("frame");
        let m = serde_json::to_value(CanFrameMsg::from(&f)).expect("json");
        assert_eq!(m["data"], "AB01");
        assert_eq!(m["len"], 2);
    }
}
