//! The command path's persisted freshness for `benthic run`: the supervisor's verifier is
//! built from the state file of the last run, and after each tick the reservation is extended
//! ahead of the last accepted command (and a retired rollover key recorded), so that commands
//! captured before a restart are refused after it (docs/security.md). The file is written by a
//! thread of its own: an fsync can take tens of milliseconds on flash, a tick has a period.

use crate::auth::{FreshnessState, KeyRing, StateError, Verifier, load_state, save_state};
use crate::runtime::state_writer::{SharedCounts, StateWriter, WriteCounts};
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
#[derive(Debug)]
pub struct OpenedAuth {
    pub keeper: FreshnessKeeper,
    pub verifier: Verifier,
}

const WRITE_FAILED: &str =
    "command freshness not persisted: after a restart, commands captured now could be replayed";

fn write_state(path: &std::path::Path, s: &FreshnessState, counts: &WriteCounts) {
    counts.record(save_state(path, s), WRITE_FAILED);
}

/// Keeps the state file ahead of the verifier.
#[derive(Debug)]
pub struct FreshnessKeeper {
    path: PathBuf,
    state: FreshnessState,
    stats: FreshnessStats,
    counts: SharedCounts,
    /// Started at the first write; `None` after [`Self::finish`] or if it could not start
    /// (then the tick writes itself).
    writer: Option<StateWriter<FreshnessState>>,
    finished: bool,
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
                counts: SharedCounts::default(),
                writer: None,
                finished: false,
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
        self.stats.ceiling = self.state.ceiling;
        if self.writer.is_none() && !self.finished {
            let (path, counts) = (self.path.clone(), self.counts.clone());
            match StateWriter::spawn("benthic-freshness", move |s| {
                write_state(&path, s, &counts);
            }) {
                Ok(w) => self.writer = Some(w),
                Err(e) => {
                    tracing::error!(error = %e, "no freshness writer thread: the tick writes the state itself");
                    self.finished = true;
                }
            }
        }
        let unsent = match self.writer.as_ref() {
            Some(w) => w.send(self.state.clone()).err(),
            None => Some(self.state.clone()),
        };
        if let Some(s) = unsent {
            write_state(&self.path, &s, &self.counts);
        }
    }

    /// At the end of the run: waits for the pending write (the last state is on disk).
    pub fn finish(&mut self) {
        if let Some(mut w) = self.writer.take() {
            w.finish();
        }
        self.finished = true;
    }

    pub fn stats(&self) -> FreshnessStats {
        FreshnessStats {
            writes: self.counts.writes(),
            write_errors: self.counts.errors(),
            ..self.stats.clone()
        }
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
        keeper.finish();
        let st = keeper.stats();
        assert!((1..=2).contains(&st.writes), "{st:?}");
        assert_eq!((st.ceiling, st.write_errors), (1000 + RESERVE_STEP, 0));
        let on_disk = load_state(&path).expect("reads").expect("written");
        assert_eq!(on_disk.ceiling, 1000 + RESERVE_STEP);
        assert_eq!(on_disk.retired, vec![CommandKey::from_bytes([1; 16]).id()]);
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
