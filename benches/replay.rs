//! Replay throughput: a 1-hour simulated lawnmower survey (1 m/s, T = 1 s, 300 m lanes 20 m
//! apart, 3600 ticks, ~1.1 M messages) is recorded once with the in-process frame loop, then
//! read back and replayed through a fresh core with `--check` (every setpoint and status
//! compared). Reported as a multiple of real time (target ≥ 1000×).

use benthic::node::inproc::InProcLoop;
use benthic::node::recipe::{RunRecipe, Source};
use benthic::record::Recorder;
use benthic::record::mcap_sink::{McapConfig, McapRecorder, Node};
use benthic::replay::driver::{CheckOptions, replay};
use benthic::replay::mcap_log;
use benthic::route::lawnmower::{LawnmowerConfig, lawnmower};
use benthic::route::path::Segment;
use benthic::runtime::wall_clock::MonotonicClock;
use benthic::safety::SafetyConfig;
use benthic::supervisor::ControllerChoice;
use criterion::{Criterion, criterion_group, criterion_main};
use std::fmt::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Scenario TOML of the survey: the lawnmower route written as line/arc segments.
fn lawnmower_toml() -> String {
    let cfg = LawnmowerConfig {
        origin_x_m: 0.0,
        origin_y_m: 0.0,
        width_m: 300.0,
        height_m: 200.0,
        lane_spacing_m: 20.0,
        heading_deg: 0.0,
        turn_radius_m: 10.0,
    };
    let path = lawnmower(&cfg, 10.0).expect("valid lawnmower");
    let mut t = String::from(
        "name = \"lawnmower-1h\"\ndescription = \"1 h lawnmower survey\"\nseed = 3\n\
         period_s = 1.0\ncycles = 3600\nspeed_mps = 1.0\nsensor_profile = \"paper\"\n\
         max_wheel_accel_rad_s2 = 0.5\n\n[start]\nx_m = 0.0\ny_m = 0.0\nheading_deg = 0.0\n",
    );
    for s in path.segments() {
        match *s {
            Segment::Line { length_m } => {
                let _ = write!(t, "\n[[route]]\ntype = \"line\"\nlength_m = {length_m}\n");
            }
            Segment::Arc {
                radius_m,
                angle_deg,
            } => {
                let _ = write!(
                    t,
                    "\n[[route]]\ntype = \"arc\"\nradius_m = {radius_m}\nangle_deg = {angle_deg}\n"
                );
            }
        }
    }
    t
}

fn record(dir: &Path) -> PathBuf {
    let mut recipe = RunRecipe::builtin("case1", ControllerChoice::MpcKf);
    recipe.scenario = Source::Text {
        origin: "lawnmower-1h.toml".into(),
        text: lawnmower_toml(),
        files: Default::default(),
    };
    recipe.safety = SafetyConfig::unattended();
    let path = dir.join("lawnmower-1h.mcap");
    let mut lp = InProcLoop::from_recipe(&recipe).expect("loop");
    let mut rec = McapRecorder::create(
        McapConfig::new(path.clone(), Node::Sim),
        recipe.to_json(),
        0,
        Box::new(MonotonicClock::default()),
        vec![],
    )
    .expect("recorder");
    let t = Instant::now();
    lp.run(&mut rec);
    let s = rec.finish().expect("finished");
    eprintln!(
        "recorded {} ticks, {} messages, {:.1} MB in {:.1} s (tracking max {:.3} m)",
        s.ticks,
        s.messages,
        s.bytes as f64 / 1e6,
        t.elapsed().as_secs_f64(),
        lp.summary(true).tracking.max_m
    );
    path
}

fn replay_once(path: &Path) -> (f64, u64) {
    let log = mcap_log::read(&[path.to_path_buf()]).expect("read");
    let recipe = log.recipe.clone().expect("recipe");
    let opts = CheckOptions {
        check: true,
        tolerance_rad_s: 0.0,
    };
    let s = replay(&log, &recipe, opts, &MonotonicClock::default(), &mut |_| {}).expect("replay");
    let c = s.check.expect("checked");
    assert!(c.passed, "{c:?}");
    (s.duration_s, s.ticks)
}

/// Messages in a recording by benthic's own reader (`replay`'s path: CRCs verified, chunks
/// decompressed, message bodies sliced, nothing else done with them).
fn hand_reader_messages(buf: &[u8], path: &Path) -> u64 {
    let mut n = 0u64;
    mcap_log::scan_with(buf, path, &mut |_, _| {
        n += 1;
        Ok(())
    })
    .expect("scan");
    n
}

/// The same by the `mcap` crate's sans-I/O linear reader with every CRC checked: the
/// alternative issue 15 asks to compare against.
fn crate_reader_messages(buf: &[u8]) -> u64 {
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let opts = LinearReaderOptions::default()
        .with_validate_chunk_crcs(true)
        .with_validate_data_section_crc(true)
        .with_validate_summary_section_crc(true);
    let mut r = LinearReader::new_with_options(opts);
    let (mut pos, mut n) = (0usize, 0u64);
    while let Some(ev) = r.next_event() {
        match ev.expect("valid MCAP") {
            LinearReadEvent::ReadRequest(need) => {
                let take = need.min(buf.len() - pos);
                r.insert(take).copy_from_slice(&buf[pos..pos + take]);
                r.notify_read(take);
                pos += take;
            }
            LinearReadEvent::Record { opcode, .. } => {
                if opcode == mcap::records::op::MESSAGE {
                    n += 1;
                }
            }
        }
    }
    n
}

fn bench(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("dir");
    let path = record(dir.path());
    let t = Instant::now();
    let log = mcap_log::read(std::slice::from_ref(&path)).expect("read");
    eprintln!(
        "read alone: {:.3} s ({} events)",
        t.elapsed().as_secs_f64(),
        log.events.len()
    );
    drop(log);
    let buf = std::fs::read(&path).expect("read");
    let (hand, krate) = (
        hand_reader_messages(&buf, &path),
        crate_reader_messages(&buf),
    );
    assert_eq!(hand, krate, "both readers see every message");
    let mut g = c.benchmark_group("mcap_read_with_crcs");
    g.sample_size(10);
    g.bench_function("hand_reader", |b| {
        b.iter(|| hand_reader_messages(&buf, &path))
    });
    g.bench_function("mcap_crate_sans_io", |b| {
        b.iter(|| crate_reader_messages(&buf))
    });
    g.finish();
    let t = Instant::now();
    let (log_s, ticks) = replay_once(&path);
    let wall = t.elapsed().as_secs_f64();
    println!(
        "replay 1 h lawnmower ({ticks} ticks, {log_s:.0} s of log, read + replay + check): \
         {wall:.3} s = {:.0}x real time",
        log_s / wall
    );
    let mut g = c.benchmark_group("replay");
    g.sample_size(10);
    g.measurement_time(Duration::from_secs(20));
    g.bench_function("lawnmower_1h_read_replay_check", |b| {
        b.iter(|| replay_once(&path))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
