//! Cross-check of benthic's DBC codec against python-cantools reading the same DBC file
//! (`tests/cantools_check.py`), in both directions.
//!
//! Needs `BENTHIC_PYTHON` = a python with cantools. Without it the test fails, unless
//! `BENTHIC_SKIP_PYTHON=1` says to skip (`tests/common/python.rs`, the rule every test binary
//! shares).

use benthic::inputs::{SensorInput, Track};
use benthic::wire::crc::frame_crc;
use benthic::wire::dbc::{Codec, MessageKind};
use benthic::wire::frame::{
    Attitude, Decoded, FaultBits, FrameError, MissionProgress, ModeRequest, MotorSetpoint,
    RawFrame, ResumeState, StatusMode, SupervisorStatus, SurfaceCommand,
};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

/// DBC limit of InsAttitude.Heading: π rounded up onto the 1e-4 rad grid.
const HEADING_MAX_RAD: f64 = 31_416.0e-4;

const SENT_AT: Duration = Duration::from_secs(1000);

#[path = "common/python.rs"]
mod python_env;

fn python() -> Option<String> {
    python_env::python("cantools cross-check")
}

fn manifest(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// Runs the reference script in `mode` with `input` lines; returns its output lines.
fn run_script(py: &str, mode: &str, input: Vec<String>) -> Vec<String> {
    let mut child = Command::new(py)
        .arg(manifest("tests/cantools_check.py"))
        .arg(manifest("can_dbc/benthic.dbc"))
        .arg(mode)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot run BENTHIC_PYTHON={py}: {e}"));
    let mut stdin = child.stdin.take().expect("piped stdin");
    // A writer thread, so that a full stdout pipe cannot deadlock us against the script.
    let writer = std::thread::spawn(move || {
        for line in input {
            writeln!(stdin, "{line}").expect("script reads stdin");
        }
    });
    let out = child.wait_with_output().expect("script runs");
    writer.join().expect("writer thread");
    assert!(
        out.status.success(),
        "cantools_check.py {mode} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
        .expect("utf-8 output")
        .lines()
        .map(str::to_string)
        .collect()
}

fn parse_frame(line: &str) -> RawFrame {
    let (id, hex) = line.split_once('#').expect("ID#HEX");
    let bytes: Vec<u8> = (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).expect("hex"))
        .collect();
    RawFrame::new(u16::from_str_radix(id, 16).expect("hex id"), &bytes).expect("valid frame")
}

#[derive(Debug, Clone, Copy)]
enum Row {
    Setpoint(MotorSetpoint),
    Command(SurfaceCommand),
    Status(SupervisorStatus),
    Attitude(Attitude),
    Sensor(SensorInput),
    Progress(MissionProgress),
}

fn flag(b: bool) -> u8 {
    u8::from(b)
}

fn age_s(valid_at: Duration) -> f64 {
    SENT_AT.saturating_sub(valid_at).as_secs_f64()
}

impl Row {
    fn encode(&self, c: &Codec) -> Result<RawFrame, FrameError> {
        match self {
            Row::Setpoint(s) => c.encode_setpoint(s),
            Row::Command(s) => c.encode_command(s),
            Row::Status(s) => c.encode_status(s),
            Row::Attitude(a) => c.encode_attitude(a),
            Row::Sensor(s) => c.encode_sensor(s, SENT_AT),
            Row::Progress(p) => c.encode_progress(p),
        }
    }

    fn json(&self) -> Value {
        let (message, signals) = match *self {
            Row::Setpoint(s) => (
                "MotorSetpoint",
                json!({"LeftSetpoint": s.left_rad_s, "RightSetpoint": s.right_rad_s,
                       "Counter": s.counter, "Enable": flag(s.enable)}),
            ),
            Row::Command(s) => (
                "SurfaceCommand",
                json!({"ModeRequest": s.mode_request as u8, "EStop": flag(s.estop),
                       "ClearEStop": flag(s.clear_estop), "Freshness": s.freshness_low,
                       "Mac": s.mac}),
            ),
            Row::Status(s) => (
                "SupervisorStatus",
                json!({"Mode": s.mode as u8, "Faults": s.faults.bits(),
                       "LateralDeviation": s.lateral_deviation_m,
                       "SolveTime": s.solve_time_us, "Cycle": s.cycle}),
            ),
            Row::Attitude(a) => (
                "InsAttitude",
                json!({"Heading": a.heading_rad, "YawRate": a.yaw_rate_rad_s, "Roll": a.roll_rad,
                       "Pitch": a.pitch_rad, "HeadingSigma": a.heading_sigma_rad}),
            ),
            Row::Sensor(SensorInput::Encoder {
                track,
                wheel_speed_rad_s,
                ticks,
            }) => (
                if track == Track::Left {
                    "TrackEncoderLeft"
                } else {
                    "TrackEncoderRight"
                },
                json!({"WheelSpeed": wheel_speed_rad_s, "Ticks": ticks}),
            ),
            Row::Sensor(SensorInput::InsPosition {
                east_m,
                north_m,
                sigma_m,
                valid_at,
            }) => (
                "InsPosition",
                json!({"East": east_m, "North": north_m, "Sigma": sigma_m, "Age": age_s(valid_at)}),
            ),
            Row::Sensor(SensorInput::UsblFix {
                east_m,
                north_m,
                sigma_m,
                valid_at,
            }) => (
                "UsblFix",
                json!({"East": east_m, "North": north_m, "Sigma": sigma_m, "Age": age_s(valid_at)}),
            ),
            Row::Progress(p) => (
                "MissionProgress",
                json!({"Progress": p.progress_m, "RouteLength": p.route_length_m,
                       "ResumeState": p.resume as u8, "SegmentsCompleted": p.segments_completed}),
            ),
            Row::Sensor(SensorInput::InsAttitude { .. }) => unreachable!("rows use Row::Attitude"),
        };
        json!({"message": message, "signals": signals})
    }
}

/// Physical value of every signal of a frame, as benthic decodes it (Crc left out).
fn rust_signals(c: &Codec, f: &RawFrame) -> Result<Vec<(&'static str, f64)>, FrameError> {
    let d = c.decode(f, SENT_AT)?;
    let b = |v: bool| f64::from(u8::from(v));
    Ok(match d {
        Decoded::Setpoint(s) => vec![
            ("LeftSetpoint", s.left_rad_s),
            ("RightSetpoint", s.right_rad_s),
            ("Counter", f64::from(s.counter)),
            ("Enable", b(s.enable)),
        ],
        Decoded::Command(s) => vec![
            ("ModeRequest", f64::from(s.mode_request as u8)),
            ("EStop", b(s.estop)),
            ("ClearEStop", b(s.clear_estop)),
            ("Freshness", f64::from(s.freshness_low)),
            ("Mac", f64::from(s.mac)),
        ],
        Decoded::Progress(p) => vec![
            ("Progress", p.progress_m),
            ("RouteLength", p.route_length_m),
            ("ResumeState", f64::from(p.resume as u8)),
            ("SegmentsCompleted", f64::from(p.segments_completed)),
        ],
        Decoded::Status(s) => vec![
            ("Mode", f64::from(s.mode as u8)),
            ("Faults", f64::from(s.faults.bits())),
            ("LateralDeviation", s.lateral_deviation_m),
            ("SolveTime", f64::from(s.solve_time_us)),
            ("Cycle", f64::from(s.cycle)),
        ],
        Decoded::Sensor(SensorInput::InsAttitude { .. }) => {
            let a = c.decode_attitude(f)?;
            vec![
                ("Heading", a.heading_rad),
                ("YawRate", a.yaw_rate_rad_s),
                ("Roll", a.roll_rad),
                ("Pitch", a.pitch_rad),
                ("HeadingSigma", a.heading_sigma_rad),
            ]
        }
        Decoded::Sensor(SensorInput::Encoder {
            wheel_speed_rad_s,
            ticks,
            ..
        }) => {
            vec![
                ("WheelSpeed", wheel_speed_rad_s),
                ("Ticks", f64::from(ticks)),
            ]
        }
        Decoded::Sensor(
            SensorInput::InsPosition {
                east_m,
                north_m,
                sigma_m,
                valid_at,
            }
            | SensorInput::UsblFix {
                east_m,
                north_m,
                sigma_m,
                valid_at,
            },
        ) => vec![
            ("East", east_m),
            ("North", north_m),
            ("Sigma", sigma_m),
            ("Age", age_s(valid_at)),
        ],
    })
}

/// In-range rows (random over the full ranges, plus the ends and rounding ties) and rows just
/// outside the ranges.
fn table(rng: &mut ChaCha8Rng) -> (Vec<Row>, Vec<Row>) {
    let mut ok = Vec::new();
    let secs = Duration::from_secs_f64;
    let mut u = |lo: f64, hi: f64| rng.random_range(lo..=hi);
    for i in 0..60u32 {
        let k = (i % 16) as u8;
        ok.push(Row::Setpoint(MotorSetpoint {
            left_rad_s: u(-30.0, 30.0),
            right_rad_s: u(-30.0, 30.0),
            enable: i % 3 != 0,
            counter: k,
        }));
        ok.push(Row::Command(SurfaceCommand {
            mode_request: ModeRequest::ALL[(i % 5) as usize],
            estop: i % 2 == 0,
            clear_estop: i % 7 == 0,
            freshness_low: u(0.0, 16_777_215.0) as u32,
            mac: u(0.0, 4_294_967_295.0) as u32,
        }));
        ok.push(Row::Status(SupervisorStatus {
            mode: StatusMode::ALL[(i % 6) as usize],
            faults: FaultBits::from_bits((u(0.0, 4095.0)) as u16),
            lateral_deviation_m: u(-32.767, 32.767),
            solve_time_us: u(0.0, 1_310_700.0) as u32,
            cycle: u(0.0, 65535.0) as u16,
        }));
        ok.push(Row::Progress(MissionProgress {
            progress_m: u(0.0, 838_860.75),
            route_length_m: u(0.0, 838_860.75),
            resume: ResumeState::ALL[(i % 6) as usize],
            segments_completed: u(0.0, 4095.0) as u16,
        }));
        ok.push(Row::Attitude(Attitude {
            heading_rad: u(-HEADING_MAX_RAD, HEADING_MAX_RAD),
            yaw_rate_rad_s: u(-3.0, 3.0),
            heading_sigma_rad: u(0.0, 0.1023),
            roll_rad: u(-1.57, 1.57),
            pitch_rad: u(-1.57, 1.57),
        }));
        let track = if i % 2 == 0 {
            Track::Left
        } else {
            Track::Right
        };
        ok.push(Row::Sensor(SensorInput::Encoder {
            track,
            wheel_speed_rad_s: u(-30.0, 30.0),
            ticks: u(0.0, 4_294_967_295.0) as u32,
        }));
        ok.push(Row::Sensor(SensorInput::InsPosition {
            east_m: u(-160_000.0, 160_000.0),
            north_m: u(-160_000.0, 160_000.0),
            sigma_m: u(0.0, 12.75),
            valid_at: SENT_AT - secs(u(0.0, 0.63)),
        }));
        ok.push(Row::Sensor(SensorInput::UsblFix {
            east_m: u(-160_000.0, 160_000.0),
            north_m: u(-160_000.0, 160_000.0),
            sigma_m: u(0.0, 25.5),
            valid_at: SENT_AT - secs(u(0.0, 20.46)),
        }));
    }
    let sp = |l, r| {
        Row::Setpoint(MotorSetpoint {
            left_rad_s: l,
            right_rad_s: r,
            enable: true,
            counter: 0,
        })
    };
    let st = |dev, solve| {
        Row::Status(SupervisorStatus {
            mode: StatusMode::Fault,
            faults: FaultBits::ALL,
            lateral_deviation_m: dev,
            solve_time_us: solve,
            cycle: 65535,
        })
    };
    let prog = |p, l, k| {
        Row::Progress(MissionProgress {
            progress_m: p,
            route_length_m: l,
            resume: ResumeState::Complete,
            segments_completed: k,
        })
    };
    let pos = |e, n, s, age| {
        Row::Sensor(SensorInput::InsPosition {
            east_m: e,
            north_m: n,
            sigma_m: s,
            valid_at: SENT_AT - secs(age),
        })
    };
    ok.extend([
        sp(30.0, -30.0),
        sp(0.0016, -0.0016),
        sp(0.0005, -0.0005),
        sp(0.0015, -0.0025),
        st(32.767, 1_310_700),
        st(-32.767, 0),
        st(0.0, 30),
        st(0.0, 50),
        st(0.0, 70),
        pos(160_000.0, -160_000.0, 12.75, 0.63),
        pos(-0.005, 0.015, 0.0, 0.0),
        prog(838_860.75, 0.0, 4095),
        prog(0.05, 838_860.7, 1),
        Row::Attitude(Attitude {
            heading_rad: HEADING_MAX_RAD,
            yaw_rate_rad_s: -3.0,
            heading_sigma_rad: 0.1023,
            roll_rad: -1.57,
            pitch_rad: 1.57,
        }),
    ]);
    let bad = vec![
        sp(30.002, 0.0),
        sp(0.0, -30.002),
        st(32.769, 0),
        st(0.0, 1_310_740),
        pos(160_000.02, 0.0, 1.0, 0.1),
        prog(838_860.8, 1.0, 0),
        prog(-0.05, 1.0, 0),
        prog(1.0, 1.0, 4096),
        pos(0.0, 0.0, 12.8, 0.1),
        pos(0.0, 0.0, 1.0, 0.65),
        Row::Attitude(Attitude {
            heading_rad: 3.1418,
            yaw_rate_rad_s: 0.0,
            heading_sigma_rad: 0.0,
            roll_rad: 0.0,
            pitch_rad: 0.0,
        }),
        Row::Status(SupervisorStatus {
            mode: StatusMode::Done,
            faults: FaultBits::from_bits(0x1000),
            lateral_deviation_m: 0.0,
            solve_time_us: 0,
            cycle: 0,
        }),
    ];
    (ok, bad)
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * a.abs().max(b.abs()).max(1.0)
}

#[test]
fn benthic_and_cantools_agree_in_both_directions() {
    let Some(py) = python() else { return };
    let c = Codec::embedded().expect("embedded DBC");
    let mut rng = ChaCha8Rng::seed_from_u64(0xBE47_41C0);
    let (ok_rows, bad_rows) = table(&mut rng);

    // 1. Encode: identical frames, including the CRC byte; both reject the same bad rows.
    let rows: Vec<Row> = ok_rows.iter().chain(&bad_rows).copied().collect();
    let py_lines = run_script(
        &py,
        "encode",
        rows.iter().map(|r| r.json().to_string()).collect(),
    );
    assert_eq!(py_lines.len(), rows.len());
    let mut rust_frames = Vec::new();
    for (i, (row, py_line)) in rows.iter().zip(&py_lines).enumerate() {
        match row.encode(&c) {
            Ok(f) => {
                assert_eq!(&f.to_string(), py_line, "row {i}: {row:?}");
                rust_frames.push(f);
            }
            Err(e) => assert!(
                py_line.starts_with("ERR"),
                "row {i}: benthic says {e}, cantools {py_line}"
            ),
        }
    }
    assert_eq!(
        rust_frames.len(),
        ok_rows.len(),
        "every in-range row encodes"
    );

    // 2. benthic decodes the cantools frames back to the table within half an LSB.
    for (row, line) in ok_rows.iter().zip(&py_lines) {
        let got = rust_signals(&c, &parse_frame(line)).expect("decodes");
        let want = &row.json()["signals"];
        for (name, value) in got {
            let spec = c
                .message(c.kind_of(parse_frame(line).id).expect("known id"))
                .signals
                .iter()
                .find(|s| s.name == name)
                .expect("signal")
                .clone();
            let w = want[name].as_f64().expect("number");
            assert!(
                (value - w).abs() <= 0.5 * spec.factor + 1e-6,
                "{name}: {value} vs {w}"
            );
        }
    }

    // 3. Decode: cantools decodes benthic's frames and random payloads (valid CRC) like benthic.
    let mut frames = rust_frames.clone();
    for m in c.messages() {
        for _ in 0..64 {
            let mut data = [0u8; 8];
            rng.fill_bytes(&mut data[..usize::from(m.dlc)]);
            if let Some(i) = m.crc_byte {
                data[i] = frame_crc(m.id, &data[..usize::from(m.dlc)], i);
            }
            frames.push(RawFrame {
                id: m.id,
                data,
                len: m.dlc,
            });
        }
    }
    let corrupt = {
        let mut f = c
            .encode_setpoint(&MotorSetpoint {
                left_rad_s: 1.0,
                right_rad_s: 1.0,
                enable: true,
                counter: 1,
            })
            .expect("encodes");
        f.data[0] ^= 0x04;
        f
    };
    frames.push(corrupt);
    let py_out = run_script(
        &py,
        "decode",
        frames.iter().map(|f| f.to_string()).collect(),
    );
    assert_eq!(py_out.len(), frames.len());
    let (mut both_ok, mut both_range) = (0, 0);
    for (f, line) in frames.iter().zip(&py_out) {
        let p: Value = serde_json::from_str(line).expect("json");
        let rust = rust_signals(&c, f);
        match rust {
            Ok(values) => {
                assert_eq!(p["in_range"], json!(true), "{f}: {line}");
                assert_ne!(p["crc_ok"], json!(false), "{f}: {line}");
                for (name, v) in values {
                    let w = p["signals"][name].as_f64().expect("number");
                    assert!(close(v, w, 1e-9), "{f} {name}: benthic {v}, cantools {w}");
                }
                both_ok += 1;
            }
            Err(FrameError::OutOfRange { .. }) => {
                assert_eq!(
                    p["in_range"],
                    json!(false),
                    "{f}: benthic OutOfRange, cantools {line}"
                );
                both_range += 1;
            }
            Err(FrameError::BadCrc { .. }) => assert_eq!(p["crc_ok"], json!(false), "{f}: {line}"),
            Err(e) => panic!("{f}: unexpected {e}"),
        }
    }
    let kinds = MessageKind::ALL.len();
    eprintln!(
        "cantools cross-check: {} rows encoded identically, {} bad rows rejected by both, \
         {} frames decoded alike ({both_ok} valid, {both_range} out of range) over {kinds} messages",
        ok_rows.len(),
        bad_rows.len(),
        frames.len()
    );
    assert!(both_ok > 400 && both_range > 50, "{both_ok} {both_range}");
}
