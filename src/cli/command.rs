//! The surface side of the authenticated command path: `benthic command` (signs and sends
//! surface commands, keeping its own freshness reservation on disk) and `benthic keygen`
//! (new key files, and key rollover). docs/security.md.

use anyhow::{Context, Result, bail};
use benthic::auth::{
    FreshnessState, RESERVE_STEP, Signer, generate_key_file, load_key_ring, load_state, save_state,
};
use benthic::fsio::Replace;
use benthic::runtime::socket::to_can_frame;
use benthic::wire::dbc::Codec;
use benthic::wire::values::ModeRequest;
use socketcan::{CanSocket, Socket};
use std::path::PathBuf;
use std::time::Duration;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Action {
    /// ModeRequest Track: start or resume tracking.
    Track,
    /// ModeRequest Hold: stop in place, can resume.
    Hold,
    /// ModeRequest Stop: controlled stop that ends the mission.
    Stop,
    /// ModeRequest Standby.
    Standby,
    /// ModeRequest Resume: continue a mission from the progress saved before the supervisor
    /// restarted (elsewhere as Track).
    Resume,
    /// ModeRequest Restart: drop the saved progress and start the mission as new, joined from
    /// where the vehicle is (from Standby or Done).
    Restart,
    /// EStop asserted (honoured by the supervisor even unauthenticated).
    Estop,
    /// ClearEStop: release a latched emergency stop.
    ClearEstop,
    /// ModeRequest None: keeps the surface link alive.
    Keepalive,
}

impl Action {
    fn fields(self) -> (ModeRequest, bool, bool) {
        match self {
            Self::Track => (ModeRequest::Track, false, false),
            Self::Hold => (ModeRequest::Hold, false, false),
            Self::Stop => (ModeRequest::Stop, false, false),
            Self::Standby => (ModeRequest::Standby, false, false),
            Self::Resume => (ModeRequest::Resume, false, false),
            Self::Restart => (ModeRequest::Restart, false, false),
            Self::Estop => (ModeRequest::None, true, false),
            Self::ClearEstop => (ModeRequest::None, false, true),
            Self::Keepalive => (ModeRequest::None, false, false),
        }
    }
}

#[derive(clap::Args)]
pub struct CommandArgs {
    /// What to send.
    #[arg(value_enum)]
    action: Action,
    /// CAN interface, e.g. can0 or vcan0.
    #[arg(long)]
    iface: String,
    /// Key file (owner-only; its `current` key signs).
    #[arg(long)]
    key: PathBuf,
    /// The sender's freshness state file (created on first use): freshness values are never
    /// reused, across restarts of this tool included.
    #[arg(long)]
    state: PathBuf,
    /// Frames to send (a surface gateway repeats its command every 100 ms).
    #[arg(long, default_value_t = 1)]
    count: u32,
    /// Interval between the frames, in ms.
    #[arg(long, default_value_t = 100)]
    interval_ms: u64,
    /// Another DBC with benthic's contract (default: the embedded one).
    #[arg(long)]
    dbc: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct KeygenArgs {
    /// The key file to write (mode 0600).
    file: PathBuf,
    /// Keep the file's current key as `previous` (accepted by the vehicle until the first
    /// command under the new one) and generate a new current key.
    #[arg(long)]
    rollover: bool,
    /// Replace an existing file (without --rollover: its key is lost).
    #[arg(long)]
    force: bool,
}

pub fn keygen(args: &KeygenArgs) -> Result<()> {
    let (id, previous) =
        generate_key_file(&args.file, args.rollover, Replace::from_force(args.force))?;
    match previous {
        Some(p) => println!(
            "wrote {}: current key {id}, previous {p} (install it on the vehicle, then switch the surface to it)",
            args.file.display()
        ),
        None => println!("wrote {}: key {id}", args.file.display()),
    }
    Ok(())
}

pub fn command(args: &CommandArgs) -> Result<()> {
    if args.count == 0 || args.count > 100_000 {
        bail!(
            "--count = {} is out of range; allowed 1..=100000",
            args.count
        );
    }
    if args.interval_ms > 60_000 {
        bail!(
            "--interval-ms = {} is out of range; allowed 0..=60000",
            args.interval_ms
        );
    }
    benthic::wire::bus::check_iface(&args.iface)?;
    let codec = match &args.dbc {
        Some(p) => {
            let text = benthic::fsio::read_text(p, "DBC", benthic::fsio::limit::CONFIG_BYTES)?;
            Codec::from_dbc_str(&text, &p.display().to_string())?
        }
        None => Codec::embedded()?,
    };
    let ring = load_key_ring(&args.key)?;
    let mut state: FreshnessState = load_state(&args.state)?.unwrap_or_default();
    let first = state.ceiling.saturating_add(1);
    let last = first.saturating_add(u64::from(args.count) - 1);
    // Reserved on disk before anything is sent: a crash never leads to a value sent twice.
    state.ceiling = last.saturating_add(RESERVE_STEP);
    save_state(&args.state, &state)
        .with_context(|| format!("cannot reserve freshness in {}", args.state.display()))?;
    let sock = CanSocket::open(&args.iface)
        .with_context(|| format!("cannot open CAN interface {}", args.iface))?;
    let (mode, estop, clear) = args.action.fields();
    let mut signer = Signer::new(ring.current.clone(), first);
    for k in 0..args.count {
        if k > 0 {
            std::thread::sleep(Duration::from_millis(args.interval_ms));
        }
        let f = codec.sign_command(mode, estop, clear, &mut signer)?;
        let cf = to_can_frame(&f).context("the command id is not a standard id")?;
        sock.write_frame(&cf)
            .with_context(|| format!("cannot send on {}", args.iface))?;
    }
    println!(
        "{}",
        serde_json::json!({
            "iface": args.iface,
            "action": clap::ValueEnum::to_possible_value(&args.action)
                .map(|v| v.get_name().to_string()),
            "frames": args.count,
            "key": ring.current.id().to_string(),
            "first_freshness": first,
            "last_freshness": last,
        })
    );
    Ok(())
}
