//! Supervisor modes and the fail-safe transitions between them (pure: events in, mode out).

use serde::Serialize;

/// Operating mode of the supervisor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Waiting for a first pose (heading and position) before tracking can start.
    Standby,
    /// Following the route with the MPC.
    Tracking,
    /// Controlled stop: setpoints ramp to zero at the wheel acceleration limit.
    Stopping,
    /// Route finished; vehicle held at zero setpoints.
    Done,
    /// Stopped because of a fault; latched until the supervisor is reset.
    Fault,
}

impl Mode {
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Standby => "standby",
            Mode::Tracking => "tracking",
            Mode::Stopping => "stopping",
            Mode::Done => "done",
            Mode::Fault => "fault",
        }
    }
}

/// Why the vehicle is stopping or stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    RouteComplete,
    /// The MPC failed K times in a row (or had no plan to fall back on).
    SolverExhausted,
    /// The pose estimate became non-finite.
    EstimateInvalid,
    /// An obstacle lies on the route and no detour could be planned around it.
    RouteBlocked,
}

/// What the core observed this tick, as far as the mode machine cares.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TickEvents {
    pub pose_available: bool,
    pub route_complete: bool,
    pub solver_exhausted: bool,
    pub estimate_invalid: bool,
    pub route_blocked: bool,
    /// The stop ramp has reached zero setpoints.
    pub at_rest: bool,
}

/// The mode machine. Faults latch; a stop never silently turns back into tracking.
#[derive(Debug, Clone, PartialEq)]
pub struct ModeMachine {
    mode: Mode,
    reason: Option<StopReason>,
}

impl Default for ModeMachine {
    fn default() -> Self {
        Self {
            mode: Mode::Standby,
            reason: None,
        }
    }
}

impl ModeMachine {
    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn reason(&self) -> Option<StopReason> {
        self.reason
    }

    /// Applies this tick's events and returns the mode to act in.
    pub fn update(&mut self, ev: TickEvents) -> Mode {
        let stop = if ev.estimate_invalid {
            Some(StopReason::EstimateInvalid)
        } else if ev.route_blocked {
            Some(StopReason::RouteBlocked)
        } else if ev.solver_exhausted {
            Some(StopReason::SolverExhausted)
        } else if ev.route_complete {
            Some(StopReason::RouteComplete)
        } else {
            None
        };
        self.mode = match (self.mode, stop) {
            (Mode::Fault, _) => Mode::Fault,
            (Mode::Standby, _) if !ev.pose_available => Mode::Standby,
            (Mode::Tracking | Mode::Standby, Some(r)) => {
                self.reason = Some(r);
                Mode::Stopping
            }
            (Mode::Standby, None) => Mode::Tracking,
            (Mode::Tracking, None) => Mode::Tracking,
            (Mode::Stopping, _) if ev.at_rest => match self.reason {
                Some(StopReason::RouteComplete) => Mode::Done,
                _ => Mode::Fault,
            },
            (Mode::Stopping, _) => Mode::Stopping,
            (Mode::Done, _) => Mode::Done,
        };
        self.mode
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standby_until_pose_then_tracking() {
        let mut m = ModeMachine::default();
        assert_eq!(m.update(TickEvents::default()), Mode::Standby);
        let ok = TickEvents {
            pose_available: true,
            ..Default::default()
        };
        assert_eq!(m.update(ok), Mode::Tracking);
        assert_eq!(m.update(ok), Mode::Tracking);
    }

    #[test]
    fn solver_exhaustion_stops_and_latches_fault() {
        let mut m = ModeMachine::default();
        let ok = TickEvents {
            pose_available: true,
            ..Default::default()
        };
        m.update(ok);
        let bad = TickEvents {
            solver_exhausted: true,
            ..ok
        };
        assert_eq!(m.update(bad), Mode::Stopping);
        assert_eq!(m.reason(), Some(StopReason::SolverExhausted));
        // A good solve while stopping does not resume tracking.
        assert_eq!(m.update(ok), Mode::Stopping);
        let rest = TickEvents {
            at_rest: true,
            ..ok
        };
        assert_eq!(m.update(rest), Mode::Fault);
        assert_eq!(m.update(ok), Mode::Fault);
    }

    #[test]
    fn route_completion_ends_in_done() {
        let mut m = ModeMachine::default();
        let ok = TickEvents {
            pose_available: true,
            ..Default::default()
        };
        m.update(ok);
        let end = TickEvents {
            route_complete: true,
            ..ok
        };
        assert_eq!(m.update(end), Mode::Stopping);
        assert_eq!(
            m.update(TickEvents {
                at_rest: true,
                ..end
            }),
            Mode::Done
        );
    }
}
