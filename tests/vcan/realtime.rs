//! benthic at real-time priority on one CPU, as systemd/benthic.service starts it: no work of
//! the process may sit on a thread of ordinary priority that the real-time thread waits for.
//!
//! Why here: only the guest (root, one CPU) reproduces it. A recording once compressed its
//! chunks on zstd worker threads (the mcap crate's default); started at SCHED_FIFO with reset
//! on fork, the recording thread waited at each chunk's end for workers that it kept from
//! running, so they ran only in the kernel's real-time throttling slack (50 ms a second): a
//! `sim --record` of 2 s took more than 90 s, and the soak's supervisor lost whole seconds of
//! ticks at once (docs/testing.md).

use crate::harness::*;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A hung recording takes minutes; a healthy one ~2 s in the guest (0.2 s natively). Generous:
/// this catches a livelock, it does not time the recorder (benches/ do).
const HANG: Duration = Duration::from_secs(60);

#[test]
fn a_recording_at_realtime_priority_on_one_cpu_does_not_wait_on_starved_threads() {
    let mcap = std::env::temp_dir().join(format!("benthic-rt-{}.mcap", std::process::id()));
    let _ = std::fs::remove_file(&mcap);
    let mut cmd = Command::new(BIN);
    cmd.args(["sim", "--scenario", "case1", "--json", "--record"])
        .arg(&mcap)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    realtime_on_one_cpu(&mut cmd, 50);
    let t0 = Instant::now();
    let mut child = cmd.spawn().expect("benthic sim");
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if t0.elapsed() > HANG {
            let _ = child.kill();
            let out = child.wait_with_output().expect("output");
            let _ = std::fs::remove_file(&mcap);
            panic!(
                "sim --record at SCHED_FIFO on one CPU did not finish in {HANG:?} (~2 s when \
                 nothing waits on a starved thread); {} bytes recorded; stderr:\n{}",
                std::fs::metadata(&mcap).map_or(0, |m| m.len()),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let wall = t0.elapsed();
    let out = child.wait_with_output().expect("output");
    assert!(
        status.success(),
        "sim --record failed ({status}): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON summary");
    let rec = &v["record"];
    eprintln!("sim --record at SCHED_FIFO 50 on one CPU: {wall:?}; record {rec}");
    assert_eq!(rec["errors"], 0, "{rec}");
    assert_eq!(rec["ticks"], v["ticks"], "every tick recorded: {rec}");
    let on_disk = std::fs::metadata(&mcap).map_or(0, |m| m.len());
    assert_eq!(rec["bytes"].as_u64(), Some(on_disk), "{rec}");
    assert!(on_disk > 100_000, "{on_disk} bytes");
    let _ = std::fs::remove_file(&mcap);
}
