//! The supervisor's watchdogs (sensor, position-fix and surface-link silence, on the times passed
//! into `step`) and its gate for surface commands (authentication, freshness, age).

use crate::auth::{Refusal, Verdict, Verifier};
use crate::inputs::ModeRequest;
use crate::inputs::SurfaceCommand;
use crate::inputs::Track;
use crate::safety::{CommandEvents, SafetyConfig};
use serde::Serialize;
use std::time::Duration;

/// A surface command stamped with its arrival time (DLC and ranges checked by the codec; the
/// MAC and freshness by the supervisor's gate).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StampedCommand {
    pub received_at: Duration,
    pub command: SurfaceCommand,
}

/// What the supervisor did with surface commands.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct CommandCounters {
    /// Authentic, fresh and young enough: acted on.
    pub accepted: u64,
    /// Refused: no command key is configured.
    pub no_key: u64,
    /// Refused: the MAC does not verify (forged, corrupted, another key).
    pub bad_mac: u64,
    /// Refused: authentic but not newer than the last accepted (replayed or delayed).
    pub replayed: u64,
    /// Older than `command_max_age_s` when its tick came.
    pub too_old: u64,
    /// EStops honoured, authenticated or not.
    pub estops: u64,
    /// Of `estops`: honoured although refused (or undecodable).
    pub estops_unauthenticated: u64,
    pub link_losses: u64,
}

impl CommandCounters {
    /// Commands refused by the authentication.
    pub fn refused(&self) -> u64 {
        self.no_key + self.bad_mac + self.replayed
    }
}

/// Ages of the watched inputs at one tick, as booleans for the mode machine.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct WatchStatus {
    pub encoders_seen: bool,
    pub attitude_seen: bool,
    pub encoder_timeout: bool,
    pub ins_timeout: bool,
    pub position_lost: bool,
    pub link_lost: bool,
}

fn secs(s: f64) -> Duration {
    Duration::from_secs_f64(s.max(0.0))
}

pub(crate) struct Watchdogs {
    encoder_timeout: Duration,
    ins_timeout: Duration,
    dead_reckoning: Duration,
    link_timeout: Option<Duration>,
    /// First tick: inputs never seen are aged from here.
    epoch: Option<Duration>,
    encoder: [Option<Duration>; 2],
    attitude: Option<Duration>,
    fix: Option<Duration>,
    command: Option<Duration>,
    link_lost: bool,
}

impl Watchdogs {
    pub fn new(cfg: &SafetyConfig) -> Self {
        Self {
            encoder_timeout: secs(cfg.encoder_timeout_s),
            ins_timeout: secs(cfg.ins_timeout_s),
            dead_reckoning: secs(cfg.dead_reckoning_s),
            link_timeout: (cfg.link_timeout_s > 0.0).then(|| secs(cfg.link_timeout_s)),
            epoch: None,
            encoder: [None; 2],
            attitude: None,
            fix: None,
            command: None,
            link_lost: false,
        }
    }

    /// New timeouts (a reload); what was seen when is kept, so no watchdog restarts.
    pub fn retune(&mut self, cfg: &SafetyConfig) {
        self.encoder_timeout = secs(cfg.encoder_timeout_s);
        self.ins_timeout = secs(cfg.ins_timeout_s);
        self.dead_reckoning = secs(cfg.dead_reckoning_s);
        self.link_timeout = (cfg.link_timeout_s > 0.0).then(|| secs(cfg.link_timeout_s));
    }

    /// Both encoders, the INS attitude and a position fix have been seen.
    pub fn complete(&self) -> bool {
        self.encoder.iter().all(Option::is_some) && self.attitude.is_some() && self.fix.is_some()
    }

    pub fn saw_encoder(&mut self, track: Track, t: Duration) {
        let i = match track {
            Track::Left => 0,
            Track::Right => 1,
        };
        self.encoder[i] = Some(t);
    }

    pub fn saw_attitude(&mut self, t: Duration) {
        self.attitude = Some(t);
    }

    pub fn saw_fix(&mut self, t: Duration) {
        self.fix = Some(t);
    }

    pub fn saw_command(&mut self, t: Duration) {
        self.command = Some(t);
    }

    /// Evaluates every watchdog at `now`. `link_lost` is true on the tick the link is first
    /// found lost and stays true until a command is accepted again.
    pub fn check(&mut self, now: Duration) -> (WatchStatus, bool) {
        let epoch = *self.epoch.get_or_insert(now);
        let stale = |seen: Option<Duration>, limit: Duration| {
            now.saturating_sub(seen.unwrap_or(epoch)) > limit
        };
        let link_now = self
            .link_timeout
            .is_some_and(|limit| stale(self.command, limit));
        let newly_lost = link_now && !self.link_lost;
        if newly_lost {
            tracing::warn!(
                last_command = ?self.command,
                "surface link lost: finishing the segment, then holding"
            );
        } else if self.link_lost && !link_now {
            tracing::warn!("surface link restored");
        }
        self.link_lost = link_now;
        let status = WatchStatus {
            encoders_seen: self.encoder.iter().all(Option::is_some),
            attitude_seen: self.attitude.is_some(),
            encoder_timeout: self.encoder.iter().any(|e| stale(*e, self.encoder_timeout)),
            ins_timeout: stale(self.attitude, self.ins_timeout),
            position_lost: stale(self.fix, self.dead_reckoning),
            link_lost: link_now,
        };
        (status, newly_lost)
    }
}

/// Authentication and age check of surface commands, folding the accepted ones of a tick.
/// An EStop is honoured whatever its MAC or freshness (a forged stop is a nuisance, a refused
/// one a disaster); everything else needs an authentic, fresh command.
pub(crate) struct CommandGate {
    verifier: Verifier,
    /// The identifier the MAC covers (the contract's SurfaceCommand id).
    command_id: u16,
    max_age: Duration,
    counters: CommandCounters,
}

impl CommandGate {
    pub fn new(cfg: &SafetyConfig) -> Self {
        Self {
            verifier: Verifier::without_key(),
            command_id: 0x010,
            max_age: secs(cfg.command_max_age_s),
            counters: CommandCounters::default(),
        }
    }

    /// Replaces the verifier (a key ring and the persisted freshness).
    pub fn set_verifier(&mut self, verifier: Verifier, command_id: u16) {
        self.verifier = verifier;
        self.command_id = command_id;
    }

    pub fn verifier(&self) -> &Verifier {
        &self.verifier
    }

    pub fn counters(&self) -> CommandCounters {
        self.counters
    }

    /// A new `command_max_age_s` (a reload); the freshness reference is kept.
    pub fn set_max_age(&mut self, cfg: &SafetyConfig) {
        self.max_age = secs(cfg.command_max_age_s);
    }

    /// Counts a link loss. The freshness reference is kept: a restarted surface sender
    /// resumes above its own persisted reservation, so nothing needs resetting.
    pub fn link_lost(&mut self) {
        self.counters.link_losses += 1;
    }

    fn refused(&mut self, r: Refusal, estop: bool) {
        let c = &mut self.counters;
        match r {
            Refusal::NoKey => c.no_key += 1,
            Refusal::BadMac => c.bad_mac += 1,
            Refusal::Replayed { .. } => c.replayed += 1,
        }
        let refused = c.no_key + c.bad_mac + c.replayed;
        if crate::ratelimit::power_of_two_due(refused) {
            tracing::warn!(
                reason = %r,
                estop_honoured = estop,
                refused,
                "surface command refused"
            );
        }
    }

    /// Checks `commands` in arrival order; the accepted ones refresh the link watchdog.
    pub fn fold(
        &mut self,
        now: Duration,
        commands: &[StampedCommand],
        watch: &mut Watchdogs,
    ) -> CommandEvents {
        let mut ev = CommandEvents::default();
        for c in commands {
            let cmd = c.command;
            if cmd.estop {
                self.counters.estops += 1;
                ev.estop = true;
            }
            if let Verdict::Refused(r) = self.verifier.check(self.command_id, &cmd.authenticated())
            {
                if cmd.estop {
                    self.counters.estops_unauthenticated += 1;
                }
                self.refused(r, cmd.estop);
                continue;
            }
            let age = now.saturating_sub(c.received_at);
            if age > self.max_age {
                self.counters.too_old += 1;
                tracing::warn!(age_s = age.as_secs_f64(), "stale surface command rejected");
                continue;
            }
            self.counters.accepted += 1;
            watch.saw_command(c.received_at);
            if cmd.clear_estop && !cmd.estop {
                ev.clear_estop = true;
            }
            if cmd.mode_request != ModeRequest::None {
                ev.request = Some(cmd.mode_request);
            }
        }
        ev
    }

    /// Counts an EStop on the command id that could not be decoded (wrong length,
    /// out-of-range signal); the caller honours it.
    pub fn undecodable_estop(&mut self) {
        self.counters.estops += 1;
        self.counters.estops_unauthenticated += 1;
        tracing::warn!("undecodable surface command with EStop asserted: honoured");
    }
}

/// The stop cycle for a link loss found at `cycle`: the end of the segment being driven, or
/// `cycle` itself when no segment ends are known.
pub(crate) fn hold_cycle(segment_ends: &[usize], cycle: usize) -> usize {
    segment_ends
        .iter()
        .copied()
        .find(|&e| e >= cycle)
        .unwrap_or(cycle)
}
