//! Test tooling: a controller wrapper that makes chosen control cycles fail (`benthic run
//! --fault solver-fail@S[+D]`). A failing cycle hands the real controller a non-finite state,
//! so the product's own failure path runs unchanged: the shifted previous plan for up to K
//! cycles, then `Exhausted`, a ramp stop and Fault (`control::mpc`, `Supervisor::run_mpc`).

use super::Supervisor;
use crate::control::{ControlOutput, Controller, Disturbance, ReferenceWindow};
use crate::model::{Pose, WheelSpeeds};

/// Controller cycles (counted from the first `step`) in which every solve fails.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FailWindow {
    pub from_cycle: u64,
    /// `None`: for good.
    pub cycles: Option<u64>,
}

impl FailWindow {
    fn contains(&self, cycle: u64) -> bool {
        cycle >= self.from_cycle && self.cycles.is_none_or(|n| cycle < self.from_cycle + n)
    }
}

struct Failing {
    inner: Box<dyn Controller + Send>,
    windows: Vec<FailWindow>,
    cycle: u64,
    forced: u64,
}

impl Controller for Failing {
    fn name(&self) -> &'static str {
        self.inner.name()
    }

    fn step(&mut self, state: &Pose, u_prev: WheelSpeeds, r: &ReferenceWindow) -> ControlOutput {
        let fail = self.windows.iter().any(|w| w.contains(self.cycle));
        self.cycle += 1;
        if !fail {
            return self.inner.step(state, u_prev, r);
        }
        self.forced += 1;
        if self.forced.is_power_of_two() {
            tracing::warn!(
                forced = self.forced,
                "fault injection: controller cycle forced to fail"
            );
        }
        let broken = Pose::new(f64::NAN, state.y_m, state.heading_rad);
        self.inner.step(&broken, u_prev, r)
    }

    fn reset(&mut self) {
        self.inner.reset();
    }

    fn set_disturbance(&mut self, d: Disturbance) {
        self.inner.set_disturbance(d);
    }
}

impl Supervisor {
    /// Wraps the controller so that the cycles in `windows` fail (fault injection; a reload
    /// that rebuilds the controller drops it).
    pub fn with_failing_controller(mut self, windows: Vec<FailWindow>) -> Self {
        if windows.is_empty() {
            return self;
        }
        let inner = std::mem::replace(&mut self.mpc, Box::new(Placeholder));
        self.mpc = Box::new(Failing {
            inner,
            windows,
            cycle: 0,
            forced: 0,
        });
        self
    }
}

/// Never stepped: only holds the slot while the real controller moves into the wrapper.
struct Placeholder;

impl Controller for Placeholder {
    fn name(&self) -> &'static str {
        "placeholder"
    }

    fn step(&mut self, _: &Pose, u_prev: WheelSpeeds, _: &ReferenceWindow) -> ControlOutput {
        ControlOutput {
            command: u_prev,
            outcome: crate::control::SolveOutcome::Exhausted(
                crate::control::SolveFailure::SetupFailed,
            ),
            iterations: 0,
            solver_time: std::time::Duration::ZERO,
            slack: 0.0,
            consecutive_failures: 0,
            predicted: Vec::new(),
        }
    }

    fn reset(&mut self) {}
}
