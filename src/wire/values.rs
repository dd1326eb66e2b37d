//! Value tables of the CAN contract as Rust types: the status frame's mode and the mapping of
//! the supervisor's mode onto it, the progress frame's resume state; the surface's mode requests (`inputs`) and the fault bits
//! (`safety`) are the core's own types, re-exported here. The DBC's `VAL_` tables must name the
//! same values (checked when a codec is built).

pub use crate::inputs::ModeRequest;
pub use crate::safety::FaultBits;
use crate::safety::Mode;
use crate::supervisor::resume::ResumeStatus;

/// Supervisor mode reported in `SupervisorStatus.Mode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum StatusMode {
    Standby = 0,
    Tracking = 1,
    Avoiding = 2,
    Stopping = 3,
    Done = 4,
    Fault = 5,
}

impl StatusMode {
    pub const ALL: [StatusMode; 6] = [
        Self::Standby,
        Self::Tracking,
        Self::Avoiding,
        Self::Stopping,
        Self::Done,
        Self::Fault,
    ];

    pub fn dbc_name(self) -> &'static str {
        match self {
            Self::Standby => "Standby",
            Self::Tracking => "Tracking",
            Self::Avoiding => "Avoiding",
            Self::Stopping => "Stopping",
            Self::Done => "Done",
            Self::Fault => "Fault",
        }
    }

    pub fn from_raw(raw: i64) -> Option<Self> {
        Self::ALL.into_iter().find(|m| *m as i64 == raw)
    }

    /// The supervisor's mode as the status frame reports it.
    pub fn of(mode: Mode) -> Self {
        match mode {
            Mode::Standby => Self::Standby,
            Mode::Tracking => Self::Tracking,
            Mode::Avoiding => Self::Avoiding,
            Mode::Stopping => Self::Stopping,
            Mode::Done => Self::Done,
            Mode::Fault => Self::Fault,
        }
    }
}

/// Where the mission started from, as `MissionProgress.ResumeState` reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ResumeState {
    Fresh = 0,
    Pending = 1,
    Refused = 2,
    Resumed = 3,
    Restarted = 4,
    Complete = 5,
}

impl ResumeState {
    pub const ALL: [ResumeState; 6] = [
        Self::Fresh,
        Self::Pending,
        Self::Refused,
        Self::Resumed,
        Self::Restarted,
        Self::Complete,
    ];

    pub fn dbc_name(self) -> &'static str {
        match self {
            Self::Fresh => "Fresh",
            Self::Pending => "Pending",
            Self::Refused => "Refused",
            Self::Resumed => "Resumed",
            Self::Restarted => "Restarted",
            Self::Complete => "Complete",
        }
    }

    pub fn from_raw(raw: i64) -> Option<Self> {
        Self::ALL.into_iter().find(|m| *m as i64 == raw)
    }

    /// The supervisor's resume status as the frame reports it.
    pub fn of(status: ResumeStatus) -> Self {
        match status {
            ResumeStatus::Fresh => Self::Fresh,
            ResumeStatus::Pending => Self::Pending,
            ResumeStatus::Refused => Self::Refused,
            ResumeStatus::Resumed => Self::Resumed,
            ResumeStatus::Restarted => Self::Restarted,
            ResumeStatus::Complete => Self::Complete,
        }
    }
}
