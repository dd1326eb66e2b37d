//! Recording and replay on kernel vcan: a `benthic run` recording replays bit-exact and a real
//! `candump -l` capture of the same loop is read by `benthic replay`; a candump log of a closed
//! loop played with can-utils' `canplayer` while a second `benthic run` listens gives the same
//! setpoints (tolerance below); `replay --onto` plays a recording's inputs with their timing.

use crate::harness::*;
use crate::stall::{ENVIRONMENT, STALLED, stalled_between_wall, timed};
use benthic::replay::mcap_log;
use benthic::wire::candump::parse_log;
use benthic::wire::frame::{MotorSetpoint, RawFrame};
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, SystemTime};

fn replay_json(list: &[&str]) -> Value {
    let out = Command::new(BIN).args(list).output().expect("replay runs");
    assert!(
        out.status.success(),
        "benthic {list:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON")
}

/// The MotorSetpoint lines of a candump log, in order, with their (wall) time stamps.
fn setpoints(log: &Path) -> Vec<(SystemTime, MotorSetpoint)> {
    let text = std::fs::read_to_string(log).expect("log");
    parse_log(&text)
        .expect("candump log")
        .iter()
        .filter_map(|l| Some((SystemTime::UNIX_EPOCH + l.time, l.frame.to_raw()?)))
        .filter_map(|(at, f): (SystemTime, RawFrame)| Some((at, setpoint_of(&f)?)))
        .collect()
}

/// An enabled setpoint of a run: when it was sent (wall) and (left, right).
#[derive(Debug, Clone, Copy)]
struct Sp {
    at: SystemTime,
    lr: (f64, f64),
}

/// Enabled setpoints of a candump log's MotorSetpoint lines, in order.
fn enabled_setpoints(log: &Path) -> Vec<Sp> {
    setpoints(log)
        .iter()
        .filter(|(_, s)| s.enable)
        .map(|&(at, s)| Sp {
            at,
            lr: (s.left_rad_s, s.right_rad_s),
        })
        .collect()
}

/// Whether each MotorSetpoint line of a candump log is enabled, in order.
fn all_setpoints(log: &Path) -> Vec<bool> {
    setpoints(log).iter().map(|(_, s)| s.enable).collect()
}

/// The JSON summary of a replay whose `--check` may fail (it is printed before the exit code).
fn replay_json_any(list: &[&str]) -> Value {
    let out = Command::new(BIN).args(list).output().expect("replay runs");
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "benthic {list:?}: no JSON ({e}): {}",
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

fn dir() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

/// A closed loop on `iface`: `mission` are the options both processes get (scenario, time
/// scale, duration), the supervisor records with `rec`. Logging at "error": the estimator's
/// late-odometry warnings would otherwise fill the stderr pipes, which are read at the end.
fn closed_loop(iface: &str, mission: &[&str], rec: &[&str]) -> (Value, Value) {
    closed_loop_with(iface, mission, rec, &[])
}

/// As [`closed_loop`], the vehicle recording with `vehicle_rec`.
fn closed_loop_with(
    iface: &str,
    mission: &[&str],
    rec: &[&str],
    vehicle_rec: &[&str],
) -> (Value, Value) {
    let safety = relaxed_safety();
    let mut v = args(&["vehicle-sim", "--iface", iface, "--exit-on-done"]);
    v.extend(args(mission));
    v.extend(args(vehicle_rec));
    let mut r = args(&[
        "run",
        "--iface",
        iface,
        "--auto-start",
        "--exit-on-done",
        "--safety",
        &safety,
    ]);
    r.extend(args(mission));
    r.extend(args(rec));
    // The supervisor first, waiting in Standby, as the canplayer listener does: no fix the
    // vehicle measures can then predate its epoch. With the vehicle first, a position fix
    // measured in its first few hundred ms and received after the run started was dropped
    // (`before_epoch`), the run waited a second for the next one, and its route clock started a
    // second later than the listener's (290 against 300 enabled ticks: 2 of 7 canplayer runs
    // failed so).
    let run = Proc::spawn_logging("run", &r, "error");
    std::thread::sleep(Duration::from_millis(300));
    let vehicle = Proc::spawn_logging("vehicle-sim", &v, "error");
    let rs = run.json(Duration::from_secs(120));
    let vs = vehicle.json(Duration::from_secs(30));
    (rs, vs)
}

/// The time scale of the recorded Case 1 closed loop (1 Hz, 100 cycles, to the end, as the
/// closed-loop test): a 500 ms wall period, so that the guest's ordinary stalls of tens of ms
/// stay far from its deadline and from the relaxed 1 s (500 ms wall) sensor timeouts.
const RECORDED_K: &str = "2";

/// One closed loop serves two checks (a Case 1 loop is the suite's costliest part): the
/// supervisor's own recording replays bit-exact, and a real `candump -l` capture of the same
/// bus, taken beside it, is read by `benthic replay`.
#[test]
fn a_closed_loop_recorded_by_run_replays_bit_exact_and_its_candump_l_capture_replays() {
    timed(
        "a_closed_loop_recorded_by_run_replays_bit_exact_and_its_candump_l_capture_replays",
        Duration::from_millis(200),
        || {
            let _v = Vcan::new("bvcan8");
            let d = dir();
            let mcap = d.path().join("run.mcap");
            let log = d.path().join("run.log");
            let vmcap = d.path().join("vehicle.mcap");
            let capture_dir = d.path().join("capture");
            std::fs::create_dir(&capture_dir).expect("capture dir");
            let dump = CandumpL::start("bvcan8", &capture_dir);
            let (rs, vs) = closed_loop_with(
                "bvcan8",
                &["--time-scale", RECORDED_K, "--max-duration-s", "300"],
                &[
                    "--record",
                    &mcap.display().to_string(),
                    "--candump",
                    &log.display().to_string(),
                ],
                &["--record", &vmcap.display().to_string()],
            );
            let capture = dump.finish();
            assert_eq!(rs["final_mode"], "done", "{rs}");
            check_run_recording(&rs, &vs, &mcap, &log, &vmcap);
            check_candump_capture(&rs, &capture);
        },
    );
}

/// `candump -l IFACE` writing its candump-*.log into a directory of its own.
struct CandumpL {
    child: std::process::Child,
    dir: std::path::PathBuf,
}

impl CandumpL {
    fn start(iface: &str, dir: &Path) -> Self {
        let child = Command::new("candump")
            .args(["-l", iface])
            .current_dir(dir)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("candump (Debian can-utils) must be installed");
        std::thread::sleep(Duration::from_millis(200));
        Self {
            child,
            dir: dir.to_path_buf(),
        }
    }

    /// Stops it (SIGINT, as a user would) and returns the log it wrote.
    fn finish(mut self) -> std::path::PathBuf {
        std::thread::sleep(Duration::from_millis(200));
        let _ = Command::new("kill")
            .args(["-INT", &self.child.id().to_string()])
            .status();
        let _ = self.child.wait();
        std::fs::read_dir(&self.dir)
            .expect("dir")
            .filter_map(Result::ok)
            .map(|e| e.path())
            .find(|p| p.extension().is_some_and(|x| x == "log"))
            .expect("candump -l wrote candump-*.log")
    }
}

impl Drop for CandumpL {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The supervisor's MCAP recording replays bit-exact; the vehicle's recording and the
/// supervisor's candump log have what they should.
fn check_run_recording(rs: &Value, vs: &Value, mcap: &Path, log: &Path, vmcap: &Path) {
    let ticks = rs["ticks"].as_u64().expect("ticks");
    assert_eq!(rs["record"]["ticks"].as_u64(), Some(ticks));
    assert_eq!(rs["record"]["errors"], 0);
    // The vehicle's recording: the setpoints and status it received, its sensor frames, truth.
    assert_eq!(vs["record"]["errors"], 0, "{vs}");
    let vbuf = std::fs::read(vmcap).expect("vehicle recording");
    let vscan = mcap_log::scan(&vbuf, vmcap).expect("scan");
    assert!(vscan.loss.is_none());
    assert_eq!(vscan.metadata[0].metadata["node"], "vehicle");
    let count = |topic: &str| {
        vscan
            .messages
            .iter()
            .filter(|m| vscan.channels[&m.channel_id].topic == topic)
            .count()
    };
    assert!(
        count("/can/rx") as u64 >= 2 * ticks - 4,
        "setpoint + status per tick"
    );
    assert!(count("/can/tx") > 100 * 150 && count("/truth/pose") > 100 * 9);
    let v = replay_json(&["replay", &mcap.display().to_string(), "--check", "--json"]);
    eprintln!(
        "run over vcan: {ticks} ticks recorded; replay {:.1} s of log in {:.3} s; check {}",
        v["duration_s"], v["wall_s"], v["check"]
    );
    assert_eq!(v["check"]["passed"], true, "{v}");
    assert_eq!(v["check"]["mode"], "bit_exact");
    assert_eq!(v["check"]["setpoints_identical"].as_u64(), Some(ticks));
    assert_eq!(v["final_mode"], "done");
    // The candump log written beside it has every frame the supervisor saw and sent.
    let lines = parse_log(&std::fs::read_to_string(log).expect("log")).expect("parses");
    let count_id = |id| lines.iter().filter(|l| l.frame.id == id).count() as u64;
    assert_eq!(count_id(0x020), ticks);
    // MissionProgress once a second of ticking (here one per 1 s tick): the run keeps its
    // mission (its own state directory). Not per second of the run's clock, which also counts
    // its start-up before the first tick and its end (116.4 s against 112 ticks once, when the
    // run started before its vehicle).
    let progress = count_id(0x201);
    let ticking_s = ticks as f64 * rs["period_s"].as_f64().expect("period");
    assert!(
        (progress as f64 - ticking_s).abs() <= 2.0,
        "{progress} progress frames in {ticking_s:.1} s of ticks"
    );
    assert_eq!(
        lines.len() as u64,
        v["rx_frames"].as_u64().expect("rx") + 2 * ticks + progress
    );
}

/// A `candump -l` capture of the closed loop that ran `rs` is read by `benthic replay`, its
/// setpoints within tolerance of the inferred ticks.
fn check_candump_capture(rs: &Value, log: &Path) {
    let safety = relaxed_safety();
    let v = replay_json_any(&[
        "replay",
        &log.display().to_string(),
        // The capture's stamps are wall time: the loop's time scale maps them onto its
        // clock.
        "--time-scale",
        RECORDED_K,
        "--auto-start",
        "--safety",
        &safety,
        "--check",
        "--tolerance-rad-s",
        "0.25",
        "--json",
    ]);
    let c = &v["check"];
    eprintln!(
        "candump -l capture: {} ticks, {} input frames; setpoints within 0.25 rad/s {} of {}, max diff {}",
        v["ticks"],
        v["rx_frames"],
        c["setpoints_within_tolerance"],
        c["setpoints_compared"],
        c["setpoint_max_diff_rad_s"]
    );
    assert_eq!(v["format"], "candump");
    let ticks = rs["ticks"].as_u64().expect("ticks");
    assert!(
        v["ticks"].as_u64().expect("ticks").abs_diff(ticks) <= 2,
        "{v}"
    );
    assert!(v["rx_frames"].as_u64().expect("rx") > 100 * 150, "{v}");
    // The capture's setpoints are stamped when they reached the bus, a step's compute (×2)
    // after their tick: the inferred ticks are late and can see an encoder frame more than the
    // original ticks did. Measured: 112 of 112 within 0.25 rad/s, max 0.134 rad/s.
    assert_eq!(c["setpoints_compared"], v["ticks"]);
    let within = c["setpoints_within_tolerance"].as_f64().expect("n");
    let compared = c["setpoints_compared"].as_f64().expect("n");
    assert!(within >= 0.95 * compared, "{c}");
    assert_eq!(v["final_mode"], "done", "{v}");
}

/// Setpoints of a candump log replayed by canplayer onto a second interface, with a second
/// `benthic run` listening there (10 Hz Case 1 at ×2, the first 30 s). "Match": after aligning
/// the first enabled setpoint of each run, the k-th enabled setpoints of the two runs differ by
/// at most `TOL_RAD_S` (max over both tracks and all k but the listener's last 5, when its
/// inputs have ended) and by at most `MEAN_TOL_RAD_S` on average. Not zero: the replay starts
/// at the original's tick phase only to within [`PHASE_TOL_MS`] (see [`input_phase`]), and
/// canplayer's and the guest's scheduling jitter can put a frame into another tick than
/// originally. Measured in the guest, phase matched (3 runs, off by 1.8-8.5 ms): max
/// 0.018-0.172 rad/s, mean 0.007-0.059 rad/s (setpoints ≈ 3.3 rad/s); the listener without
/// the correction 0.54-0.64. Unmatched, the phase alone gave means of 0.07-0.30 rad/s, and the
/// tolerance was 0.3 (max 0.8).
/// Bit-exact reproduction is `benthic replay`'s job (the recorded tick times are replayed).
const TOL_RAD_S: f64 = 0.5;
const MEAN_TOL_RAD_S: f64 = 0.15;

/// The 10 Hz Case 1 at ×2 (Clarabel's wall budget 25 ms) for its first 30 s: 300 ticks.
const TEN_HZ_30S: &[&str] = &[
    "--scenario",
    CASE1_10HZ,
    "--time-scale",
    "2",
    "--max-duration-s",
    "30",
];

/// The listener's wall period: 10 Hz at ×2.
const LISTEN_PERIOD: Duration = Duration::from_millis(50);

/// The supervisor's outputs in a candump log (setpoint, status, mission progress): everything
/// else is an input.
fn is_output(id: u16) -> bool {
    [0x020, 0x200, 0x201].contains(&id)
}

/// Where in the original run's tick period its first input frame arrived (wall time after the
/// tick's setpoint). The route clock starts at the first tick that has the sensors, so a
/// listener whose ticks see the replayed stream at another phase starts its route clock up to a
/// period (0.1 s of mission, 0.1 m at 1 m/s) earlier or later than the original did, and the
/// MPC answers that offset with setpoints up to ~0.3 rad/s apart for the whole run: measured
/// mean |Δ| 0.07-0.30 rad/s for arbitrary phases, against the 0.3 tolerance.
fn input_phase(orig: &Path) -> Duration {
    let text = std::fs::read_to_string(orig).expect("log");
    let lines = parse_log(&text).expect("candump log");
    let first_in = lines
        .iter()
        .find(|l| u16::try_from(l.frame.id).is_ok_and(|id| !is_output(id)))
        .expect("an input frame")
        .time;
    let tick = lines
        .iter()
        .rfind(|l| l.frame.id == 0x020 && l.time <= first_in)
        .expect("the supervisor ticked before its first input (it starts first)")
        .time;
    Duration::from_nanos(((first_in - tick).as_nanos() % LISTEN_PERIOD.as_nanos()) as u64)
}

/// `a - b` wrapped into (-period/2, period/2], in ms.
fn phase_error_ms(a: Duration, b: Duration) -> f64 {
    let p = LISTEN_PERIOD.as_secs_f64();
    let d = (a.as_secs_f64() - b.as_secs_f64()).rem_euclid(p);
    1e3 * if d > p / 2.0 { d - p } else { d }
}

/// canplayer playing `log` onto `iface` (the log's interface is bvcan9).
fn canplayer(log: &Path, iface: &str) {
    // canplayer's mapping is <interface to send on>=<interface in the log>.
    let st = Command::new("canplayer")
        .args(["-I", &log.display().to_string(), &format!("{iface}=bvcan9")])
        .stdout(Stdio::null())
        .status()
        .expect("canplayer (Debian can-utils) must be installed");
    assert!(st.success(), "canplayer failed");
}

/// From the start of canplayer to its first frame on `iface` (median of 3): what the replay
/// is started ahead of the instant it must begin at.
fn canplayer_start_up(iface: &str, dir: &Path, sniff: &Sniffer) -> Duration {
    let one = dir.join("one-frame.log");
    std::fs::write(&one, "(1.000000) bvcan9 7F0#00\n").expect("write");
    let mut lat: Vec<Duration> = (0..3)
        .map(|_| {
            let from = sniff.len();
            let t0 = SystemTime::now();
            canplayer(&one, iface);
            let i = sniff.wait_for("canplayer's frame", from, Duration::from_secs(2), |s| {
                s.frame.id == 0x7F0
            });
            wall(t0, sniff.frames()[i].at)
        })
        .collect();
    lat.sort();
    lat[1]
}

/// A `benthic run` listening on a fresh `iface` (10 Hz Case 1 at ×2 with `extra` options) while
/// canplayer plays `input_log` onto it, started so that the listener's ticks see the stream at
/// the original's `phase` (to within [`PHASE_TOL_MS`]; up to 4 tries): its enabled
/// setpoints, its summary and the phase error (ms).
fn listen_to(
    input_log: &Path,
    iface: &str,
    dir: &Path,
    extra: &[&str],
    phase: Duration,
    correction_ms: &mut f64,
) -> (Vec<Sp>, Value, f64) {
    let _v = Vcan::new(iface);
    let sniff = Sniffer::start(iface);
    let start_up = canplayer_start_up(iface, dir, &sniff);
    // canplayer's start-up with the whole log differs from the one-frame estimate (measured:
    // by ~20 ms, consistently): each try corrects by the phase error of the one before, and
    // the next listener starts from what this one learnt.
    let mut errors = Vec::new();
    for _ in 0..4 {
        let listen = dir.join(format!("listen-{iface}.log"));
        let _ = std::fs::remove_file(&listen);
        let safety = relaxed_safety();
        let mut l = args(&[
            "run",
            "--iface",
            iface,
            "--auto-start",
            "--safety",
            &safety,
            "--candump",
            &listen.display().to_string(),
            "--scenario",
            CASE1_10HZ,
            "--time-scale",
            "2",
            "--max-duration-s",
            "31",
        ]);
        l.extend(args(extra));
        let from = sniff.len();
        let listener = Proc::spawn_logging("run (listener)", &l, "error");
        // Its tick grid, from the Standby setpoints it sends before any input.
        let ticks = |sn: &Sniffer| -> Vec<SystemTime> {
            sn.frames()[from..]
                .iter()
                .filter(|s| s.frame.id == 0x020)
                .map(|s| s.at)
                .collect()
        };
        let t0 = std::time::Instant::now();
        while ticks(&sniff).len() < 6 {
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "the listener does not tick"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        let last = *ticks(&sniff).last().expect("ticks");
        let begin = last + 4 * LISTEN_PERIOD + phase;
        let lead =
            Duration::from_secs_f64((start_up.as_secs_f64() + *correction_ms / 1e3).max(0.0));
        if let Ok(wait) = begin.duration_since(SystemTime::now() + lead) {
            std::thread::sleep(wait);
        }
        let played_from = sniff.len();
        canplayer(input_log, iface);
        let ls = listener.json(Duration::from_secs(60));
        // The phase the listener's ticks actually saw the stream's first frame at.
        let seen = sniff.frames();
        let first = seen[played_from..]
            .iter()
            .find(|s| !is_output(s.frame.id))
            .expect("replayed frames")
            .at;
        let tick = seen[from..]
            .iter()
            .rfind(|s| s.frame.id == 0x020 && s.at <= first)
            .expect("a tick before the stream")
            .at;
        let err = phase_error_ms(wall(tick, first), phase);
        if err.abs() <= PHASE_TOL_MS {
            return (enabled_setpoints(&listen), ls, err);
        }
        *correction_ms += err;
        errors.push(err);
    }
    panic!(
        "{ENVIRONMENT}: canplayer's stream reached the listener {errors:?} ms off the original's tick phase in 4 tries (tolerance {PHASE_TOL_MS} ms; start-up {start_up:?}): this guest cannot start a replay to a few ms"
    );
}

/// Closed loops the canplayer test records at most to find an original clear of its ticks.
const ORIGINALS: usize = 5;
/// How far from a tick (wall ms) the inputs of an original, and of its replay, must arrive.
const CLEAR_OF_TICK_MS: f64 = 5.0;

/// Whether a phase (ms after a tick, any value) is at least [`CLEAR_OF_TICK_MS`] from a tick.
fn clear_of_tick(phase_ms: f64) -> bool {
    let p = LISTEN_PERIOD.as_secs_f64() * 1e3;
    let d = phase_ms.rem_euclid(p);
    (0.0..p).contains(&phase_ms) && d >= CLEAR_OF_TICK_MS && p - d >= CLEAR_OF_TICK_MS
}

/// How far (wall ms, of the 50 ms period) the replay may start off the original's tick phase:
/// 10 ms wall is 20 ms of mission, a 2 cm reference offset.
const PHASE_TOL_MS: f64 = 10.0;

/// How long (wall) a machine stall disturbs the setpoints after it: a stall holds a run's
/// inputs back against its ticks (or its ticks against the inputs) for a few ticks of the
/// estimator and the MPC; four of the listener's 50 ms ticks.
const DISTURBED: Duration = Duration::from_millis(200);

/// The comparison of two runs' k-th enabled setpoints over the ticks no machine stall disturbed
/// (in either run: a recorded stall of the watcher within [`DISTURBED`] before the setpoint).
#[derive(Debug)]
struct Comparison {
    /// Pairs of setpoints both runs sent (the listener's last 5 are left out: it runs on for
    /// a moment after the inputs end, and stops).
    paired: usize,
    /// Of them, compared (undisturbed).
    compared: usize,
    max: f64,
    mean: f64,
    identical: usize,
}

fn compare(a: &[Sp], b: &[Sp]) -> Comparison {
    let paired = a.len().min(b.len()).saturating_sub(5);
    let calm = |s: &Sp| stalled_between_wall(s.at - DISTURBED, s.at).is_zero();
    let diffs: Vec<f64> = a
        .iter()
        .zip(b)
        .take(paired)
        .filter(|(x, y)| calm(x) && calm(y))
        .map(|(x, y)| (x.lr.0 - y.lr.0).abs().max((x.lr.1 - y.lr.1).abs()))
        .collect();
    Comparison {
        paired,
        compared: diffs.len(),
        max: diffs.iter().copied().fold(0.0, f64::max),
        mean: diffs.iter().sum::<f64>() / diffs.len().max(1) as f64,
        identical: diffs.iter().filter(|d| **d == 0.0).count(),
    }
}

/// Panics as a machine stall (run again) when stalls left fewer than half the ticks to compare.
fn enough_undisturbed(c: &Comparison, what: &str) {
    if c.compared * 2 < c.paired {
        panic!(
            "{STALLED}: machine stalls disturbed {} of the {} ticks of the {what}; fewer than half are left to compare",
            c.paired - c.compared,
            c.paired
        );
    }
}

#[test]
fn canplayer_replay_onto_vcan_gives_the_original_setpoints() {
    timed(
        "canplayer_replay_onto_vcan_gives_the_original_setpoints",
        Duration::from_millis(40),
        || {
            let _a = Vcan::new("bvcan9");
            let d = dir();
            let orig = d.path().join("orig.log");
            // An original whose inputs reached it within CLEAR_OF_TICK_MS of its ticks is no
            // reference: which tick took each frame was the guest's jitter, and no replay can
            // repeat it (two CI runs at phase 44.3 and 47.0 ms of 50 failed with mean
            // 0.31-0.34 rad/s; all others passed with 0.01-0.12). Nor is a replay that lands
            // that near them. Another original is recorded, at most ORIGINALS times.
            let mut tries = Vec::new();
            // The replay's start-up correction, learnt across originals.
            let mut correction_ms = 0.0;
            let (rs, vs, a, b, ls, phase, phase_err, input_log) = loop {
                assert!(
                    tries.len() < ORIGINALS,
                    "{ENVIRONMENT}: in {ORIGINALS} closed loops the inputs (or their replay) reached the supervisor within {CLEAR_OF_TICK_MS} ms of its ticks: {tries:?} (phase, replay phase; ms of 50)"
                );
                // A second original replaces the first (`run --candump` refuses an existing file).
                let _ = std::fs::remove_file(&orig);
                let (rs, vs) = closed_loop(
                    "bvcan9",
                    TEN_HZ_30S,
                    &["--candump", &orig.display().to_string()],
                );
                let phase = input_phase(&orig);
                let phase_ms = phase.as_secs_f64() * 1e3;
                if !clear_of_tick(phase_ms) {
                    eprintln!(
                        "canplayer: the original's inputs came {phase_ms:.1} ms after its ticks (of 50): recording another"
                    );
                    tries.push((phase_ms, f64::NAN));
                    continue;
                }
                // The vehicle's side only: the inputs the supervisor received (not its
                // setpoints, status or mission progress).
                let text = std::fs::read_to_string(&orig).expect("log");
                let inputs: String = text
                    .lines()
                    .filter(|l| [" 020#", " 200#", " 201#"].iter().all(|id| !l.contains(id)))
                    .map(|l| format!("{l}\n"))
                    .collect();
                let input_log = d.path().join("inputs.log");
                std::fs::write(&input_log, inputs).expect("write");
                let (b, ls, phase_err) = listen_to(
                    &input_log,
                    "bvcan10",
                    d.path(),
                    &[],
                    phase,
                    &mut correction_ms,
                );
                if !clear_of_tick(phase_ms + phase_err) {
                    eprintln!(
                        "canplayer: the replay reached the listener {:.1} ms after its ticks (of 50): recording another original",
                        phase_ms + phase_err
                    );
                    tries.push((phase_ms, phase_ms + phase_err));
                    continue;
                }
                break (
                    rs,
                    vs,
                    enabled_setpoints(&orig),
                    b,
                    ls,
                    phase,
                    phase_err,
                    input_log,
                );
            };
            let orig_setpoints = all_setpoints(&orig);
            let first_enabled = orig_setpoints.iter().position(|e| *e);
            let gaps = first_enabled.map_or(0, |f| {
                orig_setpoints[f..].iter().rposition(|e| *e).map_or(0, |l| {
                    orig_setpoints[f..=f + l].iter().filter(|e| !**e).count()
                })
            });
            let orig_summary = format!(
                "original run: {} setpoints, first enabled at {first_enabled:?}, {gaps} disabled between its first and last enabled; modes {} stop {}; vehicle {}",
                orig_setpoints.len(),
                rs["mode_ticks"],
                rs["stop_reason"],
                vs["final_status_mode"]
            );
            let cmp = compare(&a, &b);
            let Comparison {
                paired: n,
                compared,
                max,
                mean,
                identical: exact,
            } = cmp;
            eprintln!(
                "canplayer replay: {} vs {} enabled ticks, {compared} of {n} pairs undisturbed by machine stalls: |Δsetpoint| max {max:.4} mean {mean:.4} rad/s, {exact} identical; listener {}; stream phase {:.1} ms, off by {phase_err:.1} ms",
                a.len(),
                b.len(),
                ls["final_mode"],
                phase.as_secs_f64() * 1e3
            );
            // Both tracked through (of ~290 ticks: a machine stall skips a tick, the next
            // one comes on time; 38 skipped were seen on a host losing 20 % of its time).
            assert!(
                n > 200,
                "both runs tracked: {} vs {}; {orig_summary}; listener {ls}",
                a.len(),
                b.len()
            );
            enough_undisturbed(&cmp, "canplayer replay");
            assert!(
                max <= TOL_RAD_S,
                "max |Δsetpoint| {max} rad/s > {TOL_RAD_S}; {orig_summary}; original {rs}; listener {ls}"
            );
            assert!(
                mean <= MEAN_TOL_RAD_S,
                "mean |Δsetpoint| {mean} rad/s > {MEAN_TOL_RAD_S}; {orig_summary}; original {rs}; listener {ls}"
            );
            // Negative control: a listener that drops the wheel-speed correction (a real
            // defect: the setpoints are the nominal speeds, a few % off) must fail the same
            // comparison, or the tolerances could not tell a broken stack from a working one.
            let (c, _, _) = listen_to(
                &input_log,
                "bvcan19",
                d.path(),
                &["--no-correction"],
                phase,
                &mut correction_ms,
            );
            let control = compare(&a, &c);
            let (nc, cmax, cmean) = (control.paired, control.max, control.mean);
            eprintln!(
                "canplayer negative control (--no-correction listener): {} of {nc} ticks compared, |Δsetpoint| max {cmax:.4} mean {cmean:.4} rad/s",
                control.compared
            );
            assert!(nc > 200, "the control listener tracked: {}", c.len());
            enough_undisturbed(&control, "negative control");
            // Measured, phase matched: mean 0.54-0.64 rad/s (max 0.93-1.04) against the working
            // listener's 0.007-0.059 (max 0.018-0.172): the mean tells them apart.
            assert!(
                cmean > MEAN_TOL_RAD_S,
                "a listener without the correction is within the mean tolerance ({cmean} <= {MEAN_TOL_RAD_S} rad/s): the check cannot see it"
            );
        },
    );
}

/// The replay's speed-up: at x20 (~3 000 frames a second, a system call each) a guest on a
/// noisy host fell up to 2.7 s behind (quiet: 6-22 ms late at most); x10 halves the rate.
const RATE: f64 = 10.0;

#[test]
fn replay_onto_plays_the_recorded_inputs_with_their_timing() {
    timed(
        "replay_onto_plays_the_recorded_inputs_with_their_timing",
        Duration::from_millis(50),
        || {
            let _v = Vcan::new("bvcan12");
            let d = dir();
            let mcap = d.path().join("sim.mcap");
            let st = Command::new(BIN)
                .args(["sim", "--json", "--record", &mcap.display().to_string()])
                .stdout(Stdio::null())
                .status()
                .expect("sim");
            assert!(st.success());
            let log = mcap_log::read(std::slice::from_ref(&mcap)).expect("read");
            let recorded: Vec<RawFrame> = log
                .events
                .iter()
                .filter_map(|e| match e {
                    benthic::replay::Event::Rx { frame, .. } => Some(*frame),
                    _ => None,
                })
                .collect();
            let sniffer = Sniffer::start("bvcan12");
            let v = replay_json(&[
                "replay",
                &mcap.display().to_string(),
                "--onto",
                "bvcan12",
                "--rate",
                &RATE.to_string(),
            ]);
            std::thread::sleep(Duration::from_millis(200));
            let seen = sniffer.frames();
            let span = wall(seen[0].at, seen[seen.len() - 1].at).as_secs_f64();
            let planned = log.duration().as_secs_f64() / RATE;
            eprintln!(
                "replay --onto x{RATE}: {} frames in {span:.3} s (planned {planned:.3} s), late max {} ms",
                seen.len(),
                v["late_max_ms"]
            );
            assert_eq!(v["frames"].as_u64(), Some(recorded.len() as u64));
            assert_eq!(v["send_errors"], 0);
            assert_eq!(
                seen.iter().map(|s| s.frame).collect::<Vec<_>>(),
                recorded,
                "the recorded inputs, in order, bit for bit"
            );
            let last_rx = log
                .events
                .iter()
                .rev()
                .find_map(|e| match e {
                    benthic::replay::Event::Rx { at, .. } => Some(at.as_secs_f64()),
                    _ => None,
                })
                .expect("rx");
            let expect_span = last_rx / RATE;
            assert!(
                (span - expect_span).abs() < 0.1 * expect_span + 0.05,
                "{span} vs {expect_span}"
            );
        },
    );
}
