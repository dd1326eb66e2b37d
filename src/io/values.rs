//! Value tables of the CAN contract as Rust types: surface mode requests, supervisor modes and
//! fault bits. The DBC's `VAL_` tables must name the same values (checked when a codec is built).

/// Mode requested by the surface (`SurfaceCommand.ModeRequest`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ModeRequest {
    /// Keep the current mode.
    None = 0,
    Standby = 1,
    Track = 2,
    /// Stop in place; tracking can resume.
    Hold = 3,
    /// Controlled stop that ends the mission.
    Stop = 4,
}

impl ModeRequest {
    pub const ALL: [ModeRequest; 5] = [
        Self::None,
        Self::Standby,
        Self::Track,
        Self::Hold,
        Self::Stop,
    ];

    /// Its name in the DBC value table.
    pub fn dbc_name(self) -> &'static str {
        match self {
            Self::None => "None",
            Self::Standby => "Standby",
            Self::Track => "Track",
            Self::Hold => "Hold",
            Self::Stop => "Stop",
        }
    }

    pub fn from_raw(raw: i64) -> Option<Self> {
        Self::ALL.into_iter().find(|m| *m as i64 == raw)
    }
}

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
}

/// Active faults (`SupervisorStatus.Faults`, 12 bits); each bit is named in the DBC value table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct FaultBits(u16);

impl FaultBits {
    pub const NONE: Self = Self(0);
    pub const ESTOP: Self = Self(1 << 0);
    pub const COMMAND_TIMEOUT: Self = Self(1 << 1);
    pub const ENCODER_TIMEOUT: Self = Self(1 << 2);
    pub const INS_TIMEOUT: Self = Self(1 << 3);
    pub const POSITION_STALE: Self = Self(1 << 4);
    pub const SOLVER_FALLBACK: Self = Self(1 << 5);
    pub const DEVIATION_LIMIT: Self = Self(1 << 6);
    pub const SETPOINT_LIMITED: Self = Self(1 << 7);
    pub const FRAME_REJECTS: Self = Self(1 << 8);
    pub const ESTIMATOR_INCONSISTENT: Self = Self(1 << 9);
    pub const ROUTE_BLOCKED: Self = Self(1 << 10);
    pub const INTERNAL: Self = Self(1 << 11);
    /// Every defined bit; others cannot be encoded.
    pub const ALL: Self = Self(0x0FFF);

    /// The single bits and their DBC value-table names.
    pub const NAMED: [(FaultBits, &'static str); 12] = [
        (Self::ESTOP, "EStop"),
        (Self::COMMAND_TIMEOUT, "CommandTimeout"),
        (Self::ENCODER_TIMEOUT, "EncoderTimeout"),
        (Self::INS_TIMEOUT, "InsTimeout"),
        (Self::POSITION_STALE, "PositionStale"),
        (Self::SOLVER_FALLBACK, "SolverFallback"),
        (Self::DEVIATION_LIMIT, "DeviationLimit"),
        (Self::SETPOINT_LIMITED, "SetpointLimited"),
        (Self::FRAME_REJECTS, "FrameRejects"),
        (Self::ESTIMATOR_INCONSISTENT, "EstimatorInconsistent"),
        (Self::ROUTE_BLOCKED, "RouteBlocked"),
        (Self::INTERNAL, "Internal"),
    ];

    pub const fn from_bits(bits: u16) -> Self {
        Self(bits)
    }
    pub const fn bits(self) -> u16 {
        self.0
    }
    pub const fn contains(self, other: Self) -> bool {
        self.0 & other.0 == other.0
    }
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }
}

impl std::ops::BitOr for FaultBits {
    type Output = Self;
    fn bitor(self, rhs: Self) -> Self {
        Self(self.0 | rhs.0)
    }
}

impl std::ops::BitOrAssign for FaultBits {
    fn bitor_assign(&mut self, rhs: Self) {
        self.0 |= rhs.0;
    }
}
