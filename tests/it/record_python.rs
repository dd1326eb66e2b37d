//! benthic's MCAP files in the PyPI `mcap` reader (`tests/mcap_check.py`), and a writer killed
//! with SIGKILL: read back by `benthic replay` up to the last complete chunk, at most about 1 s
//! of log missing, and readable by the Python reader after `benthic replay --recover`.
//!
//! Needs `BENTHIC_PYTHON` = a python with `mcap` (scripts/test-all.sh makes one). Without it the
//! Python checks FAIL, unless `BENTHIC_SKIP_PYTHON=1` asks to skip them (`tests/common/python.rs`,
//! the rule every test binary shares); the Rust-side checks run either way.

use super::record::{benthic, record_case1, run_ok};
use benthic::record::channels;
use benthic::replay::mcap_log;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

fn python() -> Option<String> {
    crate::python_env::python("MCAP python-reader check")
}

/// The Python reader's view of a file.
fn py_read(py: &str, file: &Path) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/mcap_check.py");
    let out = Command::new(py)
        .arg(script)
        .arg(file)
        .output()
        .unwrap_or_else(|e| panic!("cannot run BENTHIC_PYTHON={py}: {e}"));
    assert!(
        out.status.success(),
        "python mcap reader failed on {}: {}",
        file.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON from mcap_check.py")
}

/// Messages per topic as benthic's own reader counts them.
fn rust_counts(file: &Path) -> BTreeMap<String, u64> {
    let buf = std::fs::read(file).expect("read");
    let s = mcap_log::scan(&buf, file).expect("scan");
    let mut c = BTreeMap::new();
    for m in &s.messages {
        *c.entry(s.channels[&m.channel_id].topic.clone())
            .or_default() += 1;
    }
    c
}

fn assert_python_sees(py: &str, file: &Path) -> Value {
    let v = py_read(py, file);
    let chans = v["channels"].as_object().expect("channels");
    let counts = rust_counts(file);
    for spec in channels::ALL {
        let c = &chans
            .get(spec.topic)
            .unwrap_or_else(|| panic!("python sees no {}: {v}", spec.topic));
        assert_eq!(c["schema"], spec.schema, "{}", spec.topic);
        assert_eq!(c["schema_encoding"], "jsonschema");
        assert_eq!(c["message_encoding"], "json");
        assert_eq!(
            c["count"].as_u64(),
            counts.get(spec.topic).copied(),
            "{}",
            spec.topic
        );
    }
    assert_eq!(chans.len(), channels::ALL.len());
    assert_eq!(v["metadata"][0]["name"], "benthic.recipe");
    assert_eq!(v["has_summary"], true);
    v
}

#[test]
fn python_mcap_reader_sees_the_channels_schemas_and_counts() {
    let dir = tempfile::tempdir().expect("dir");
    let (p, sim) = record_case1(dir.path(), "a.mcap", 42, &[]);
    let Some(py) = python() else { return };
    let v = assert_python_sees(&py, &p);
    let ticks = sim["ticks"].as_u64().expect("ticks");
    assert_eq!(
        v["channels"]["/supervisor/tick"]["count"].as_u64(),
        Some(ticks)
    );
    assert_eq!(v["channels"]["/can/tx"]["count"].as_u64(), Some(2 * ticks));
    assert_eq!(v["first_ns"], 0);
    assert_eq!(v["last_ns"].as_u64(), Some((ticks - 1) * 1_000_000_000));
}

/// (message_start_time, message_end_time) of every complete chunk record, in file order.
fn chunk_spans(buf: &[u8]) -> Vec<(u64, u64)> {
    let reader =
        mcap::read::LinearReader::new_with_options(buf, mcap::read::Options::IgnoreEndMagic.into())
            .expect("mcap magic");
    reader
        .map_while(Result::ok)
        .filter_map(|r| match r {
            mcap::records::Record::Chunk { header, .. } => {
                Some((header.message_start_time, header.message_end_time))
            }
            _ => None,
        })
        .collect()
}

fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// `sim --record` paced at 10× real time (1 s of log per 100 ms), killed with SIGKILL after
/// ~3 s of wall time (~30 s of log). The log time the run had reached is (kill − start) × 10,
/// with `start` from the file's metadata; the chunks are closed every 1 s of log time, so at
/// most ~1 s (plus the kill's own latency) may be missing.
#[test]
fn sigkill_loses_at_most_about_a_second_and_the_file_recovers() {
    const K: f64 = 10.0;
    let dir = tempfile::tempdir().expect("dir");
    let p = dir.path().join("k.mcap");
    let mut child = benthic()
        .args(["sim", "--time-scale", "10", "--record"])
        .arg(&p)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    std::thread::sleep(Duration::from_millis(3000));
    let killed_ns = unix_ns();
    child.kill().expect("SIGKILL");
    let status = child.wait().expect("wait");
    assert!(!status.success(), "killed, not finished");

    let buf = std::fs::read(&p).expect("read");
    let s = mcap_log::scan(&buf, &p).expect("a killed file still scans");
    let loss = s.loss.clone().expect("no footer: reported as unfinished");
    assert!(loss.unfinished);
    let meta = &s.metadata[0].metadata;
    let started_ns: u64 = meta["started_unix_ns"].parse().expect("start");
    let reached_s = (killed_ns - started_ns) as f64 * 1e-9 * K;
    let missing_s = reached_s - loss.last_message_s;
    eprintln!(
        "SIGKILL: run reached {reached_s:.3} s of log, last message read {:.3} s, missing {missing_s:.3} s, {} bytes of an open chunk",
        loss.last_message_s, loss.truncated_bytes
    );
    assert!(loss.last_message_s > 10.0, "{loss:?}");
    // The bound that holds whatever the host's scheduling: the file has every message up to
    // the end of its last complete chunk, and a chunk never holds more than 1 s of log, so an
    // open chunk (the loss) is at most 1 s of log plus one message interval.
    let chunks = chunk_spans(&buf);
    assert!(chunks.len() >= 10, "{} chunks", chunks.len());
    assert!(
        chunks[0].0 <= 20_000_000,
        "the first chunk starts at {} ns",
        chunks[0].0
    );
    for (i, w) in chunks.windows(2).enumerate() {
        let ((s0, e0), (s1, e1)) = (w[0], w[1]);
        assert!(e0 - s0 <= 1_000_000_000, "chunk {i}: {s0}..{e0} ns");
        assert!(e1 - s1 <= 1_000_000_000, "chunk {}: {s1}..{e1} ns", i + 1);
        // 10 ms steps of the in-process loop: the next chunk starts within one of them.
        assert!(s1 >= e0 && s1 - e0 <= 10_000_000, "gap {e0}..{s1} ns");
    }
    let last_end = chunks.last().expect("chunks").1;
    assert!(
        (last_end as f64 * 1e-9 - loss.last_message_s).abs() < 1e-6,
        "the last message read ({:.3} s) ends the last complete chunk ({last_end} ns)",
        loss.last_message_s
    );
    // The estimate from the wall clock adds the writer's lag behind the wall clock at the kill
    // (×10 here: 50 ms of lag is 0.5 s of log), so it is bounded loosely, as a sanity check of
    // the chunk bound above; measured 0.88-1.0 s (docs/recording.md).
    assert!(missing_s < 1.5, "at most ~1 s lost: {missing_s:.3} s");
    assert!(missing_s > -0.5, "clock sanity: {missing_s:.3}");

    // benthic replay reads it to the last complete chunk, says so, and the check passes there.
    let out = benthic()
        .arg("replay")
        .arg(&p)
        .args(["--check", "--json"])
        .output()
        .expect("replay");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("was not finished"), "{err}");
    let v: Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["check"]["passed"], true, "{v}");
    assert_eq!(v["losses"].as_array().map(Vec::len), Some(1));
    let ticks = v["ticks"].as_f64().expect("ticks");
    assert!(
        (ticks - loss.last_message_s.floor() - 1.0).abs() <= 1.0,
        "{ticks}"
    );

    // --recover writes a finished copy; benthic and the Python reader both read it.
    let fixed = dir.path().join("k-recovered.mcap");
    let r = run_ok(
        benthic()
            .arg("replay")
            .arg(&p)
            .arg("--recover")
            .arg(&fixed)
            .arg("--json"),
    );
    assert_eq!(r["messages"].as_u64(), Some(s.messages.len() as u64));
    let fixed_buf = std::fs::read(&fixed).expect("read");
    let f = mcap_log::scan(&fixed_buf, &fixed).expect("scan");
    assert!(f.loss.is_none(), "recovered file is finished");
    assert_eq!(f.messages.len(), s.messages.len());
    let again = run_ok(
        benthic()
            .arg("replay")
            .arg(&fixed)
            .args(["--check", "--json"]),
    );
    assert_eq!(again["check"]["passed"], true);
    assert_eq!(again["ticks"], v["ticks"]);
    let Some(py) = python() else { return };
    let pv = assert_python_sees(&py, &fixed);
    let last = pv["last_ns"].as_f64().expect("last") * 1e-9;
    assert!((last - loss.last_message_s).abs() < 1e-6);
}
