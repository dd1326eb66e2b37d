//! The CAN runtime: `benthic run` (the supervisor core driven by SocketCAN and a fixed-rate tick)
//! and `benthic vehicle-sim` (the truth model as a CAN node), both on tokio's current-thread
//! runtime with an injected, optionally time-scaled clock.
//!
//! Layout: `supervise` (the async loop around `node::core::RuntimeCore`), `simulate` (the
//! async loop around `node::vehicle::VehicleSim`), `socket` + `link` (SocketCAN and the
//! self-healing link), `wall_clock`, `service` (systemd), `freshness` and `mission_keeper`
//! (the command and mission state files, written by `state_writer` threads), `replay_onto` (a log played onto an interface), `stats`. Only tokio,
//! sockets, threads and the wall clock live here; the blocking entry points are what `main.rs`
//! calls.

pub mod freshness;
pub mod histogram;
pub mod link;
pub mod mission_keeper;
pub mod replay_onto;
pub mod service;
pub mod simulate;
pub mod socket;
pub mod state_writer;
pub mod stats;
pub mod supervise;
pub mod tick_profile;
pub mod wall_clock;

use crate::correction::Calibration;
use crate::node::mission::{Mission, MissionError, check_time_scale};
use crate::node::vehicle::{VehicleConfig, VehicleSim};
use crate::runtime::link::Link;
use crate::runtime::socket::SocketCanOpener;
use crate::safety::SafetyConfig;
use crate::sim::SimError;
use crate::supervisor::ControllerChoice;
use crate::wire::dbc::{Codec, DbcError};
use simulate::{SimulateConfig, VehicleSummary};
use supervise::{RunConfig, RunSummary};
use thiserror::Error;
use wall_clock::ScaledClock;

#[derive(Debug, Error)]
pub enum RuntimeError {
    #[error(transparent)]
    Mission(#[from] MissionError),
    #[error(transparent)]
    Dbc(#[from] DbcError),
    #[error("vehicle-sim: {0}")]
    Sim(#[from] SimError),
    #[error("cannot start the async runtime: {0}")]
    Tokio(#[source] std::io::Error),
    #[error(transparent)]
    Iface(#[from] crate::wire::bus::InvalidIface),
}

/// Everything `benthic run` needs.
#[derive(Debug)]
pub struct RunOptions {
    pub iface: String,
    pub mission: Mission,
    pub controller: ControllerChoice,
    pub correction: bool,
    pub calibration: Calibration,
    pub safety: SafetyConfig,
    pub time_scale: f64,
    pub run: RunConfig,
    /// Fault injection (`--fault solver-fail@…`; test tooling).
    pub faults: Vec<crate::node::inject::FaultSpec>,
    /// The command verifier and its state file; `None`: only EStop is honoured.
    pub command_auth: Option<freshness::OpenedAuth>,
    /// The keeper of the mission's progress (`mission-state.json` in the state directory) and
    /// what the file held at the start; `None`: a restart starts the mission new.
    pub mission_state: Option<(
        mission_keeper::MissionKeeper,
        Option<crate::supervisor::resume::SavedMission>,
    )>,
}

/// Everything `benthic vehicle-sim` needs.
#[derive(Debug, Clone)]
pub struct VehicleOptions {
    pub iface: String,
    pub mission: Mission,
    /// Calibration and correction the supervisor uses: the flying start launches the truth at
    /// the motor setpoints they give for cycle 0.
    pub calibration: Calibration,
    pub correction: bool,
    pub time_scale: f64,
    pub vehicle: VehicleConfig,
    pub simulate: SimulateConfig,
}

pub use crate::wire::bus::check_iface;

/// The ids of the DBC contract: the only ones the kernel hands the runtime's sockets.
pub fn contract_ids(codec: &Codec) -> Vec<u16> {
    codec.messages().iter().map(|m| m.id).collect()
}

fn runtime() -> Result<tokio::runtime::Runtime, RuntimeError> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(RuntimeError::Tokio)
}

/// Resolves on SIGINT or SIGTERM (or never, if the handlers cannot be installed).
pub async fn shutdown_signal() {
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(e) => {
                tracing::warn!(error = %e, "no SIGTERM handler");
                std::future::pending::<()>().await;
            }
        }
    };
    tokio::select! {
        r = tokio::signal::ctrl_c() => {
            if let Err(e) = r {
                tracing::warn!(error = %e, "no SIGINT handler");
                std::future::pending::<()>().await;
            }
        }
        () = term => {}
    }
}

/// `benthic run`: the supervisor on `opts.iface` until done, a signal or the duration limit.
pub fn run_supervisor(opts: RunOptions) -> Result<RunSummary, RuntimeError> {
    run_supervisor_with(
        opts,
        Codec::embedded()?,
        service::Service::none(),
        &mut crate::record::NoRecorder,
    )
}

/// [`run_supervisor`] with a given codec (a configured DBC), the service hooks and a recorder
/// (finished when the loop stops, before STOPPING=1).
pub fn run_supervisor_with(
    opts: RunOptions,
    codec: Codec,
    mut svc: service::Service,
    rec: &mut dyn crate::record::Recorder,
) -> Result<RunSummary, RuntimeError> {
    check_iface(&opts.iface)?;
    check_time_scale(opts.time_scale).map_err(RuntimeError::Mission)?;
    let sup = opts
        .mission
        .supervisor(
            opts.controller,
            opts.correction,
            &opts.calibration,
            &opts.safety,
            opts.time_scale,
        )?
        .with_failing_controller(crate::node::inject::fail_windows(
            &opts.faults,
            opts.mission.period(),
        ));
    let sup = match opts.command_auth {
        Some(auth) => {
            svc = svc.with_freshness(auth.keeper);
            sup.with_command_auth(auth.verifier, codec.command_id())
        }
        None => {
            tracing::warn!(
                "no command key ([security] command_key, --command-key, or the `command-key` \
                 credential): only EStop is honoured, every other surface command is refused"
            );
            sup
        }
    };
    let sup = match opts.mission_state {
        Some((keeper, saved)) => {
            svc = svc.with_mission_keeper(keeper);
            let s = &opts.mission.scenario;
            let id = opts.mission.route_id(&opts.calibration);
            sup.with_mission(id, s.path.clone(), s.speed_mps, saved)
        }
        None => sup,
    };
    let ids = contract_ids(&codec);
    let mut core = crate::node::core::RuntimeCore::new(codec, sup)
        .with_compute_clock(Box::new(wall_clock::MonotonicClock::default()));
    let rt = runtime()?;
    Ok(rt.block_on(async {
        let clock = ScaledClock::new(opts.time_scale);
        let mut link = Link::new(
            SocketCanOpener {
                iface: opts.iface.clone(),
                ids,
            },
            opts.run.link.scaled(opts.time_scale),
        );
        supervise::supervise_with(
            &mut core,
            &mut link,
            &clock,
            &opts.run,
            shutdown_signal(),
            &mut svc,
            rec,
        )
        .await
    }))
}

/// `benthic vehicle-sim`: the truth model on `opts.iface`.
pub fn run_vehicle(opts: VehicleOptions) -> Result<VehicleSummary, RuntimeError> {
    run_vehicle_recorded(opts, &mut crate::record::NoRecorder)
}

/// As [`run_vehicle`], recording into `rec` (finished by the caller).
pub fn run_vehicle_recorded(
    opts: VehicleOptions,
    rec: &mut dyn crate::record::Recorder,
) -> Result<VehicleSummary, RuntimeError> {
    check_iface(&opts.iface)?;
    check_time_scale(opts.time_scale).map_err(RuntimeError::Mission)?;
    let launch = opts
        .mission
        .launch_setpoints(&opts.calibration, opts.correction);
    let codec = Codec::embedded()?;
    let ids = contract_ids(&codec);
    let mut sim = VehicleSim::new(codec, opts.mission, launch, opts.vehicle)?;
    let rt = runtime()?;
    Ok(rt.block_on(async {
        let clock = ScaledClock::new(opts.time_scale);
        let mut link = Link::new(
            SocketCanOpener {
                iface: opts.iface.clone(),
                ids,
            },
            crate::runtime::link::LinkConfig::default().scaled(opts.time_scale),
        );
        simulate::simulate_recorded(
            &mut sim,
            &mut link,
            &clock,
            &opts.simulate,
            shutdown_signal(),
            rec,
        )
        .await
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interface_names_are_checked() {
        for ok in ["can0", "vcan12", "can-bus_1"] {
            assert!(check_iface(ok).is_ok(), "{ok}");
        }
        for bad in ["", "../etc", "a b", "waytoolonginterface0", ".x"] {
            assert!(check_iface(bad).is_err(), "{bad}");
        }
    }
}
