//! The command path's persisted freshness for `benthic run`: the supervisor's verifier is
//! built from the state file of the last run, and after each tick the reservation is extended
//! ahead of the last accepted command (and a retired rollover key recorded), so that commands
//! captured before a restart are refused after it (docs/security.md).

use crate::auth::{FreshnessState, KeyRing, StateError, Verifier, load_state, save_state};
use serde::Serialize;
use std::path::PathBuf;

/// What `benthic run` needs to authenticate commands.
#[derive(Debug, Clone)]
pub struct CommandAuth {
    pub ring: KeyRing,
    /// The state file (`<state_dir>/command-freshness.json`).
    pub state_path: PathBuf,
}

/// The freshness part of the run summary.
#[derive(Debug, Clone, Default, Serialize)]
pub struct FreshnessStats {
    pub key: String,
    pub previous_key: Option<String>,
    /// The reservation the run started from (nothing at or below it is accepted).
    pub started_above: u64,
    /// Persisted at the end.
    pub ceiling: u64,
    pub writes: u64,
    pub write_errors: u64,
}

/// A verifier built from the state file, and the keeper that persists it.
#[derive(Debug, Clone)]
pub struct OpenedAuth {
    pub keeper: FreshnessKeeper,
    pub verifier: Verifier,
}

/// Keeps the state file ahead of the verifier.
#[derive(Debug, Clone)]
pub struct FreshnessKeeper {
    path: PathBuf,
    state: FreshnessState,
    stats: FreshnessStats,
}

impl FreshnessKeeper {
    /// Reads the state file (none on a first start) and builds the verifier: freshness above
    /// the persisted ceiling only, and a `previous` key a rollover retired is dropped.
    pub fn open(auth: CommandAuth) -> Result<OpenedAuth, StateError> {
        let state = load_state(&auth.state_path)?.unwrap_or_default();
        let mut ring = auth.ring;
        if let Some(p) = &ring.previous
            && state.retired.contains(&p.id())
        {
            tracing::warn!(
                key = %p.id(),
                "the key file's previous key was retired by an earlier run: not accepted"
            );
            ring.previous = None;
        }
        let stats = FreshnessStats {
            key: ring.current.id().to_string(),
            previous_key: ring.previous.as_ref().map(|k| k.id().to_string()),
            started_above: state.ceiling,
            ceiling: state.ceiling,
            ..FreshnessStats::default()
        };
        tracing::info!(
            key = %stats.key,
            previous = ?stats.previous_key,
            above = state.ceiling,
            state = %auth.state_path.display(),
            "surface commands authenticated"
        );
        let verifier = Verifier::new(ring, state.ceiling);
        Ok(OpenedAuth {
            keeper: Self {
                path: auth.state_path,
                state,
                stats,
            },
            verifier,
        })
    }

    /// After a tick: persists a new ceiling or a retired key when there is one.
    pub fn after_tick(&mut self, v: &Verifier) {
        let mut changed = false;
        if let Some(c) = self.state.extend_for(v.last()) {
            self.state.ceiling = c;
            changed = true;
        }
        if let Some(r) = v.retired()
            && !self.state.retired.contains(&r)
        {
            self.state.retired.push(r);
            changed = true;
        }
        if !changed {
            return;
        }
        match save_state(&self.path, &self.state) {
            Ok(()) => self.stats.writes += 1,
            Err(e) => {
                self.stats.write_errors += 1;
                if crate::ratelimit::power_of_two_due(self.stats.write_errors) {
                    tracing::error!(
                        error = %e,
                        failures = self.stats.write_errors,
                        "command freshness not persisted: after a restart, commands captured now could be replayed"
                    );
                }
            }
        }
        self.stats.ceiling = self.state.ceiling;
    }

    pub fn stats(&self) -> FreshnessStats {
        self.stats.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::auth::{CommandKey, RESERVE_STEP, Signer, Verdict};

    #[test]
    fn a_restart_refuses_what_the_last_run_accepted_and_keeps_retired_keys_out() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join(crate::auth::RECEIVER_FILE);
        let auth = |ring| CommandAuth {
            ring,
            state_path: path.clone(),
        };
        let mut old = Signer::new(CommandKey::from_bytes([1; 16]), 1);
        let mut new = Signer::new(CommandKey::from_bytes([2; 16]), 1000);
        let rollover = KeyRing {
            current: CommandKey::from_bytes([2; 16]),
            previous: Some(CommandKey::from_bytes([1; 16])),
        };
        let OpenedAuth {
            mut keeper,
            verifier: mut v,
        } = FreshnessKeeper::open(auth(rollover.clone())).expect("first");
        let captured: Vec<_> = (0..5).map(|_| old.sign(0x10, 2)).collect();
        for a in &captured {
            assert!(matches!(v.check(0x10, a), Verdict::Authentic { .. }));
            keeper.after_tick(&v);
        }
        assert_eq!(
            keeper.stats().ceiling,
            1 + RESERVE_STEP,
            "extended at the first only"
        );
        assert!(matches!(
            v.check(0x10, &new.sign(0x10, 2)),
            Verdict::Authentic { .. }
        ));
        keeper.after_tick(&v);
        assert_eq!(keeper.stats().writes, 2);
        // restart with the same key file: the old key stays retired, the captured commands
        // are refused, the honest sender goes on
        let mut v2 = FreshnessKeeper::open(auth(rollover))
            .expect("restart")
            .verifier;
        assert!(v2.key_ids().is_some_and(|(_, p)| p.is_none()));
        for a in &captured {
            assert!(matches!(v2.check(0x10, a), Verdict::Refused(_)));
        }
        // a sender that kept running is refused until it passes the reservation: at most
        // RESERVE_STEP of its commands
        let mut refused = 0;
        while !matches!(
            v2.check(0x10, &new.sign(0x10, 2)),
            Verdict::Authentic { .. }
        ) {
            refused += 1;
        }
        assert!(refused <= RESERVE_STEP, "{refused}");
    }
}
