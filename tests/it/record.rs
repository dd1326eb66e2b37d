//! Recording and replay end to end: `benthic sim --record` → `benthic replay --check`
//! (bit-exact), identical content of two seeded recordings, the Foxglove channel layout,
//! rotation, the first difference of a tampered log, candump logs, clean finish on SIGTERM.

use benthic::node::clock::ManualClock;
use benthic::node::inproc::InProcLoop;
use benthic::node::recipe::RunRecipe;
use benthic::record::Recorder;
use benthic::record::candump_sink::CandumpRecorder;
use benthic::record::channels;
use benthic::replay::driver::{CheckOptions, replay};
use benthic::replay::{candump_log, mcap_log};
use benthic::runtime::wall_clock::MonotonicClock;
use benthic::safety::SafetyConfig;
use benthic::supervisor::ControllerChoice;
use benthic::wire::frame::Decoded;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

pub fn benthic() -> Command {
    Command::new(env!("CARGO_BIN_EXE_benthic"))
}

pub fn run_ok(cmd: &mut Command) -> Value {
    let out = cmd.output().expect("benthic runs");
    assert!(
        out.status.success(),
        "{cmd:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&out.stdout)))
}

/// `benthic sim --record` of Case 1 (MPC+KF, correction), seed `seed`.
pub fn record_case1(dir: &Path, name: &str, seed: u64, extra: &[&str]) -> (PathBuf, Value) {
    let p = dir.join(name);
    let v = run_ok(
        benthic()
            .args(["sim", "--json", "--seed", &seed.to_string(), "--record"])
            .arg(&p)
            .args(extra),
    );
    (p, v)
}

/// Messages per topic, with the fields that measure wall-clock compute time blanked: the
/// solver's `solve_time_s` and the status frames' SolveTime bytes (4–5).
fn content(path: &Path) -> BTreeMap<String, Vec<(u64, String)>> {
    let buf = std::fs::read(path).expect("read");
    let s = mcap_log::scan(&buf, path).expect("scan");
    assert!(s.loss.is_none(), "a finished file");
    let mut out: BTreeMap<String, Vec<(u64, String)>> = BTreeMap::new();
    for m in &s.messages {
        let topic = s.channels[&m.channel_id].topic.clone();
        let mut v: Value = serde_json::from_slice(&m.data).expect("JSON message");
        if topic == channels::SOLVER_STATUS.topic {
            v["solve_time_s"] = Value::Null;
        }
        if topic == channels::CAN_TX.topic && v["id"] == 0x200 {
            let mut d = v["data"].as_str().expect("hex").to_string();
            d.replace_range(8..12, "____");
            v["data"] = Value::String(d);
        }
        out.entry(topic)
            .or_default()
            .push((m.log_time, v.to_string()));
    }
    out
}

#[test]
fn sim_record_then_replay_check_is_bit_exact() {
    let dir = tempfile::tempdir().expect("dir");
    let (p, sim) = record_case1(dir.path(), "a.mcap", 42, &[]);
    assert_eq!(sim["final_mode"], "done");
    assert_eq!(sim["cycles_compared"], 100);
    assert!(
        sim["tracking"]["max_m"].as_f64().expect("max") < 0.5,
        "{sim}"
    );
    assert_eq!(sim["record"]["errors"], 0);
    let v = run_ok(benthic().arg("replay").arg(&p).args(["--check", "--json"]));
    let c = &v["check"];
    assert_eq!(c["passed"], true, "{v}");
    assert_eq!(c["mode"], "bit_exact");
    assert_eq!(v["ticks"], sim["ticks"]);
    assert_eq!(c["setpoints_compared"], sim["ticks"]);
    assert_eq!(c["setpoints_identical"], sim["ticks"]);
    assert_eq!(c["statuses_identical"], sim["ticks"]);
    assert_eq!(v["final_mode"], "done");
    // Wall time, so only a bound no loaded host can miss (it catches a replay paced to the log's
    // clock); the ≥ 1000× claim is asserted in CPU time below.
    assert!(v["speed_x"].as_f64().expect("speed") > 100.0, "{v}");
}

/// CPU time of the calling thread (`/proc/thread-self/schedstat`, ns): a speed measured in it
/// does not depend on how many other jobs share the host's cores.
struct ThreadCpuClock;

impl benthic::node::clock::Clock for ThreadCpuClock {
    fn now(&self) -> Duration {
        let s = std::fs::read_to_string("/proc/thread-self/schedstat")
            .expect("/proc/thread-self/schedstat (Linux with CONFIG_SCHED_INFO)");
        let ns = s.split_whitespace().next().and_then(|x| x.parse().ok());
        Duration::from_nanos(ns.unwrap_or_else(|| panic!("schedstat {s:?}")))
    }
}

/// The replay's ≥ 1000× real time (docs/recording.md), in CPU time of the replaying thread, so
/// that a busy CI machine cannot fail it: Case 1 (110 ticks, 109 s of log) read back and
/// replayed with the bit-exact check, best of three. Measured 11 600–14 700× (2-core CI machine,
/// load average 2.6; the wall-clock
/// figures, ~2 350× for a 1-hour log, come from `cargo bench --bench replay`).
#[test]
fn replay_check_runs_at_least_1000x_real_time_in_cpu_time() {
    let dir = tempfile::tempdir().expect("dir");
    let (p, _) = record_case1(dir.path(), "a.mcap", 42, &[]);
    let log = mcap_log::read(&[p]).expect("read");
    let recipe = log.recipe.clone().expect("recipe");
    let opts = CheckOptions {
        check: true,
        tolerance_rad_s: 0.0,
    };
    let mut best: f64 = 0.0;
    for _ in 0..3 {
        let s = replay(&log, &recipe, opts, &ThreadCpuClock, &mut |_| {}).expect("replay");
        assert!(s.check.expect("checked").passed);
        assert!(s.duration_s > 100.0, "{} s of log", s.duration_s);
        eprintln!(
            "replay of {:.1} s of log: {:.2} ms of CPU = {:.0}x",
            s.duration_s,
            s.wall_s * 1e3,
            s.speed_x
        );
        best = best.max(s.speed_x);
    }
    assert!(best >= 1000.0, "replay at {best:.0}x real time in CPU time");
}

#[test]
fn recording_the_same_seeded_run_twice_gives_identical_content() {
    let dir = tempfile::tempdir().expect("dir");
    let (a, _) = record_case1(dir.path(), "a.mcap", 9, &[]);
    let (b, _) = record_case1(dir.path(), "b.mcap", 9, &[]);
    let (ca, cb) = (content(&a), content(&b));
    assert_eq!(ca.keys().collect::<Vec<_>>(), cb.keys().collect::<Vec<_>>());
    for (topic, msgs) in &ca {
        assert_eq!(msgs.len(), cb[topic].len(), "{topic}");
        for (i, (x, y)) in msgs.iter().zip(&cb[topic]).enumerate() {
            assert_eq!(x, y, "{topic} message {i}");
        }
    }
    // A different seed is a different run.
    let (c, _) = record_case1(dir.path(), "c.mcap", 10, &[]);
    assert_ne!(content(&c)["/can/rx"], ca["/can/rx"]);
}

#[test]
fn a_recording_has_the_documented_channels_schemas_and_counts() {
    let dir = tempfile::tempdir().expect("dir");
    let (p, sim) = record_case1(dir.path(), "a.mcap", 42, &[]);
    let buf = std::fs::read(&p).expect("read");
    let s = mcap_log::scan(&buf, &p).expect("scan");
    let ticks = sim["ticks"].as_u64().expect("ticks") as usize;
    let mut count: BTreeMap<&str, usize> = BTreeMap::new();
    for m in &s.messages {
        *count
            .entry(s.channels[&m.channel_id].topic.as_str())
            .or_default() += 1;
    }
    for spec in channels::ALL {
        let c = s
            .channels
            .values()
            .find(|c| c.topic == spec.topic)
            .unwrap_or_else(|| panic!("channel {}", spec.topic));
        assert_eq!(c.message_encoding, "json");
        let (h, data) = &s.schemas[&c.schema_id];
        assert_eq!(h.name, spec.schema);
        assert_eq!(h.encoding, "jsonschema");
        assert_eq!(data.as_slice(), spec.json_schema.as_bytes());
    }
    assert_eq!(count["/supervisor/tick"], ticks);
    assert_eq!(count["/can/tx"], 2 * ticks, "setpoint + status per tick");
    assert_eq!(count["/reference/pose"], ticks);
    assert_eq!(count["/truth/pose"], ticks);
    assert_eq!(count["/can/decoded"], count["/can/rx"]);
    assert!(count["/can/rx"] > 150 * 100, "50 Hz × 3 sensors for 100 s");
    assert!(count["/estimate/pose"] >= 100 && count["/mpc/predicted"] >= 100);
    assert!(count["/route"] >= 1 && count["/events"] >= 2, "{count:?}");
    let meta = s
        .metadata
        .iter()
        .find(|m| m.name == "benthic.recipe")
        .expect("recipe metadata");
    let r = RunRecipe::from_json(&meta.metadata["recipe"]).expect("recipe");
    assert_eq!(r.controller, ControllerChoice::MpcKf);
    assert_eq!(r.seed, Some(42));
    assert_eq!(meta.metadata["node"], "sim");
}

#[test]
fn rotated_parts_replay_as_one_run() {
    let dir = tempfile::tempdir().expect("dir");
    let (p, sim) = record_case1(dir.path(), "r.mcap", 42, &["--rotate-s", "30"]);
    let files = sim["record"]["files"].as_array().expect("files").len();
    assert_eq!(files, 4, "110 s of log in 30 s parts: {sim}");
    assert!(dir.path().join("r-0003.mcap").exists());
    let v = run_ok(benthic().arg("replay").arg(&p).args(["--check", "--json"]));
    assert_eq!(v["files"].as_array().map(Vec::len), Some(4));
    assert_eq!(v["check"]["passed"], true, "{v}");
    assert_eq!(v["check"]["setpoints_identical"], sim["ticks"]);
}

#[test]
fn check_reports_the_first_difference_with_its_time_and_both_values() {
    let dir = tempfile::tempdir().expect("dir");
    let (p, _) = record_case1(dir.path(), "a.mcap", 42, &[]);
    let mut log = mcap_log::read(std::slice::from_ref(&p)).expect("read");
    let recipe = log.recipe.clone().expect("recipe");
    // A recorded setpoint 0.002 rad/s off, re-encoded with a valid counter and CRC.
    let codec = benthic::wire::dbc::Codec::embedded().expect("codec");
    let sp = log.outputs[40]
        .setpoint
        .as_mut()
        .expect("recorded setpoint");
    let Ok(Decoded::Setpoint(mut m)) = codec.decode(sp, Duration::from_secs(100)) else {
        panic!("not a setpoint");
    };
    m.left_rad_s += 0.002;
    *sp = codec.encode_setpoint(&m).expect("encodes");
    let opts = CheckOptions {
        check: true,
        tolerance_rad_s: 0.0,
    };
    let s = replay(&log, &recipe, opts, &MonotonicClock::default(), &mut |_| {}).expect("replays");
    let c = s.check.expect("check");
    assert!(!c.passed);
    assert_eq!(c.setpoints_identical, c.setpoints_compared - 1);
    let d = c.first_difference.expect("difference");
    assert_eq!(d.tick, 40);
    assert_eq!(d.frame, "MotorSetpoint");
    assert_ne!(d.recorded, d.replayed);
    assert!(
        d.recorded_value.contains("left") && d.replayed_value.contains("left"),
        "{d:?}"
    );
    assert_ne!(d.recorded_value, d.replayed_value);
    assert!(d.time_s > 30.0 && d.time_s < 50.0, "{d:?}");
    // The CLI exits non-zero with that report.
    std::fs::write(dir.path().join("x.txt"), "not a log").expect("write");
    let out = benthic()
        .arg("replay")
        .arg(dir.path().join("x.txt"))
        .output()
        .expect("runs");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not an MCAP file or a candump log"));
}

/// The in-process loop written as a candump log (wall stamps from a fixed epoch), read back
/// with the configuration given separately: ticks come from the setpoint lines. The stamps
/// are microseconds, the loop's times are exact 10 ms steps, so the replay is exact here.
#[test]
fn a_candump_log_replays_with_ticks_from_its_setpoint_lines() {
    let dir = tempfile::tempdir().expect("dir");
    let path = dir.path().join("a.log");
    let mut recipe = RunRecipe::builtin("case1", ControllerChoice::MpcKf);
    recipe.safety = SafetyConfig::unattended();
    let mut lp = InProcLoop::from_recipe(&recipe).expect("loop");
    let mut rec = CandumpRecorder::create(
        path.clone(),
        "vcan0",
        Duration::from_secs(1_700_000_000),
        1.0,
        Box::new(ManualClock::default()),
        false,
    )
    .expect("create");
    lp.run(&mut rec);
    let sum = rec.finish().expect("finish");
    let text = std::fs::read_to_string(&path).expect("read");
    assert!(
        text.starts_with("(1700000000.000000) vcan0 "),
        "{}",
        &text[..60]
    );
    assert_eq!(text.lines().count() as u64, sum.messages);
    let (log, skipped) = candump_log::read(std::slice::from_ref(&path), 1.0).expect("parse");
    assert_eq!(skipped, 0);
    assert_eq!(log.ticks() as u64, sum.ticks);
    let opts = CheckOptions {
        check: true,
        tolerance_rad_s: 0.0,
    };
    let s = replay(&log, &recipe, opts, &MonotonicClock::default(), &mut |_| {}).expect("replay");
    let c = s.check.expect("check");
    assert!(c.passed, "{c:?}");
    assert_eq!(c.setpoints_identical, sum.ticks);
}

#[test]
fn sigterm_finishes_the_recording_cleanly() {
    let dir = tempfile::tempdir().expect("dir");
    let p = dir.path().join("t.mcap");
    let child = benthic()
        .args(["sim", "--json", "--time-scale", "20", "--record"])
        .arg(&p)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn");
    std::thread::sleep(Duration::from_millis(1500));
    let st = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(st.success());
    let out = child.wait_with_output().expect("wait");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["interrupted"], true, "{v}");
    let buf = std::fs::read(&p).expect("read");
    let s = mcap_log::scan(&buf, &p).expect("scan");
    assert!(s.loss.is_none(), "footer written: {:?}", s.loss);
    let r = run_ok(benthic().arg("replay").arg(&p).args(["--check", "--json"]));
    assert_eq!(r["check"]["passed"], true);
    let ticks = r["ticks"].as_u64().expect("ticks");
    assert!((5..100).contains(&ticks), "interrupted part-way: {ticks}");
}
