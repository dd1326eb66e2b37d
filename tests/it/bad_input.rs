//! Bad input never crashes, hangs or floods memory: every file of tests/data/bad (and a few
//! generated ones too large or too odd to keep) is given to the binary, which must refuse it with
//! exit status 2, a message naming the file and the field or line, within a time bound and a
//! peak-memory bound (the bounds catch a hang or a runaway allocation, not a slow machine).

use super::record::benthic;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const BAD: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/bad");
/// Far above what any of these takes (well under a second each); only a hang reaches it.
const HANG: Duration = Duration::from_secs(60);
/// Peak RSS a refusal may reach (the crashes these reproduce needed gigabytes).
const MAX_RSS_KB: i64 = 200 * 1024;

struct Outcome {
    code: Option<i32>,
    signal: Option<i32>,
    stderr: String,
    wall: Duration,
    max_rss_kb: i64,
}

/// Runs `cmd` to its end (killed at [`HANG`]) and measures its peak RSS with wait4.
fn run(mut cmd: Command) -> Outcome {
    let err_path = tempfile::NamedTempFile::new().expect("stderr file");
    let err_file = err_path.reopen().expect("reopen");
    cmd.stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::from(err_file));
    let start = Instant::now();
    let child = cmd.spawn().expect("benthic starts");
    let pid = child.id() as libc::pid_t;
    let mut status = 0;
    // SAFETY: plain libc calls on our own child's pid with valid out-pointers.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    loop {
        let r = unsafe { libc::wait4(pid, &mut status, libc::WNOHANG, &mut usage) };
        if r == pid {
            break;
        }
        assert!(r == 0, "wait4 failed: {}", std::io::Error::last_os_error());
        if start.elapsed() > HANG {
            unsafe {
                libc::kill(pid, libc::SIGKILL);
                libc::wait4(pid, &mut status, 0, &mut usage);
            }
            panic!("{cmd:?} still running after {HANG:?}: a hang");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let wall = start.elapsed();
    std::mem::forget(child);
    let stderr = std::fs::read_to_string(err_path.path()).unwrap_or_default();
    Outcome {
        code: libc::WIFEXITED(status).then(|| libc::WEXITSTATUS(status)),
        signal: libc::WIFSIGNALED(status).then(|| libc::WTERMSIG(status)),
        stderr,
        wall,
        max_rss_kb: usage.ru_maxrss,
    }
}

/// Asserts a clean refusal (exit 2, no signal, no panic) whose message has every `needles`.
fn refused(name: &str, cmd: Command, needles: &[&str]) -> Outcome {
    let shown = format!("{cmd:?}");
    let o = run(cmd);
    eprintln!(
        "{name}: exit {:?}, {:.3} s, peak RSS {} MB: {}",
        o.code,
        o.wall.as_secs_f64(),
        o.max_rss_kb / 1024,
        o.stderr.lines().last().unwrap_or("")
    );
    assert_eq!(o.signal, None, "{name}: {shown} was killed: {}", o.stderr);
    assert_eq!(o.code, Some(2), "{name}: {shown}: {}", o.stderr);
    assert!(!o.stderr.contains("panicked"), "{name}: {}", o.stderr);
    for n in needles {
        assert!(o.stderr.contains(n), "{name}: {n:?} not in: {}", o.stderr);
    }
    assert!(
        o.max_rss_kb < MAX_RSS_KB,
        "{name}: peak RSS {} kB (limit {MAX_RSS_KB})",
        o.max_rss_kb
    );
    o
}

fn bad(name: &str) -> PathBuf {
    Path::new(BAD).join(name)
}

fn cmd(args: &[&str]) -> Command {
    let mut c = benthic();
    c.args(args);
    c
}

fn p(path: &Path) -> &str {
    path.to_str().expect("UTF-8 path")
}

#[test]
fn deeply_nested_mcap_chunks_are_refused_without_recursion() {
    let f = bad("nested-chunks.mcap");
    refused(
        "nested chunks",
        cmd(&["replay", p(&f), "--check"]),
        &["nested-chunks.mcap", "a chunk inside a chunk"],
    );
}

#[test]
fn a_period_override_that_makes_billions_of_cycles_is_refused() {
    let f = bad("long-run-config.toml");
    refused(
        "period over a long scenario (check-config)",
        cmd(&["check-config", p(&f)]),
        &["40000000 s", "4000000000 cycles", "allowed 1..=4000000"],
    );
    let s = bad("long-run.toml");
    refused(
        "period over a long scenario (run --period-ms)",
        cmd(&[
            "run",
            "--scenario",
            p(&s),
            "--period-ms",
            "10",
            "--iface",
            "vcan9",
        ]),
        &["4000000000 cycles"],
    );
}

#[test]
fn timestamps_and_time_scales_that_overflow_a_duration_are_refused() {
    let f = bad("huge-span.log");
    refused(
        "candump timestamps 0 and u64::MAX",
        cmd(&["replay", p(&f)]),
        &[
            "huge-span.log",
            "timestamps span",
            "allowed at most 1000000000 s",
        ],
    );
    let ok = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/bad/huge-span.log");
    refused(
        "replay --time-scale 1e300",
        cmd(&["replay", p(&ok), "--time-scale", "1e300"]),
        &["--time-scale", "allowed 0.01..=1000"],
    );
    refused(
        "replay --onto --rate 0",
        cmd(&["replay", p(&ok), "--onto", "vcan9", "--rate", "0"]),
        &["--rate", "allowed 0.01..=1000"],
    );
}

#[test]
fn a_recording_whose_recipe_has_a_bad_time_scale_is_refused_before_playing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let good = dir.path().join("good.mcap");
    let out = cmd(&["sim", "--record", p(&good)]).output().expect("sim");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let evil = dir.path().join("evil.mcap");
    rewrite_recipe(&good, &evil, |r| {
        r.replace("\"time_scale\":1.0", "\"time_scale\":1e-300")
    });
    for extra in [&[][..], &["--onto", "vcan9"][..]] {
        let mut c = cmd(&["replay", p(&evil)]);
        c.args(extra);
        refused(
            "recipe time_scale 1e-300",
            c,
            &["evil.mcap", "time_scale = 1e-300", "allowed 0.01..=1000"],
        );
    }
}

/// Copies an MCAP file, changing its recipe metadata (a valid file with a hostile recipe).
fn rewrite_recipe(from: &Path, to: &Path, edit: impl Fn(&str) -> String) {
    use benthic::replay::mcap_log;
    let buf = std::fs::read(from).expect("read");
    let s = mcap_log::scan(&buf, from).expect("scan");
    let file = std::fs::File::create(to).expect("create");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(file)).expect("writer");
    for m in &s.metadata {
        let mut m = m.clone();
        if let Some(r) = m.metadata.get_mut("recipe") {
            let edited = edit(r);
            assert_ne!(&edited, r, "the edit changed nothing");
            *r = edited;
        }
        w.write_metadata(&m).expect("metadata");
    }
    let mut schemas = std::collections::BTreeMap::new();
    for (id, (h, data)) in &s.schemas {
        schemas.insert(
            *id,
            w.add_schema(&h.name, &h.encoding, data).expect("schema"),
        );
    }
    let mut channels = std::collections::BTreeMap::new();
    for (id, c) in &s.channels {
        let schema = schemas.get(&c.schema_id).copied().unwrap_or(0);
        let new = w
            .add_channel(schema, &c.topic, &c.message_encoding, &c.metadata)
            .expect("channel");
        channels.insert(*id, new);
    }
    for m in &s.messages {
        let header = mcap::records::MessageHeader {
            channel_id: channels[&m.channel_id],
            sequence: m.sequence,
            log_time: m.log_time,
            publish_time: m.publish_time,
        };
        w.write_to_known_channel(&header, &m.data).expect("message");
    }
    w.finish().expect("finish");
}

#[test]
fn routes_and_areas_too_long_to_plan_are_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let route = dir.path().join("long.csv");
    let mut text = String::from("type,length_m,radius_m,angle_deg\n");
    for _ in 0..100_000 {
        text.push_str("line,1000000,,\n");
    }
    std::fs::write(&route, text).expect("write");
    let terrain = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/case2-terrain.asc");
    refused(
        "100 000 segments of 1e6 m",
        cmd(&["plan", "--terrain", p(&terrain), "--route", p(&route)]),
        &["long.csv", "100000000000 m long", "at most 200000 m"],
    );
    refused(
        "--area 0,0,1e6,1e6",
        cmd(&["plan", "--terrain", p(&terrain), "--area=0,0,1e6,1e6"]),
        &["width_m x lanes", "<= 200000 m"],
    );
}

#[test]
fn calibrate_refuses_a_fifo_a_device_and_a_directory_at_once() {
    let dir = tempfile::tempdir().expect("tempdir");
    let fifo = dir.path().join("log.fifo");
    let made = Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .is_ok_and(|s| s.success());
    assert!(made, "mkfifo (coreutils) is needed");
    refused(
        "calibrate a FIFO",
        cmd(&["calibrate", p(&fifo)]),
        &["log.fifo is a FIFO, not a regular file"],
    );
    refused(
        "calibrate /dev/zero",
        cmd(&["calibrate", "/dev/zero"]),
        &["/dev/zero is a character device, not a regular file"],
    );
    refused(
        "calibrate a directory",
        cmd(&["calibrate", p(dir.path())]),
        &["is a directory, not a regular file"],
    );
    refused(
        "replay a FIFO",
        cmd(&["replay", p(&fifo)]),
        &["log.fifo is a FIFO, not a regular file"],
    );
}

#[test]
fn a_sparse_terrain_csv_spanning_a_huge_lattice_is_refused_without_allocating_it() {
    let f = bad("sparse-huge.csv");
    let o = refused(
        "5 points over 7071 x 7071 cells",
        cmd(&["plan", "--terrain", p(&f)]),
        &["sparse-huge.csv", "no point at"],
    );
    // The lattice alone would be 5e7 cells x 9 bytes: 450 MB.
    assert!(o.max_rss_kb < 50 * 1024, "peak RSS {} kB", o.max_rss_kb);
}
