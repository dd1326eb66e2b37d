//! The soak (issue 9): the 1-hour lawnmower survey (tests/data/lawnmower-1h.toml, T = 1 s) at
//! up to ×5 over vcan, recorded to MCAP, with periodic faults: encoder silence bursts and USBL
//! 10 m jumps from the vehicle (`--fault`), unknown-id flood bursts and interface bounces from
//! the test. Asserts flat memory of `benthic run`, the deadline-miss rate and a complete MCAP.
//! It runs as much of the hour as [`WALL_BUDGET_S`] covers at the time scale the guest sustains.
//! `benthic run` and the vehicle run at real-time priority as on the vehicle (harness.rs).

use crate::harness::*;
use crate::inject::*;
use crate::stall::{ENVIRONMENT, Window, timed};
use std::time::{Duration, Instant};

// ×5 at most. At ×16 (a 62.5 ms wall period) host episodes that slowed the guest for tens of
// seconds let ticks slip by whole periods, the drive's watchdog stopped the vehicle again and
// again, and 3 of 5 soaks in an hour ended in Fault; ×10 held on quiet hosts, but its warm-up
// took 65-85 % of the guest's CPU (start-up page faults and the recording's first pages, each
// a host page fault under User-Mode Linux), so the CPU budget below sent it to ×5 or ×7 on
// most machines after 15 s lost. At ×5 (200 ms wall period) the two processes took 13 % of
// the wall time over the run (4 % run, 9 % vehicle-sim), 0 missed ticks, 0 overruns.
const K_MAX: f64 = 5.0;
/// The route's cycles (3 589.8 m at 1 m/s, T = 1 s).
const ROUTE_TICKS: u64 = 3589;
/// Wall time the mission may take (warm-up and injections included): the first 240·k s of the
/// hour at the time scale ×k the guest sustains in the CPU budget below (1 200 s of mission at
/// ×5; `.ci/run` as a whole must stay under 30 minutes). BENTHIC_SOAK_WALL_S sets another
/// budget: 720 s runs the whole hour at ×5.
const WALL_BUDGET_S: f64 = 240.0;
/// At least this much of the mission (in up to 1.5 x the wall budget: 350 s at x2), or the soak
/// says the machine is too slow for it (an environment error, not a pass): two cycles of the
/// vehicle's periodic faults.
const MIN_MISSION_S: f64 = 700.0;
/// Share of the guest's one CPU the two processes may take (measured from 5 to 15 s wall) for
/// the soak to go on at a time scale: above it, a guest too slow for that scale (clock reads
/// and page faults are system calls costing ~0.1 ms on some hosts, against ~0.02 ms on others)
/// would miss deadlines that no vehicle computer would, so the soak starts again at a scale
/// that brings the share to [`RETRY_SHARE`] by proportion (at least ×2). Measured at ×10:
/// 19-48 % on quiet machines, 65-86 % on others (see K_MAX).
const CPU_BUDGET: f64 = 0.6;
/// The share a retry aims at, by proportion from the one measured.
const RETRY_SHARE: f64 = 0.35;

#[test]
fn soak_lawnmower_hour_with_periodic_faults_memory_flat_deadlines_met_mcap_complete() {
    // Decided first: a missing reader fails now, not after the hour of mission.
    let py = crate::python_env::python("soak MCAP python-reader check");
    // A stall of 300 ms wall (3 s of mission) is well within what its 10 s timeouts take on
    // top of an interface bounce.
    timed("soak", Duration::from_millis(300), || soak(py.as_deref()));
}

fn soak(py: Option<&str>) {
    let budget = std::env::var("BENTHIC_SOAK_WALL_S")
        .ok()
        .map(|v| {
            v.parse::<f64>()
                .ok()
                .filter(|b| b.is_finite() && *b > 0.0)
                .unwrap_or_else(|| panic!("BENTHIC_SOAK_WALL_S={v}: seconds > 0"))
        })
        .unwrap_or(WALL_BUDGET_S);
    let mut k = K_MAX;
    loop {
        // A slow guest gets up to half as much wall time again to cover the least mission.
        let mission_s = (budget * k)
            .max(MIN_MISSION_S)
            .min(ROUTE_TICKS as f64 + 11.0);
        assert!(
            mission_s / k <= budget * 1.5,
            "{ENVIRONMENT}: at x{k} (the fastest this guest sustains in the CPU budget) the \
             {MIN_MISSION_S} s of mission the soak needs take {:.0} s of wall time, more than \
             1.5 x the {budget} s wall budget",
            MIN_MISSION_S / k
        );
        match soak_at(py, k, mission_s) {
            Ok(()) => return,
            Err(share) => {
                // Aimed well below the budget: the guest's cost per frame grows with its load
                // (each system call waits longer for the host), so the share does not fall in
                // proportion with k. A CI run measured 72 % at x5, went to x3 by proportion,
                // and there the supervisor took 82 % of the CPU alone and lost its mission,
                // twice.
                let next = (k * RETRY_SHARE / share).floor().clamp(2.0, k - 1.0);
                eprintln!(
                    "soak: the two processes took {:.0} % of the guest's CPU at x{k} (budget {:.0} %): starting again at x{next}",
                    100.0 * share,
                    100.0 * CPU_BUDGET
                );
                k = next;
            }
        }
    }
}

/// The soak at time scale `k` over the first `mission_s` of the route (all of it when that
/// covers its cycles); `Err(share)` when the processes took more than [`CPU_BUDGET`] of the CPU
/// in the warm-up (never at ×2).
fn soak_at(py: Option<&str>, k: f64, mission_s: f64) -> Result<(), f64> {
    let whole_route = mission_s > ROUTE_TICKS as f64;
    // The whole route ends itself (route complete, 4000 s is a backstop); a part of it ends at
    // its duration, the vehicle a little later so that `run` ends first.
    let (run_max, vehicle_max) = if whole_route {
        (4000.0, 4000.0)
    } else {
        (mission_s, mission_s + 3.0 * k)
    };
    let ticks_expected = (mission_s as u64).min(ROUTE_TICKS);
    let vcan = Vcan::new("bvcan18");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/lawnmower-1h.toml");
    // No surface node: no link watchdog. Sensor and drive-ack timeouts 10 s of mission time
    // (2 s wall at x5): an interface bounce (50 ms down, then `ip` and a re-open back-off
    // of at most 100 ms at x5, ~100-250 ms wall in all) and the guest's ordinary stalls stay
    // below them; the 0.5 s encoder silences the vehicle injects must be ridden through.
    let safety = safety_file(
        "soak",
        "start = \"auto\"\nlink_timeout_s = 0.0\nencoder_timeout_s = 10.0\nins_timeout_s = 10.0\ndrive_ack_timeout_s = 10.0\n",
    );
    let machine = Window::start();
    // BENTHIC_SOAK_KEEP_DIR (a directory the guest mounts read-write, BENTHIC_VCAN_RW) keeps the
    // recording and both summaries of every attempt: a failed soak can be replayed and read.
    // The run records to the guest's tmpfs all the same (a hostfs write in the tick would be
    // part of what is measured); the copy is made after the run.
    let keep = std::env::var_os("BENTHIC_SOAK_KEEP_DIR").map(std::path::PathBuf::from);
    let mcap = std::env::temp_dir().join(format!("benthic-soak-{}.mcap", run_id()));
    let k_arg = k.to_string();
    let mut v = args(&[
        "vehicle-sim",
        "--iface",
        "bvcan18",
        "--scenario",
        scenario,
        "--time-scale",
        &k_arg,
        "--exit-on-done",
        "--max-duration-s",
        &vehicle_max.to_string(),
    ]);
    // Every 300 s of mission: 0.5 s of encoder silence; at +100 s, one USBL fix jumps 10 m.
    for i in 1..12u32 {
        let t = 300 * i;
        v.extend(args(&["--fault", &format!("encoder-silence@{t}+0.5")]));
        v.extend(args(&["--fault", &format!("usbl-jump@{}+6=10", t + 100)]));
    }
    let vehicle = Proc::spawn_logging("vehicle-sim", &v, "error");
    std::thread::sleep(Duration::from_millis(200));
    let run = Proc::spawn_logging(
        "run",
        &args(&[
            "run",
            "--iface",
            "bvcan18",
            "--scenario",
            scenario,
            "--time-scale",
            &k_arg,
            "--auto-start",
            "--exit-on-done",
            "--max-duration-s",
            &run_max.to_string(),
            "--safety",
            &safety,
            "--record",
            &mcap.display().to_string(),
        ]),
        "error",
    );
    let pid = run.pid();
    let t0 = Instant::now();
    let wall_limit = Duration::from_secs_f64(ticks_expected as f64 / k + 60.0);
    let (mut cpu_at_5s, mut budget_checked): (Option<f64>, bool) = (None, false);
    // Warm-up: 10 s wall (100 s of mission), then RSS samples every 5 s. The loop ends when
    // `run` has exited (a zombie until `json` reaps it) or at the wall limit.
    let mut samples: Vec<(f64, u64)> = Vec::new();
    let (mut cpu_run, mut cpu_vehicle) = (0.0f64, 0.0f64);
    let (mut floods, mut bounces) = (0u32, 0u32);
    let mut last_fault = Instant::now();
    let running = |pid: u32| {
        std::fs::read_to_string(format!("/proc/{pid}/status"))
            .is_ok_and(|s| !s.contains("State:\tZ"))
    };
    while running(pid) && t0.elapsed() < wall_limit {
        let el = t0.elapsed().as_secs_f64();
        if el >= 10.0 && samples.last().is_none_or(|s| el - s.0 >= 5.0) {
            samples.push((el, rss_kib(pid)));
        }
        // The CPU both processes take of the one guest CPU: what is left for the host's own
        // slowness before ticks start to slip.
        if let Some(c) = cpu_s(pid) {
            cpu_run = c;
        }
        if let Some(c) = cpu_s(vehicle.pid()) {
            cpu_vehicle = c;
        }
        if el >= 5.0 && cpu_at_5s.is_none() {
            cpu_at_5s = Some(cpu_run + cpu_vehicle);
        }
        if let Some(c5) = cpu_at_5s.filter(|_| el >= 15.0 && !budget_checked && k > 2.0) {
            budget_checked = true;
            let share = (cpu_run + cpu_vehicle - c5) / (el - 5.0);
            if share > CPU_BUDGET {
                run.signal("-KILL");
                vehicle.signal("-KILL");
                let _ = std::fs::remove_file(&mcap);
                return Err(share);
            }
        }
        // Every 15 s wall (75 s of mission at x5): alternately a 1 s flood at 10k frames/s and a
        // 50 ms interface bounce.
        if el >= 20.0 && last_fault.elapsed() >= Duration::from_secs(15) {
            last_fault = Instant::now();
            if (floods + bounces) % 2 == 0 {
                let f = Flood::start("bvcan18", 0x6F0, 10_000);
                std::thread::sleep(Duration::from_secs(1));
                f.finish();
                floods += 1;
            } else {
                vcan.set_up(false);
                std::thread::sleep(Duration::from_millis(50));
                vcan.set_up(true);
                bounces += 1;
            }
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let wall_s = t0.elapsed().as_secs_f64();
    let r = run.json(Duration::from_secs(30));
    let vj = vehicle.json(Duration::from_secs(30));
    if let Some(dir) = &keep
        && let Some(name) = mcap.file_name()
    {
        let kept = dir.join(name);
        let _ = std::fs::copy(&mcap, &kept);
        let _ = std::fs::write(kept.with_extension("run.json"), r.to_string());
        let _ = std::fs::write(kept.with_extension("vehicle.json"), vj.to_string());
    }
    let ticks = r["ticks"].as_u64().expect("ticks");
    let d = &r["deadline"];
    let (over, missed) = (
        d["overruns"].as_u64().expect("n"),
        d["missed_ticks"].as_u64().expect("n"),
    );
    let (first, last) = (samples.first().copied(), samples.last().copied());
    let (rss0, rss1) = (first.map_or(0, |s| s.1), last.map_or(0, |s| s.1));
    let rss_max = samples.iter().map(|s| s.1).max().unwrap_or(0);
    eprintln!(
        "soak: {ticks} ticks ({:.0} s of mission) in {wall_s:.0} s wall at x{k}; final {} ({}); overruns {over}, missed {missed}; progress governor {}; VmRSS after warm-up {rss0} KiB -> end {rss1} KiB (max {rss_max}, {} samples); {floods} flood bursts, {bounces} interface bounces, link downs {}, USBL outliers rejected {} (vehicle jumped {}), encoder frames withheld {}; cycles compared {}, true deviation max {:.3} m rms {:.3} m; tick->setpoint p99 {:.0} us; record {}",
        r["clock_s"].as_f64().unwrap_or(f64::NAN),
        r["final_mode"],
        r["stop_reason"],
        r["progress"],
        samples.len(),
        r["link"]["downs"],
        r["inputs"]["rejected_outlier"],
        vj["vehicle"]["fault_usbl_jumped"],
        vj["vehicle"]["fault_frames_suppressed"],
        vj["cycles_compared"],
        vj["tracking"]["max_m"].as_f64().unwrap_or(f64::NAN),
        vj["tracking"]["rms_m"].as_f64().unwrap_or(f64::NAN),
        r["latency"]["tick_to_setpoint"]["p99_us"]
            .as_f64()
            .unwrap_or(f64::NAN),
        r["record"]
    );
    let resumed: Vec<f64> = vj["resumptions"]
        .as_array()
        .map(|a| a.iter().filter_map(|r| r["max_m"].as_f64()).collect())
        .unwrap_or_default();
    eprintln!(
        "soak resumptions after the drive's watchdog stopped the vehicle: {}, true deviation over the 30 cycles after each: max {:.3} m (all: {:?})",
        resumed.len(),
        resumed.iter().copied().fold(0.0, f64::max),
        resumed
            .iter()
            .map(|m| (m * 1000.0).round() / 1000.0)
            .collect::<Vec<_>>()
    );
    eprintln!(
        "soak CPU: run {cpu_run:.1} s ({:.0} % of the wall time), vehicle-sim {cpu_vehicle:.1} s ({:.0} %)",
        100.0 * cpu_run / wall_s,
        100.0 * cpu_vehicle / wall_s
    );
    if whole_route {
        assert_eq!(r["final_mode"], "done", "{r}");
        assert_eq!(r["stop_reason"], "route_complete");
    } else {
        // Still driving the route when its time was up: no fault, no stop on the way.
        assert_eq!(r["ended_by"], "max_duration", "{r}");
        assert_eq!(r["final_mode"], "tracking", "{r}");
    }
    assert!(
        ticks >= ticks_expected * 99 / 100,
        "{ticks} ticks of the {ticks_expected} of {mission_s:.0} s of mission"
    );
    // Status frames lost while the interface was down leave a few cycles uncompared.
    assert!(
        vj["cycles_compared"].as_u64() >= Some(ticks_expected * 95 / 100),
        "cycles compared: {}",
        vj["cycles_compared"]
    );
    assert!(
        floods >= 4 && bounces >= 4,
        "faults injected: {floods} floods, {bounces} bounces"
    );
    // A 50 ms bounce between two reads can pass without an ENETDOWN on the bound socket.
    assert!(r["link"]["downs"].as_u64() >= Some(u64::from(bounces / 2)));
    assert!(samples.len() >= 20, "{} RSS samples", samples.len());
    assert!(
        rss1 <= rss0 + 2048,
        "RSS {rss0} -> {rss1} KiB (bound +2 MiB after warm-up)"
    );
    // The guest's one emulated CPU runs both processes, the recorder and the injections at
    // x5 (a 200 ms wall period, 160 ms deadline): a few ticks may leave late, hardly any is
    // skipped. Ticks the machine's own stalls skipped or delayed (the stall watcher's record)
    // are not benthic's; the rest are bounded.
    let period_wall = Duration::from_secs_f64(1.0 / k);
    let (ex_missed, ex_late) = machine.explained(period_wall, period_wall.mul_f64(0.8));
    let (own_missed, own_over) = (
        missed.saturating_sub(ex_missed),
        over.saturating_sub(ex_late),
    );
    eprintln!(
        "soak deadlines: missed {missed} ({ex_missed} explained by machine stalls), overruns {over} ({ex_late} explained); machine: {}; worst tick: {}",
        machine.summary(),
        r["worst_tick"]
    );
    assert!(
        own_missed * 200 <= ticks,
        "missed ticks {own_missed} of {ticks} not explained by machine stalls (bound 0.5 %); run summary: {r}"
    );
    assert!(
        own_over * 20 <= ticks,
        "overruns {own_over} of {ticks} not explained by machine stalls (bound 5 %); run summary: {r}"
    );
    // The MCAP: finished (summary), readable to the end, one tick message per tick.
    if let Some(py) = py {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/mcap_check.py");
        let out = std::process::Command::new(py)
            .args([script, &mcap.display().to_string()])
            .output()
            .unwrap_or_else(|e| panic!("cannot run BENTHIC_PYTHON={py}: {e}"));
        assert!(
            out.status.success(),
            "mcap_check.py: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let m: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
        let n = m["channels"]["/supervisor/tick"]["count"].as_u64();
        eprintln!(
            "soak MCAP: has_summary {}, /supervisor/tick {n:?} messages, /can/rx {}, log time {:.1} s",
            m["has_summary"],
            m["channels"]["/can/rx"]["count"],
            (m["last_ns"].as_f64().unwrap_or(0.0) - m["first_ns"].as_f64().unwrap_or(0.0)) / 1e9
        );
        assert_eq!(m["has_summary"], true);
        assert_eq!(n, Some(ticks), "one tick message per tick");
    }
    let _ = std::fs::remove_file(&mcap);
    Ok(())
}

/// The guest's PIDs repeat from boot to boot: a kept recording is named by the wall time.
fn run_id() -> String {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    format!("{}-{}", t.as_secs(), std::process::id())
}
