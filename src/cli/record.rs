//! The command-line side of recording and replay (part of the `benthic` binary): the
//! `--record`/`--candump` options of `run`, `sim` and `vehicle-sim`, the in-process
//! `sim --record` loop with signal handling and optional pacing, and `benthic replay`.

use anyhow::{Context, Result, bail};
use benthic::config::DeployConfig;
use benthic::config::flags::RunFlags;
use benthic::node::clock::Clock;
use benthic::node::inproc::InProcLoop;
use benthic::node::mission::StartMode;
use benthic::node::mission::check_time_scale;
use benthic::node::recipe::RunRecipe;
use benthic::record::candump_sink::CandumpRecorder;
use benthic::record::mcap_sink::{McapConfig, McapRecorder, Node};
use benthic::record::{Observer, Recorder, Tee};
use benthic::replay::driver::{CheckOptions, replay_with};
use benthic::replay::{Format, Log, candump_log, detect, mcap_log};
use benthic::runtime::replay_onto as onto;
use benthic::runtime::wall_clock::MonotonicClock;
use benthic::supervisor::ControllerChoice;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// Recording options shared by `run`, `sim` and `vehicle-sim`.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct RecordArgs {
    /// Record an MCAP file (channels and replay: docs/recording.md).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Rotate the recording into a new part at this size (MB).
    #[arg(long, requires = "record")]
    pub rotate_mb: Option<f64>,
    /// Rotate the recording into a new part after this much log time (s).
    #[arg(long, requires = "record")]
    pub rotate_s: Option<f64>,
    /// Replace existing output files (--record, --candump, sim's --out); otherwise refused.
    #[arg(long)]
    pub force: bool,
}

fn unix_now() -> Duration {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap_or_default()
}

fn mcap_config(args: &RecordArgs, path: PathBuf, node: Node) -> Result<McapConfig> {
    let mut cfg = McapConfig::new(path, node);
    cfg.replace = args.force;
    if let Some(mb) = args.rotate_mb {
        if !(mb.is_finite() && mb > 0.0) {
            bail!("--rotate-mb = {mb} is not a positive size");
        }
        cfg.rotate_bytes = Some((mb * 1e6) as u64);
    }
    if let Some(s) = args.rotate_s {
        cfg.rotate_log = Some(
            Duration::try_from_secs_f64(s)
                .map_err(|_| anyhow::anyhow!("--rotate-s = {s} is not a duration"))?,
        );
    }
    Ok(cfg)
}

/// The recorders a run asked for (an empty [`Tee`] when none).
pub fn recorders(
    args: &RecordArgs,
    candump: Option<(&PathBuf, &str, f64)>,
    recipe: &RunRecipe,
    node: Node,
    obstacles: Vec<(f64, f64, f64)>,
) -> Result<Tee> {
    let mut tee = Tee::default();
    let started = unix_now();
    if let Some(p) = &args.record {
        let cfg = mcap_config(args, p.clone(), node)?;
        let r = McapRecorder::create(
            cfg,
            recipe.to_json(),
            started.as_nanos() as u64,
            Box::new(MonotonicClock::default()),
            obstacles,
        )?;
        tee.0.push(Box::new(r));
    }
    if let Some((path, iface, k)) = candump {
        let r = CandumpRecorder::create(
            path.clone(),
            iface,
            started,
            k,
            Box::new(MonotonicClock::default()),
            args.force,
        )?;
        tee.0.push(Box::new(r));
    }
    Ok(tee)
}

/// Adds `"record": …` to a JSON summary when something was recorded.
pub fn with_record(summary: serde_json::Value, tee: &mut Tee) -> Result<serde_json::Value> {
    if tee.0.is_empty() {
        return Ok(summary);
    }
    let rec = tee.finish().context("recording")?;
    let mut v = summary;
    if let Some(o) = v.as_object_mut() {
        o.insert("record".into(), serde_json::to_value(rec)?);
    }
    Ok(v)
}

/// Sets the flag on SIGINT/SIGTERM (a thread with its own signal-driving runtime).
fn signal_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    std::thread::spawn(move || {
        match tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
        {
            Ok(rt) => {
                rt.block_on(benthic::runtime::shutdown_signal());
                f.store(true, Ordering::SeqCst);
            }
            Err(e) => tracing::warn!(error = %e, "no signal handling for sim --record"),
        }
    });
    flag
}

/// `benthic sim --record FILE`: the in-process frame loop, recorded. `time_scale`: pace the
/// virtual time at K× wall time (None: as fast as possible).
pub fn sim_record(
    recipe: &RunRecipe,
    args: &RecordArgs,
    paced: Option<f64>,
    json: bool,
) -> Result<()> {
    let mut lp = InProcLoop::from_recipe(recipe)?;
    let obstacles = lp
        .sim()
        .mission()
        .scenario
        .obstacles
        .iter()
        .map(|o| (o.centre_x_m, o.centre_y_m, o.radius_m))
        .collect();
    let mut tee = recorders(args, None, recipe, Node::Sim, obstacles)?;
    if let Some(p) = &args.record {
        eprintln!("benthic: recording to {}", p.display());
    }
    let stop = signal_flag();
    let wall = MonotonicClock::default();
    let mut interrupted = false;
    while !lp.finished() {
        if stop.load(Ordering::Relaxed) {
            interrupted = true;
            break;
        }
        lp.step(&mut tee);
        if let Some(k) = paced {
            let due = lp.now().div_f64(k);
            let now = wall.now();
            if due > now {
                std::thread::sleep(due - now);
            }
            tee.poll(lp.now());
        }
    }
    let s = lp.summary(recipe.correction);
    let mut v = serde_json::to_value(&s)?;
    if let Some(o) = v.as_object_mut() {
        o.insert("interrupted".into(), interrupted.into());
        // The one run in the shape of `benthic sim --json`'s `runs`, so that a script reads both.
        let t = &s.tracking;
        o.insert(
            "runs".into(),
            serde_json::json!([{
                "controller": s.controller,
                "correction": s.correction,
                "cycles": s.cycles,
                "rms_m": t.rms_m,
                "max_m": t.max_m,
                "mean_sq_m2": t.mean_sq_m2,
                "lat_rms_m": t.lat_rms_m,
                "lat_max_m": t.lat_max_m,
                "lon_rms_m": t.lon_rms_m,
                "final_mode": s.final_mode.as_str(),
                "min_clearance_m": s.min_clearance_m,
            }]),
        );
    }
    let v = with_record(v, &mut tee)?;
    if json {
        println!("{v}");
    } else {
        let t = &v["tracking"];
        println!(
            "{} {} (frames in process): {} ticks, final mode {}, deviation max {:.3} m, rms {:.3} m",
            v["scenario"].as_str().unwrap_or(""),
            v["controller"].as_str().unwrap_or(""),
            v["ticks"],
            v["final_mode"].as_str().unwrap_or(""),
            t["max_m"].as_f64().unwrap_or(f64::NAN),
            t["rms_m"].as_f64().unwrap_or(f64::NAN)
        );
        if let Some(p) = &args.record {
            println!("recorded {}", p.display());
        }
    }
    Ok(())
}

/// `benthic replay` options.
#[derive(clap::Args)]
pub struct ReplayArgs {
    /// MCAP recording(s) or candump log(s); the rotated parts of an MCAP file (`a-0001.mcap`, …)
    /// are read after it automatically.
    #[arg(required = true)]
    pub logs: Vec<PathBuf>,
    /// Compare every replayed output frame with the recorded one.
    #[arg(long)]
    pub check: bool,
    /// Play the input frames onto this (v)can interface with their original timing instead.
    #[arg(long)]
    pub onto: Option<String>,
    /// --onto: R times faster than recorded.
    #[arg(long, default_value_t = 1.0, requires = "onto")]
    pub rate: f64,
    /// Write the readable part of a damaged (killed-writer) MCAP file here, finished.
    #[arg(long)]
    pub recover: Option<PathBuf>,
    /// --recover: replace the output file if it exists (otherwise refused).
    #[arg(long, requires = "recover")]
    pub force: bool,
    /// candump logs: setpoint tolerance of --check in rad/s (0 = identical frames).
    #[arg(long, default_value_t = 0.0)]
    pub tolerance_rad_s: f64,
    /// candump logs only (no recipe inside; an MCAP recording carries its own, and these are
    /// refused with it): the recorded run's scenario, as for `run` (default case1).
    #[arg(long)]
    pub scenario: Option<String>,
    /// candump logs only: the recorded run's controller (default mpc-kf).
    #[arg(long, value_enum)]
    pub controller: Option<ControllerChoice>,
    /// candump logs only: the recorded run's control period override, ms.
    #[arg(long)]
    pub period_ms: Option<u64>,
    /// candump logs only: the recorded run's start (default flying).
    #[arg(long, value_enum)]
    pub start: Option<StartMode>,
    /// candump logs only: the calibration the recorded run's controller used.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// candump logs only: the recorded run ran without the wheel-speed correction.
    #[arg(long)]
    pub no_correction: bool,
    /// candump logs only: the recorded run's seed override.
    #[arg(long)]
    pub seed: Option<u64>,
    /// candump logs only: the recorded run's safety table (TOML).
    #[arg(long)]
    pub safety: Option<PathBuf>,
    /// candump logs only: the recorded run started without a surface Track command.
    #[arg(long)]
    pub auto_start: bool,
    /// candump logs only: the recorded run's surface-link timeout, s.
    #[arg(long)]
    pub link_timeout_s: Option<f64>,
    /// candump logs only: the recorded run's time scale (candump stamps are wall time;
    /// default 1).
    #[arg(long)]
    pub time_scale: Option<f64>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// The key file of the recorded run, when it authenticated surface commands (the
    /// recording names the key by id only).
    #[arg(long)]
    pub command_key: Option<PathBuf>,
}

impl ReplayArgs {
    /// The candump-only options given on the command line.
    fn candump_options(&self) -> Vec<&'static str> {
        [
            ("--scenario", self.scenario.is_some()),
            ("--controller", self.controller.is_some()),
            ("--period-ms", self.period_ms.is_some()),
            ("--start", self.start.is_some()),
            ("--calibration", self.calibration.is_some()),
            ("--no-correction", self.no_correction),
            ("--seed", self.seed.is_some()),
            ("--safety", self.safety.is_some()),
            ("--auto-start", self.auto_start),
            ("--link-timeout-s", self.link_timeout_s.is_some()),
            ("--time-scale", self.time_scale.is_some()),
        ]
        .into_iter()
        .filter_map(|(name, given)| given.then_some(name))
        .collect()
    }
}

fn read_log(
    args: &ReplayArgs,
    logs: &[PathBuf],
    candump_recipe: &dyn Fn() -> Result<RunRecipe>,
) -> Result<Log> {
    let first = &logs[0];
    let head = benthic::fsio::read_head(first, "recording", 8192)?;
    match detect(first, &head)? {
        Format::Mcap => {
            let given = args.candump_options();
            if !given.is_empty() {
                bail!(
                    "{}: {} describe(s) the run of a candump log; an MCAP recording carries its \
                     own recipe, which replay uses",
                    first.display(),
                    given.join(", ")
                );
            }
            if logs.len() == 1 {
                Ok(mcap_log::read_run(first)?)
            } else {
                Ok(mcap_log::read(logs)?)
            }
        }
        Format::Candump => {
            let (mut log, skipped) = candump_log::read(logs, args.time_scale.unwrap_or(1.0))?;
            if skipped > 0 {
                eprintln!("benthic replay: {skipped} remote/error/29-bit frames skipped");
            }
            log.recipe = Some(candump_recipe()?);
            Ok(log)
        }
    }
}

fn progress_bar(ticks: u64) -> indicatif::ProgressBar {
    use std::io::IsTerminal;
    if ticks < 2000 || !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let style = indicatif::ProgressStyle::with_template(
        "replay {bar:40} {pos}/{len} ticks {per_sec} eta {eta}",
    )
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    indicatif::ProgressBar::new(ticks).with_style(style)
}

/// `benthic replay`.
pub fn replay_cmd(args: &ReplayArgs, candump_recipe: &dyn Fn() -> Result<RunRecipe>) -> Result<()> {
    check_time_scale(args.time_scale.unwrap_or(1.0)).context("--time-scale")?;
    check_time_scale(args.rate).context("--rate")?;
    if let Some(out) = &args.recover {
        let r = mcap_log::recover(
            &args.logs[0],
            out,
            benthic::fsio::Replace::from_force(args.force),
        )?;
        eprintln!(
            "benthic replay: recovered {} messages from {} into {}{}",
            r.messages,
            r.input.display(),
            r.output.display(),
            r.loss.as_ref().map_or(String::new(), |l| format!(
                " ({} bytes of an unfinished chunk lost after {:.3} s)",
                l.truncated_bytes, l.last_message_s
            ))
        );
        for e in &r.skipped {
            eprintln!("benthic replay: left out a damaged record: {e}");
        }
        if args.json && !args.check && args.onto.is_none() {
            println!("{}", serde_json::to_string(&r)?);
            return Ok(());
        }
    }
    // After --recover, what is replayed is the recovered file: the part of the input that verified.
    let logs = match &args.recover {
        Some(out) => vec![out.clone()],
        None => args.logs.clone(),
    };
    let log = read_log(args, &logs, candump_recipe)?;
    for (p, l) in &log.losses {
        eprintln!(
            "benthic replay: {} was not finished (writer killed?): read up to the last complete \
             chunk, {} bytes after it lost; last message at {:.3} s",
            p.display(),
            l.truncated_bytes,
            l.last_message_s
        );
    }
    if let Some(iface) = &args.onto {
        let s = onto::play_onto(&log, iface, args.rate)?;
        println!("{}", serde_json::to_string(&s)?);
        return Ok(());
    }
    let Some(recipe) = log.recipe.clone() else {
        bail!(
            "{}: no recipe in the recording (a vehicle-sim log?): nothing to replay through the supervisor",
            log.files[0].display()
        );
    };
    if log.ticks() == 0 {
        bail!("{}: no control ticks in the log", log.files[0].display());
    }
    let bar = progress_bar(log.ticks() as u64);
    let wall = MonotonicClock::default();
    let opts = CheckOptions {
        check: args.check,
        tolerance_rad_s: args.tolerance_rad_s,
    };
    let keys = args
        .command_key
        .as_deref()
        .map(benthic::auth::load_key_ring)
        .transpose()?;
    let s = replay_with(&log, &recipe, keys, opts, &wall, &mut |n| {
        bar.set_position(n)
    })?;
    bar.finish_and_clear();
    if args.json {
        println!("{}", serde_json::to_string(&s)?);
    } else {
        println!(
            "replayed {} ticks, {} input frames, {:.1} s of log in {:.3} s ({:.0}x real time); final mode {}; cross-track rms {:.3} m, max {:.3} m",
            s.ticks,
            s.rx_frames,
            s.duration_s,
            s.wall_s,
            s.speed_x,
            s.final_mode.as_str(),
            s.cross_track_rms_m,
            s.cross_track_max_m
        );
        if let Some(c) = &s.check {
            println!(
                "check ({}): {}/{} setpoints identical, {} within tolerance, max diff {:.4} rad/s; {}/{} statuses identical (solve time masked)",
                c.mode,
                c.setpoints_identical,
                c.setpoints_compared,
                c.setpoints_within_tolerance,
                c.setpoint_max_diff_rad_s,
                c.statuses_identical,
                c.statuses_compared
            );
        }
    }
    if let Some(c) = &s.check
        && !c.passed
    {
        match &c.first_difference {
            Some(d) => bail!(
                "replay --check failed: first difference at tick {} (t = {:.3} s), {}: recorded {} ({}), replayed {} ({})",
                d.tick,
                d.time_s,
                d.frame,
                d.recorded,
                d.recorded_value,
                d.replayed,
                d.replayed_value
            ),
            None => bail!("replay --check failed: no recorded setpoints to compare"),
        }
    }
    Ok(())
}

fn read(path: &std::path::Path, what: &'static str) -> Result<String> {
    Ok(benthic::fsio::read_text(
        path,
        what,
        benthic::fsio::limit::CONFIG_BYTES,
    )?)
}

/// The configuration of a candump log's run (no recipe inside), from `benthic replay`'s
/// options: built exactly as `benthic run` builds its configuration from the same flags.
pub fn replay_recipe(a: &ReplayArgs) -> Result<RunRecipe> {
    let safety = match &a.safety {
        Some(p) => Some((p.clone(), read(p, "safety config")?)),
        None => None,
    };
    let flags = RunFlags {
        scenario: Some(a.scenario.clone().unwrap_or_else(|| "case1".into())),
        period_ms: a.period_ms,
        start: a.start,
        seed: a.seed,
        calibration: a.calibration.clone(),
        no_correction: a.no_correction,
        controller: Some(a.controller.unwrap_or(ControllerChoice::MpcKf)),
        safety,
        auto_start: a.auto_start,
        link_timeout_s: a.link_timeout_s,
        ..RunFlags::default()
    };
    let cwd = std::env::current_dir().context("cannot read the working directory")?;
    let cfg = DeployConfig::from_overrides(&flags.overrides(&cwd)?)?;
    Ok(cfg.recipe(a.time_scale.unwrap_or(1.0)))
}
