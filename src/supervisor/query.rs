//! What the supervisor lets the runtime, the recorders and the tests read: its mode, route,
//! reference, counters, filter state and configuration. No state changes here.

use super::{CommandCounters, InputCounters, Supervisor, SupervisorConfig, progress};
use crate::route::path::Reference;
use crate::safety::{Mode, StopReason};

impl Supervisor {
    /// Pose-filter covariance over (x, y, heading), row-major; `None` without a filter (raw
    /// pass-through) or before it has a pose. For recordings.
    pub fn estimate_covariance(&self) -> Option<[[f64; 3]; 3]> {
        let p = self.filter.as_ref()?.covariance();
        Some([
            [p[(0, 0)], p[(0, 1)], p[(0, 2)]],
            [p[(1, 0)], p[(1, 1)], p[(1, 2)]],
            [p[(2, 0)], p[(2, 1)], p[(2, 2)]],
        ])
    }

    /// Per-channel counters of the pose filter (heading, INS position, USBL); `None` before it
    /// has started.
    pub fn filter_stats(&self) -> Option<crate::estimate::FilterStats> {
        self.filter.as_ref().map(|f| *f.stats())
    }

    /// The route being followed, when re-planning is on.
    pub fn route(&self) -> Option<&crate::route::path::Path> {
        self.replan.as_ref().map(|r| r.replanner.path())
    }

    /// The command verifier (its freshness reference, for the state file).
    pub fn command_verifier(&self) -> &crate::auth::Verifier {
        self.gate.verifier()
    }

    pub fn command_counters(&self) -> CommandCounters {
        self.gate.counters()
    }

    pub fn estop_latched(&self) -> bool {
        self.modes.estop_latched()
    }

    /// Route cycle of the last tick.
    pub fn cycle(&self) -> usize {
        self.clock.cycle()
    }

    /// What the progress governor held back so far (`supervisor/progress.rs`).
    pub fn progress_stats(&self) -> progress::ProgressStats {
        self.clock.stats()
    }

    pub fn stop_reason(&self) -> Option<StopReason> {
        self.modes.reason()
    }

    pub fn counters(&self) -> InputCounters {
        self.counters
    }

    pub fn mode(&self) -> Mode {
        self.modes.mode()
    }

    pub fn reference(&self) -> &Reference {
        &self.reference
    }

    pub fn config(&self) -> &SupervisorConfig {
        &self.cfg
    }
}
