//! The `benthic` command line: parses arguments and hands over to the library; `anyhow` lives only here.
#![forbid(unsafe_code)]

use anyhow::{Context, Result, bail};
use benthic::control::QpSolver;
use benthic::fsio::{self, Replace};
use benthic::node::inject::FaultSpec;
use benthic::node::mission::{Mission, StartMode};
use benthic::node::runner::run_closed_loop;
use benthic::node::spec::Fs;
use benthic::node::vehicle::VehicleConfig;
use benthic::report;
use benthic::runtime::simulate::SimulateConfig;
use benthic::runtime::wall_clock::MonotonicClock;
use benthic::runtime::{VehicleOptions, run_vehicle_recorded};
use benthic::safety::SafetyConfig;
use benthic::scenario::Scenario;
use benthic::sim::chassis::{ChassisTestConfig, chassis_test, to_csv};
use benthic::supervisor::ControllerChoice;
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::time::Duration;

#[path = "cli/command.rs"]
mod command_cli;
#[path = "cli/record.rs"]
mod record_cli;
#[path = "cli/service.rs"]
mod service_cli;
#[path = "cli/tools.rs"]
mod tools_cli;
use benthic::node::recipe::RunRecipe;
use benthic::record::mcap_sink::Node;
use tools_cli::{CalibrateArgs, PlanArgs, calibrate, plan};

#[derive(Parser)]
#[command(
    name = "benthic",
    version,
    about = "Supervisor, MPC tracker and simulator for a deep-sea tracked mining vehicle"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Closed-loop simulation against the truth model (no hardware needed).
    Sim(SimArgs),
    /// Re-plan a route around the impassable slopes of a bathymetry grid.
    Plan(PlanArgs),
    /// Fit new drive-wheel correction polynomials from chassis-test logs (CSV).
    Calibrate(CalibrateArgs),
    /// The supervisor on a SocketCAN interface (the vehicle computer's job); prints a JSON
    /// summary when it ends (SIGINT/SIGTERM, --exit-on-done, --max-duration-s).
    Run(service_cli::RunArgs),
    /// The truth-model vehicle as a CAN node speaking the DBC, for closed loops over vcan;
    /// prints a JSON summary with the true deviation when it ends.
    VehicleSim(VehicleSimArgs),
    /// Validate a deployment config (benthic.toml): print the effective configuration, or every
    /// problem (file, field, allowed range) and exit non-zero.
    CheckConfig(service_cli::CheckConfigArgs),
    /// Replay a recording (MCAP) or candump log through the supervisor core (--check compares
    /// every output), or play its inputs onto a CAN interface (--onto).
    Replay(record_cli::ReplayArgs),
    /// Send an authenticated surface command (what the surface gateway runs; docs/security.md).
    #[command(name = "command")]
    Send(command_cli::CommandArgs),
    /// Write a new surface-command key file, or roll the key over (--rollover).
    Keygen(command_cli::KeygenArgs),
}

/// Options `run` and `vehicle-sim` share (both must agree on the mission).
#[derive(clap::Args)]
struct MissionArgs {
    /// CAN interface, e.g. can0 or vcan0 (`run`: default the config's [can] iface).
    #[arg(long)]
    iface: Option<String>,
    /// A built-in scenario (case1, two-turn, case2, dead-zone) or else a scenario TOML file, as
    /// for `sim` (default case1).
    #[arg(long)]
    scenario: Option<String>,
    /// Control period in ms (default: the scenario's period_s; an override resamples the route).
    #[arg(long)]
    period_ms: Option<u64>,
    /// Run K times faster than real time (tests); both processes need the same K.
    #[arg(long, default_value_t = 1.0)]
    time_scale: f64,
    /// flying (default): already driving at the reference speed at cycle 0 (as `benthic sim`);
    /// rest.
    #[arg(long, value_enum)]
    start: Option<StartMode>,
    /// Calibration TOML the controller uses (default: the one the scenario names with
    /// `calibration = "…"`, else the embedded paper-2024 calibration).
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Without the wheel-speed correction.
    #[arg(long)]
    no_correction: bool,
    /// Override the scenario's seed.
    #[arg(long)]
    seed: Option<u64>,
    /// End after this much (scaled) time, in seconds.
    #[arg(long)]
    max_duration_s: Option<f64>,
    /// End when the supervisor reports Done.
    #[arg(long)]
    exit_on_done: bool,
    #[command(flatten)]
    record: record_cli::RecordArgs,
}

#[derive(clap::Args)]
struct VehicleSimArgs {
    #[command(flatten)]
    mission: MissionArgs,
    /// Fault injection: stop sending encoder frames this many seconds after the launch.
    #[arg(long)]
    silence_encoders_after_s: Option<f64>,
    /// Fault injection (test tooling, repeatable): KIND@START[+DURATION][=VALUE], START and
    /// DURATION in s after the launch. KIND: encoder-silence, ins-silence, fix-outage (INS
    /// position and USBL silent), usbl-jump (=metres east, default 10), fix-delay (USBL fixes
    /// sent =VALUE s late, default 3: after newer INS fixes), drive-stall (the drive ignores its
    /// setpoints), setpoint-loss (setpoints lost before the drive, whose watchdog stops the
    /// wheels). See docs/reliability.md.
    #[arg(long = "fault", value_name = "SPEC")]
    faults: Vec<String>,
}

#[derive(clap::Args)]
struct SimArgs {
    /// A built-in scenario (case1, two-turn, case2, dead-zone) or else a scenario TOML file
    /// (its `terrain` and `calibration` files are relative to it).
    #[arg(long, default_value = "case1")]
    scenario: String,
    /// mpc | mpc-kf | mpc-akf | mpc-akf-d | nmpc | nmpc-rti | paper (the first three) | all.
    /// Default: all; with --record (one run), mpc-kf as `run`.
    #[arg(long, value_parser = parse_controllers)]
    controller: Option<Controllers>,
    /// QP solver of the LTV-MPC rows (dense: the fast path, Clarabel as fallback).
    /// Default: the scenario's `[mpc] qp_solver`.
    #[arg(long, value_enum)]
    qp: Option<QpSolver>,
    /// Run only without the wheel-speed correction (default: with and without).
    #[arg(long, conflicts_with = "correction_only")]
    no_correction: bool,
    /// Run only with the wheel-speed correction.
    #[arg(long)]
    correction_only: bool,
    /// Calibration TOML the controller uses (default: the one the scenario names with
    /// `calibration = "…"`, else the embedded paper-2024 calibration).
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Override the scenario's seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Write CSV time series, summary.json and SVG plots here (with --chassis-test: the log file).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// Run a chassis test on the scenario's truth model instead and write its CSV log to --out.
    #[arg(long)]
    chassis_test: bool,
    /// Chassis test: number of set speeds (default 8).
    #[arg(long, requires = "chassis_test")]
    chassis_levels: Option<usize>,
    /// Chassis test: hold time of each set speed in s (default 8).
    #[arg(long, requires = "chassis_test")]
    chassis_hold_s: Option<f64>,
    /// Chassis test: σ of the track-speed measurement in m/s (default 0.005).
    #[arg(long, requires = "chassis_test")]
    chassis_noise_mps: Option<f64>,
    #[command(flatten)]
    record: record_cli::RecordArgs,
    /// With --record: pace the run at K× real time (default: as fast as possible).
    #[arg(long, requires = "record")]
    time_scale: Option<f64>,
}

/// `sim --controller`: one controller, `paper` (the paper's three LTV-MPC rows) or `all`.
#[derive(Debug, Clone)]
struct Controllers(Vec<ControllerChoice>);

fn parse_controllers(s: &str) -> Result<Controllers, String> {
    use clap::ValueEnum;
    match s {
        "all" => Ok(Controllers(ControllerChoice::ALL.to_vec())),
        "paper" => Ok(Controllers(ControllerChoice::PAPER.to_vec())),
        _ => ControllerChoice::from_str(s, false)
            .map(|c| Controllers(vec![c]))
            .map_err(|_| format!("allowed: {}, paper, all", ControllerChoice::names())),
    }
}

fn main() {
    if let Err(e) = run() {
        eprintln!("benthic: {e:#}");
        std::process::exit(2);
    }
}

fn run() -> Result<()> {
    let cli = Cli::parse();
    // The service logs what it does; the offline tools only what goes wrong.
    let default_filter = match cli.command {
        Command::Run(_) | Command::VehicleSim(_) => "info",
        _ => "warn",
    };
    benthic::logging::init(default_filter);
    match cli.command {
        Command::Sim(args) if args.chassis_test => chassis(args),
        Command::Sim(args) if args.record.record.is_some() => sim_record(args),
        Command::Sim(args) => sim(args),
        Command::Plan(args) => plan(args),
        Command::Calibrate(args) => calibrate(args),
        Command::Run(args) => service_cli::run_on_can(args),
        Command::VehicleSim(args) => vehicle_sim(args),
        Command::CheckConfig(args) => service_cli::check_config(args),
        Command::Replay(args) => {
            record_cli::replay_cmd(&args, &|| record_cli::replay_recipe(&args))
        }
        Command::Send(args) => command_cli::command(&args),
        Command::Keygen(args) => command_cli::keygen(&args),
    }
}

fn chassis(args: SimArgs) -> Result<()> {
    let Some(out) = &args.out else {
        bail!("--chassis-test needs --out FILE.csv");
    };
    if args.record.record.is_some() {
        bail!("--chassis-test writes a CSV log (--out), not a recording: drop --record");
    }
    let mut scenario = load_scenario(&args.scenario)?;
    if let Some(seed) = args.seed {
        scenario.seed = seed;
    }
    let mut cfg = ChassisTestConfig::default();
    if let Some(n) = args.chassis_levels {
        cfg.levels = n;
    }
    if let Some(h) = args.chassis_hold_s {
        cfg.hold_s = h;
    }
    if let Some(s) = args.chassis_noise_mps {
        cfg.track_speed_noise_mps = s;
    }
    let rows = chassis_test(&cfg, scenario.vehicle, &scenario.truth, scenario.seed)?;
    fsio::write_atomic(
        out,
        to_csv(&rows).as_bytes(),
        Replace::from_force(args.record.force),
    )?;
    println!(
        "wrote chassis test of scenario {} (seed {}, {} set speeds, {} s holds): {} rows to {}",
        scenario.name,
        scenario.seed,
        cfg.levels,
        cfg.hold_s,
        rows.len(),
        out.display()
    );
    Ok(())
}

/// The scenario a `--scenario` spec names (a built-in, or a file relative to the working
/// directory, with the files it names beside it: `node::spec`).
fn load_scenario(spec: &str) -> Result<Scenario> {
    Ok(benthic::node::spec::scenario_source(spec, Path::new(""), &Fs)?.scenario()?)
}

/// The recipe of a run from the command line: scenario and calibration resolved against the
/// working directory, then the flags that every command shares.
fn cli_recipe(
    scenario: &str,
    calibration: Option<&PathBuf>,
    controller: ControllerChoice,
) -> Result<RunRecipe> {
    Ok(RunRecipe::resolve(
        scenario,
        calibration.map(PathBuf::as_path),
        Path::new(""),
        &Fs,
        controller,
    )?)
}

/// `--fault` specs of `run` (`for_run`) or `vehicle-sim`; a kind of the other process is refused.
fn fault_specs(specs: &[String], for_run: bool) -> Result<Vec<FaultSpec>> {
    specs
        .iter()
        .map(|s| {
            let f = FaultSpec::parse(s)?;
            if f.kind.is_run_fault() != for_run {
                let (this, other) = if for_run {
                    ("run", "vehicle-sim")
                } else {
                    ("vehicle-sim", "run")
                };
                bail!(
                    "--fault {s:?}: {} is a fault of `benthic {other}`, not of `{this}`",
                    f.kind.as_str()
                );
            }
            Ok(f)
        })
        .collect()
}

fn seconds(name: &str, s: f64) -> Result<Duration> {
    Duration::try_from_secs_f64(s)
        .map_err(|_| anyhow::anyhow!("{name} = {s} is not a valid duration in seconds"))
}

fn mission_recipe(
    a: &MissionArgs,
    controller: ControllerChoice,
    safety: SafetyConfig,
) -> Result<RunRecipe> {
    let mut r = cli_recipe(
        a.scenario.as_deref().unwrap_or("case1"),
        a.calibration.as_ref(),
        controller,
    )?;
    r.seed = a.seed;
    r.period_ns = a.period_ms.map(|ms| ms.saturating_mul(1_000_000));
    r.start = a.start.unwrap_or_default();
    r.correction = !a.no_correction;
    r.safety = safety;
    r.time_scale = a.time_scale;
    Ok(r)
}

fn obstacles(m: &Mission) -> Vec<(f64, f64, f64)> {
    m.scenario
        .obstacles
        .iter()
        .map(|o| (o.centre_x_m, o.centre_y_m, o.radius_m))
        .collect()
}

fn sim_record(args: SimArgs) -> Result<()> {
    if args.out.is_some() {
        bail!(
            "--out (CSV, summary.json, plots) is not written with --record: run `benthic sim` \
             without --record for them; the recording itself has every cycle"
        );
    }
    // One recording is one run: one controller (default that of `run`), with the correction
    // unless --no-correction.
    let controller = match args.controller.as_ref().map(|c| c.0.as_slice()) {
        None => ControllerChoice::MpcKf,
        Some([one]) => *one,
        Some(more) => bail!(
            "--record records one run: choose one --controller (asked for {})",
            more.iter()
                .map(|c| c.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let k = args.time_scale.unwrap_or(1.0);
    benthic::node::mission::check_time_scale(k)?;
    let mut recipe = cli_recipe(&args.scenario, args.calibration.as_ref(), controller)?;
    recipe.seed = args.seed;
    recipe.correction = !args.no_correction;
    recipe.safety = SafetyConfig::unattended();
    recipe.time_scale = k;
    recipe.qp_solver = args.qp;
    record_cli::sim_record(&recipe, &args.record, args.time_scale, args.json)
}

fn vehicle_sim(args: VehicleSimArgs) -> Result<()> {
    let a = &args.mission;
    let recipe = mission_recipe(a, ControllerChoice::MpcKf, SafetyConfig::default())?;
    let m = recipe.mission()?;
    let mut tee = record_cli::recorders(&a.record, None, &recipe, Node::Vehicle, obstacles(&m))?;
    let summary = run_vehicle_recorded(
        VehicleOptions {
            iface: a.iface.clone().context("vehicle-sim needs --iface")?,
            mission: m,
            calibration: recipe.calibration()?,
            correction: !a.no_correction,
            time_scale: a.time_scale,
            vehicle: VehicleConfig {
                silence_encoders_after: args
                    .silence_encoders_after_s
                    .map(|s| seconds("--silence-encoders-after-s", s))
                    .transpose()?,
                faults: fault_specs(&args.faults, false)?,
                ..VehicleConfig::default()
            },
            simulate: SimulateConfig {
                exit_on_done: a.exit_on_done,
                max_duration: a
                    .max_duration_s
                    .map(|s| seconds("--max-duration-s", s))
                    .transpose()?,
            },
        },
        &mut tee,
    )?;
    let v = record_cli::with_record(serde_json::to_value(&summary)?, &mut tee)?;
    println!("{v}");
    Ok(())
}

fn sim(args: SimArgs) -> Result<()> {
    let mut recipe = cli_recipe(
        &args.scenario,
        args.calibration.as_ref(),
        ControllerChoice::MpcKf,
    )?;
    recipe.seed = args.seed;
    recipe.qp_solver = args.qp;
    let scenario = recipe.scenario()?;
    let calibration = recipe.calibration()?;
    let controllers = args
        .controller
        .map_or_else(|| ControllerChoice::ALL.to_vec(), |c| c.0);
    let corrections: &[bool] = if args.no_correction {
        &[false]
    } else if args.correction_only {
        &[true]
    } else {
        &[true, false]
    };
    let clock = MonotonicClock::default();
    let mut runs = Vec::new();
    for &correction in corrections {
        for &c in &controllers {
            runs.push(run_closed_loop(
                &scenario,
                c,
                correction,
                &calibration,
                &clock,
            )?);
        }
    }
    if args.json {
        println!("{}", report::report_json(&scenario.name, &runs));
    } else {
        print!("{}", report::table(&scenario.name, &runs));
    }
    if let Some(dir) = &args.out {
        report::write_outputs(
            dir,
            &scenario.name,
            &runs,
            Replace::from_force(args.record.force),
        )?;
        if !args.json {
            println!("wrote CSV, summary.json and SVG plots to {}", dir.display());
        }
    }
    Ok(())
}
