//! The `benthic` command line: parses arguments and hands over to the library; `anyhow` lives only here.

use anyhow::{Context, Result, bail};
use benthic::correction::Calibration;
use benthic::io::clock::MonotonicClock;
use benthic::report;
use benthic::scenario::Scenario;
use benthic::sim::runner::run_closed_loop;
use benthic::supervisor::ControllerChoice;
use clap::{Parser, Subcommand};
use std::path::PathBuf;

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
}

#[derive(clap::Args)]
struct SimArgs {
    /// Scenario TOML file, or the name of a built-in (case1, two-turn).
    #[arg(long, default_value = "case1")]
    scenario: String,
    /// mpc | mpc-kf | mpc-akf | all
    #[arg(long, default_value = "all")]
    controller: String,
    /// Run only without the wheel-speed correction (default: with and without).
    #[arg(long, conflicts_with = "correction_only")]
    no_correction: bool,
    /// Run only with the wheel-speed correction.
    #[arg(long)]
    correction_only: bool,
    /// Calibration TOML the controller uses (default: the embedded paper-2024 calibration).
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Override the scenario's seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Write CSV time series, summary.json and SVG plots here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
}

fn main() {
    if let Err(e) = run() {
        eprintln!("benthic: {e:#}");
        std::process::exit(2);
    }
}

fn run() -> Result<()> {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    match cli.command {
        Command::Sim(args) => sim(args),
    }
}

fn load_scenario(spec: &str) -> Result<Scenario> {
    let path = std::path::Path::new(spec);
    if spec.ends_with(".toml") || path.exists() {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read scenario {}", path.display()))?;
        Ok(Scenario::from_toml_str(&text, &path.display().to_string())?)
    } else {
        Ok(Scenario::builtin(spec)?)
    }
}

fn sim(args: SimArgs) -> Result<()> {
    let mut scenario = load_scenario(&args.scenario)?;
    if let Some(seed) = args.seed {
        scenario.seed = seed;
    }
    let calibration = match &args.calibration {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read calibration {}", p.display()))?;
            Calibration::from_toml_str(&text, &p.display().to_string())?
        }
        None => Calibration::paper_2024(),
    };
    let controllers: Vec<ControllerChoice> = match args.controller.as_str() {
        "all" => ControllerChoice::ALL.to_vec(),
        s => match ControllerChoice::parse(s) {
            Some(c) => vec![c],
            None => bail!("unknown --controller {s:?}; allowed: mpc, mpc-kf, mpc-akf, all"),
        },
    };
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
        report::write_outputs(dir, &scenario.name, &runs)?;
        if !args.json {
            println!("wrote CSV, summary.json and SVG plots to {}", dir.display());
        }
    }
    Ok(())
}
