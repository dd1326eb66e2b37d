//! The vehicle side of the command line: `benthic run` (the deployment config, its flags, the
//! command key and freshness state, the recording) and `benthic check-config`.

use crate::{MissionArgs, fault_specs, obstacles, record_cli, seconds};
use anyhow::{Context, Result};
use benthic::config::effective::Effective;
use benthic::config::flags::RunFlags;
use benthic::config::{DeployConfig, Overrides};
use benthic::fsio;
use benthic::record::mcap_sink::Node;
use benthic::runtime::service::Service;
use benthic::runtime::supervise::RunConfig;
use benthic::runtime::{RunOptions, run_supervisor_with};
use benthic::supervisor::ControllerChoice;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct CheckConfigArgs {
    /// The config file, e.g. /etc/benthic/benthic.toml.
    file: PathBuf,
    /// Print the effective configuration as JSON instead of TOML.
    #[arg(long)]
    json: bool,
    /// Check this key file too (the one the unit passes as the `command-key` credential).
    #[arg(long)]
    command_key: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    mission: MissionArgs,
    /// Deployment config (benthic.toml); the other flags override it. SIGHUP re-reads it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// The controller (default: the config's [controller] kind, else mpc-kf).
    #[arg(long, value_enum)]
    controller: Option<ControllerChoice>,
    /// Safety configuration TOML (timeouts, start policy; see docs/can.md).
    #[arg(long)]
    safety: Option<PathBuf>,
    /// Start tracking without a surface Track command.
    #[arg(long)]
    auto_start: bool,
    /// Surface-link timeout in seconds (0 = not watched).
    #[arg(long)]
    link_timeout_s: Option<f64>,
    /// Fault injection for the watchdog test: the control tick blocks for good this many
    /// seconds (run clock) after the start.
    #[arg(long, hide = true)]
    inject_hang_after_s: Option<f64>,
    /// Fault injection (test tooling, repeatable): solver-fail@START[+DURATION] makes every
    /// controller cycle fail from START s after the first driving tick (for DURATION s), so
    /// the fallback path runs (docs/reliability.md).
    #[arg(long = "fault", value_name = "SPEC")]
    faults: Vec<String>,
    /// Also write every frame received and sent as a `candump -l` log.
    #[arg(long)]
    candump: Option<PathBuf>,
    /// Surface-command key file (owner-only; `benthic keygen`). Default: the config's
    /// [security] command_key, else the systemd credential `command-key`; without one only
    /// EStop is honoured.
    #[arg(long)]
    command_key: Option<PathBuf>,
    /// Directory of the persisted command freshness (default: [security] state_dir,
    /// /var/lib/benthic).
    #[arg(long)]
    state_dir: Option<PathBuf>,
}

pub fn check_config(args: CheckConfigArgs) -> Result<()> {
    let cfg = DeployConfig::load(&args.file, &Overrides::default())?;
    // The key is checked here too (owner-only, well-formed), by the same loader `run` uses.
    match args.command_key.clone().or_else(|| command_key_path(&cfg)) {
        Some(p) => {
            let ring = benthic::auth::load_key_ring(&p)
                .with_context(|| format!("{}: security.command_key", args.file.display()))?;
            eprintln!(
                "command key {}: current {}{}",
                p.display(),
                ring.current.id(),
                ring.previous.as_ref().map_or(String::new(), |k| format!(
                    ", previous {} (rollover)",
                    k.id()
                ))
            );
        }
        None => eprintln!(
            "no command key: `run` will honour only EStop and refuse every other surface command"
        ),
    }
    let eff = Effective::of(&cfg);
    if args.json {
        println!("{}", eff.to_json()?);
    } else {
        print!("{}", eff.to_toml()?);
    }
    Ok(())
}

/// The `run` flags as overrides of the config file.
fn run_overrides(args: &RunArgs) -> Result<Overrides> {
    let a = &args.mission;
    let safety = match &args.safety {
        Some(p) => Some((
            p.clone(),
            fsio::read_text(p, "safety config", fsio::limit::CONFIG_BYTES)?,
        )),
        None => None,
    };
    let flags = RunFlags {
        iface: a.iface.clone(),
        scenario: a.scenario.clone(),
        period_ms: a.period_ms,
        start: a.start,
        seed: a.seed,
        calibration: a.calibration.clone(),
        no_correction: a.no_correction,
        controller: args.controller,
        safety,
        auto_start: args.auto_start,
        link_timeout_s: args.link_timeout_s,
        command_key: args.command_key.clone(),
        state_dir: args.state_dir.clone(),
    };
    let cwd = std::env::current_dir().context("cannot read the working directory")?;
    Ok(flags.overrides(&cwd)?)
}

pub fn run_on_can(args: RunArgs) -> Result<()> {
    let overrides = run_overrides(&args)?;
    let cfg = match &args.config {
        Some(path) => DeployConfig::load(path, &overrides)?,
        None => DeployConfig::from_overrides(&overrides)?,
    };
    let a = &args.mission;
    let run = RunConfig {
        deadline_fraction: cfg.controller.deadline_fraction,
        exit_on_done: a.exit_on_done,
        max_duration: a
            .max_duration_s
            .map(|s| seconds("--max-duration-s", s))
            .transpose()?,
        link: cfg.link(),
    };
    let hang_after = args
        .inject_hang_after_s
        .map(|s| seconds("--inject-hang-after-s", s))
        .transpose()?;
    let reload = args.config.clone().map(|p| (p, overrides.clone()));
    let service = Service::systemd(&cfg, reload, a.time_scale, hang_after);
    let codec = cfg.codec()?;
    let auth = command_auth(&cfg)?;
    let mut recipe = cfg.recipe(a.time_scale);
    recipe.command_auth = auth
        .as_ref()
        .map(|a| benthic::node::recipe::RecipeAuth::of(&a.verifier));
    let mission_state = benthic::runtime::mission_keeper::MissionKeeper::open(
        Path::new(&cfg.security.state_dir),
        &cfg.mission.route_id(&cfg.calibration),
    );
    recipe.mission = mission_state
        .as_ref()
        .map(|(_, saved)| benthic::node::recipe::RecipeMission::of(saved.as_ref()));
    let mut tee = record_cli::recorders(
        &a.record,
        args.candump
            .as_ref()
            .map(|p| (p, cfg.can.iface.as_str(), a.time_scale)),
        &recipe,
        Node::Supervisor,
        obstacles(&cfg.mission),
    )?;
    let summary = run_supervisor_with(
        RunOptions {
            iface: cfg.can.iface.clone(),
            mission: cfg.mission.clone(),
            controller: cfg.controller.kind,
            correction: cfg.controller.correction,
            calibration: cfg.calibration.clone(),
            safety: cfg.safety.clone(),
            time_scale: a.time_scale,
            run,
            faults: fault_specs(&args.faults, true)?,
            command_auth: auth,
            mission_state,
        },
        codec,
        service,
        &mut tee,
    )?;
    let v = record_cli::with_record(serde_json::to_value(&summary)?, &mut tee)?;
    println!("{v}");
    Ok(())
}

/// The key file `run` uses: the config's (or --command-key), else the systemd credential
/// `command-key` when the unit passes one (`LoadCredential=command-key:…`).
fn command_key_path(cfg: &DeployConfig) -> Option<PathBuf> {
    cfg.security
        .command_key
        .as_ref()
        .map(PathBuf::from)
        .or_else(|| {
            let dir = std::env::var_os("CREDENTIALS_DIRECTORY")?;
            let p = PathBuf::from(dir).join("command-key");
            p.exists().then_some(p)
        })
}

/// The key ring and the verifier built from the persisted freshness (`None` without a key).
fn command_auth(cfg: &DeployConfig) -> Result<Option<benthic::runtime::freshness::OpenedAuth>> {
    use benthic::runtime::freshness::{CommandAuth, FreshnessKeeper};
    let Some(path) = command_key_path(cfg) else {
        return Ok(None);
    };
    let ring = benthic::auth::load_key_ring(&path)?;
    let state_path = PathBuf::from(&cfg.security.state_dir).join(benthic::auth::RECEIVER_FILE);
    Ok(Some(FreshnessKeeper::open(CommandAuth {
        ring,
        state_path,
    })?))
}
