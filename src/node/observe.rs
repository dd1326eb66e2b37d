//! What the loops report to: every frame received and sent, every control tick (with what the
//! supervisor produced), the truth model's pose, events and housekeeping. `record` implements it
//! with files (MCAP, candump); the loops themselves know only this trait, so a loop runs the same
//! observed or not.

use crate::model::Pose;
use crate::node::core::Tick;
use crate::supervisor::Supervisor;
use crate::wire::bus::{LinkEvent, TxOutcome};
use crate::wire::frame::RawFrame;
use std::time::Duration;

/// Severity of an [`Observer::event`] (the values are `foxglove.Log`'s levels).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    Info = 2,
    Warning = 3,
    Error = 4,
}

/// The observation hook of the loops. Times are the loop clock's (a recording's own time). An
/// observer never fails the loop.
pub trait Observer {
    /// A frame handed to the node's core, at the time it was given.
    fn rx(&mut self, frame: &RawFrame, at: Duration);
    /// A frame the node sent (handed to the kernel or queued for it).
    fn tx(&mut self, frame: &RawFrame, at: Duration);
    /// A frame the node tried to send that did not reach the bus, and why.
    fn tx_dropped(&mut self, _frame: &RawFrame, _at: Duration, _outcome: TxOutcome) {}
    /// What the link reported besides contract frames: up, down, an error frame, a frame
    /// outside the contract ([`LinkEvent::Frame`] goes to [`Observer::rx`]).
    fn link(&mut self, _at: Duration, _event: &LinkEvent) {}
    /// One control tick at `now`, after `RuntimeCore::tick`.
    fn tick(&mut self, now: Duration, tick: &Tick, sup: &Supervisor);
    /// The truth model's pose (simulations only).
    fn truth(&mut self, _at: Duration, _pose: &Pose) {}
    /// An event for the log channel.
    fn event(&mut self, _at: Duration, _level: Level, _message: &str) {}
    /// Housekeeping (a recorder's flush timer); loops call it regularly.
    fn poll(&mut self, _at: Duration) {}
}

/// Observes nothing.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoObserver;

impl Observer for NoObserver {
    fn rx(&mut self, _: &RawFrame, _: Duration) {}
    fn tx(&mut self, _: &RawFrame, _: Duration) {}
    fn tick(&mut self, _: Duration, _: &Tick, _: &Supervisor) {}
}

/// Reports a frame handed to the link with what became of it: [`Observer::tx`] when it reached
/// the bus (or its queue), [`Observer::tx_dropped`] when it did not.
pub fn record_send(obs: &mut dyn Observer, frame: &RawFrame, at: Duration, outcome: TxOutcome) {
    if outcome.reaches_bus() {
        obs.tx(frame, at);
    } else {
        obs.tx_dropped(frame, at, outcome);
    }
}
