//! The mission state file of `benthic run` (`<state_dir>/mission-state.json`): read at the
//! start (this mission's saved progress, or nothing when the file is for another route), then
//! written atomically by a thread of its own twice a second of run clock and on every change of
//! mode or e-stop latch, so that after a crash, a watchdog kill or a power cycle the supervisor
//! knows where the mission stood (`supervisor/resume.rs`, docs/reliability.md).

use crate::fsio::{self, FsError, Replace};
use crate::runtime::state_writer::{SharedCounts, StateWriter};
use crate::safety::Mode;
use crate::supervisor::Supervisor;
use crate::supervisor::resume::{MissionSnapshot, SNAPSHOT_VERSION, SavedMission};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The file name in the state directory (the unit's `StateDirectory=`).
pub const MISSION_FILE: &str = "mission-state.json";

/// Longest run-clock time between two writes (half of the "once a second" the state promises,
/// so that a tick arriving late still keeps it).
pub const WRITE_INTERVAL: Duration = Duration::from_millis(500);

const WRITE_FAILED: &str =
    "mission state not persisted: after a restart the mission cannot resume from here";

/// A snapshot that could not be written.
#[derive(Debug, thiserror::Error)]
pub enum MissionStateError {
    #[error(transparent)]
    Fs(#[from] FsError),
    #[error("mission state {path} cannot be encoded: {message}")]
    Encode { path: PathBuf, message: String },
}

/// The state file's part of the run summary.
#[derive(Debug, Clone, Default, Serialize)]
pub struct MissionStateStats {
    pub path: String,
    pub writes: u64,
    pub write_errors: u64,
}

/// What the state file at `path` holds for the mission `route_id`: `None` when there is no file
/// or it is another route's (that one is replaced at the first write); a file that cannot be
/// used is said so, since its mission cannot be resumed.
pub fn load(path: &Path, route_id: &str) -> Option<SavedMission> {
    if std::fs::symlink_metadata(path).is_err() {
        return None;
    }
    let text = match fsio::read_text(path, "mission state", 1 << 20) {
        Ok(t) => t,
        Err(e) => return Some(SavedMission::Unusable(e.to_string())),
    };
    let s: MissionSnapshot = match serde_json::from_str(&text) {
        Ok(s) => s,
        Err(e) => {
            return Some(SavedMission::Unusable(format!(
                "{} is damaged: {e}",
                path.display()
            )));
        }
    };
    if s.version != SNAPSHOT_VERSION {
        return Some(SavedMission::Unusable(format!(
            "{} has version {}; this benthic reads version {SNAPSHOT_VERSION}",
            path.display(),
            s.version
        )));
    }
    if s.route_id != route_id {
        tracing::warn!(
            saved = %s.route_id,
            now = %route_id,
            path = %path.display(),
            "the saved mission is another route's (route, terrain or calibration changed): starting this one new"
        );
        return None;
    }
    let bad_progress = !(s.progress_m.is_finite()
        && s.route_length_m.is_finite()
        && (0.0..=s.route_length_m + 1e-6).contains(&s.progress_m));
    if bad_progress {
        return Some(SavedMission::Unusable(format!(
            "{}: progress_m = {} is outside the route (0..={} m)",
            path.display(),
            s.progress_m,
            s.route_length_m
        )));
    }
    Some(SavedMission::Snapshot(s))
}

/// Writes `s` atomically (synced before the rename: a crash leaves the old or the new one).
pub fn save(path: &Path, s: &MissionSnapshot) -> Result<(), MissionStateError> {
    let text = serde_json::to_string_pretty(s).map_err(|e| MissionStateError::Encode {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    fsio::write_atomic(path, text.as_bytes(), Replace::Allowed)?;
    Ok(())
}

/// Keeps the state file up to date with the supervisor's mission.
#[derive(Debug)]
pub struct MissionKeeper {
    path: PathBuf,
    counts: SharedCounts,
    writer: Option<StateWriter<MissionSnapshot>>,
    /// Run clock, mode and e-stop latch of the last snapshot sent.
    last: Option<(Duration, Mode, bool)>,
}

impl MissionKeeper {
    /// The keeper of `<state_dir>/mission-state.json` (the directory is created if needed) and
    /// what the file holds for `route_id`; `None`, said in the log, when the directory cannot
    /// be made (a run outside its service, without the rights to the default one).
    pub fn open(state_dir: &Path, route_id: &str) -> Option<(Self, Option<SavedMission>)> {
        let path = state_dir.join(MISSION_FILE);
        if let Err(e) = std::fs::create_dir_all(state_dir) {
            tracing::warn!(
                dir = %state_dir.display(),
                error = %e,
                "no state directory: mission progress is not kept (a restart starts the mission new)"
            );
            return None;
        }
        let saved = load(&path, route_id);
        let counts = SharedCounts::default();
        let (p, c) = (path.clone(), counts.clone());
        let writer = StateWriter::spawn("benthic-mission", move |s: &MissionSnapshot| {
            c.record(save(&p, s), WRITE_FAILED);
        })
        .map_err(|e| tracing::error!(error = %e, "no mission-state writer thread: the tick writes the state itself"))
        .ok();
        Some((
            Self {
                path,
                counts,
                writer,
                last: None,
            },
            saved,
        ))
    }

    /// After a tick at `now`: a snapshot when one is due (the first, a mode or latch change,
    /// or [`WRITE_INTERVAL`] since the last).
    pub fn after_tick(&mut self, now: Duration, sup: &Supervisor) {
        // Decided before the snapshot is built: most ticks write nothing.
        let (mode, estop) = (sup.mode(), sup.estop_latched());
        let due = self.last.is_none_or(|(t, m, e)| {
            m != mode || e != estop || now.saturating_sub(t) >= WRITE_INTERVAL
        });
        if !due {
            return;
        }
        let Some(s) = sup.mission_snapshot(now) else {
            return;
        };
        self.last = Some((now, mode, estop));
        let unsent = match self.writer.as_ref() {
            Some(w) => w.send(s).err(),
            None => Some(s),
        };
        if let Some(s) = unsent {
            self.counts.record(save(&self.path, &s), WRITE_FAILED);
        }
    }

    /// At the end of the run: the last snapshot, written before this returns.
    pub fn finish(&mut self, now: Duration, sup: &Supervisor) {
        self.last = None;
        self.after_tick(now, sup);
        if let Some(mut w) = self.writer.take() {
            w.finish();
        }
    }

    pub fn stats(&self) -> MissionStateStats {
        MissionStateStats {
            path: self.path.display().to_string(),
            writes: self.counts.writes(),
            write_errors: self.counts.errors(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::correction::Calibration;
    use crate::node::mission::{Mission, StartMode};
    use crate::safety::SafetyConfig;
    use crate::scenario::Scenario;
    use crate::supervisor::ControllerChoice;

    fn supervisor() -> (Supervisor, String) {
        let m = Mission::new(
            Scenario::builtin("case1").expect("case1"),
            None,
            StartMode::Rest,
        )
        .expect("mission");
        let cal = Calibration::paper_2024();
        let id = m.route_id(&cal);
        let s = &m.scenario;
        let sup = m
            .supervisor(
                ControllerChoice::MpcKf,
                true,
                &cal,
                &SafetyConfig::unattended(),
                1.0,
            )
            .expect("supervisor")
            .with_mission(id.clone(), s.path.clone(), s.speed_mps, None);
        (sup, id)
    }

    #[test]
    fn written_twice_a_second_and_at_the_end_and_read_back_for_the_same_route_only() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (sup, id) = supervisor();
        let (mut k, saved) = MissionKeeper::open(dir.path(), &id).expect("opens");
        assert_eq!(saved, None, "nothing saved yet");
        for i in 0..=20u64 {
            k.after_tick(Duration::from_millis(100 * i), &sup);
        }
        k.finish(Duration::from_millis(2050), &sup);
        let st = k.stats();
        // due at 0, 0.5, 1, 1.5, 2 s and at the end; a write may absorb one queued behind it
        assert!((1..=6).contains(&st.writes), "{st:?}");
        assert_eq!(st.write_errors, 0);
        let path = dir.path().join(MISSION_FILE);
        let Some(SavedMission::Snapshot(s)) = load(&path, &id) else {
            panic!("not read back");
        };
        assert!((s.clock_s - 2.05).abs() < 1e-9, "{}", s.clock_s);
        assert_eq!((s.mode, s.started), (Mode::Standby, false));
        assert_eq!(s.route_id, id);
        assert_eq!(
            load(&path, "another-route"),
            None,
            "another route's file is not used"
        );
    }

    #[test]
    fn a_file_that_cannot_be_used_says_why() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (sup, id) = supervisor();
        let path = dir.path().join(MISSION_FILE);
        let good = sup.mission_snapshot(Duration::ZERO).expect("snapshot");
        let unusable = |why: &str| {
            let Some(SavedMission::Unusable(w)) = load(&path, &id) else {
                panic!("{why}: usable");
            };
            assert!(w.contains(why), "{w}");
        };
        std::fs::write(&path, "{\"version\": 1, \"route_id\": ").expect("write");
        unusable("is damaged");
        let mut s = good.clone();
        s.version = 2;
        save(&path, &s).expect("save");
        unusable("has version 2");
        let mut s = good.clone();
        s.progress_m = s.route_length_m + 1.0;
        save(&path, &s).expect("save");
        unusable("is outside the route");
        s.progress_m = f64::NAN;
        save(&path, &s).expect("save");
        unusable("is damaged");
        std::fs::remove_file(&path).expect("rm");
        std::fs::create_dir(&path).expect("a directory in its place");
        unusable("not a regular file");
        // a state directory that cannot be made: no keeper, the run goes on without
        let file = dir.path().join("plain");
        std::fs::write(&file, "x").expect("write");
        assert!(MissionKeeper::open(&file.join("sub"), &id).is_none());
    }
}
