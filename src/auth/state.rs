//! The persisted freshness of the command path: a small JSON file in the state directory that
//! holds a reservation ceiling, so that after a restart nothing at or below it is accepted
//! (receiver) or sent again (sender), and the keys a rollover retired.

use super::KeyId;
use crate::fsio::{self, FsError, Replace};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// How far past the last used freshness value a persisted ceiling reaches: one write per this
/// many commands (3.2 s at 10 Hz), and after a restart up to this many of the honest sender's
/// next commands may be refused while it passes the ceiling.
pub const RESERVE_STEP: u64 = 32;

/// The file name in the state directory (the unit's `StateDirectory=`).
pub const RECEIVER_FILE: &str = "command-freshness.json";

/// Persisted state of one end of the command path.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FreshnessState {
    /// No freshness value above this was accepted (receiver) or sent (sender).
    pub ceiling: u64,
    /// Keys retired by a rollover: never accepted again as `previous`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub retired: Vec<KeyId>,
}

impl FreshnessState {
    /// The ceiling to persist once `last` has been used: `None` while the persisted one still
    /// reaches far enough (more than half a step ahead).
    pub fn extend_for(&self, last: u64) -> Option<u64> {
        (last.saturating_add(RESERVE_STEP / 2) > self.ceiling)
            .then(|| last.saturating_add(RESERVE_STEP))
    }
}

/// A state file that cannot be read or written.
#[derive(Debug, thiserror::Error)]
pub enum StateError {
    #[error(transparent)]
    Fs(#[from] FsError),
    #[error(
        "freshness state {path} is damaged: {message} (remove it only if no captured command can be replayed: docs/security.md)"
    )]
    Damaged { path: PathBuf, message: String },
}

/// The state at `path`; `Ok(None)` when there is none yet (a first start).
pub fn load_state(path: &Path) -> Result<Option<FreshnessState>, StateError> {
    if std::fs::symlink_metadata(path).is_err() {
        return Ok(None);
    }
    let text = fsio::read_text(path, "freshness state", 64 << 10)?;
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| StateError::Damaged {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
}

/// Writes `state` atomically (synced before the rename: a crash leaves the old or the new one).
pub fn save_state(path: &Path, state: &FreshnessState) -> Result<(), StateError> {
    let text = serde_json::to_string(state).map_err(|e| StateError::Damaged {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    fsio::write_atomic(path, text.as_bytes(), Replace::Allowed)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ceiling_is_extended_half_a_step_ahead_and_survives_a_round_trip() {
        let s = FreshnessState {
            ceiling: 100,
            retired: vec![KeyId(0xdead_beef)],
        };
        assert_eq!(
            s.extend_for(84),
            None,
            "16 short of the ceiling: still far enough"
        );
        assert_eq!(s.extend_for(85), Some(85 + RESERVE_STEP));
        assert_eq!(s.extend_for(u64::MAX), Some(u64::MAX));
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join(RECEIVER_FILE);
        assert_eq!(load_state(&p).expect("none yet"), None);
        save_state(&p, &s).expect("saves");
        assert_eq!(load_state(&p).expect("loads"), Some(s));
        std::fs::write(&p, "{\"ceiling\": -1}").expect("write");
        let e = load_state(&p).expect_err("damaged");
        assert!(e.to_string().contains("is damaged"), "{e}");
    }
}
