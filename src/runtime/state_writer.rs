//! A thread that writes a state file off the control tick: an fsync can take tens of
//! milliseconds on flash, a tick has a period. States queued while a write runs collapse into
//! the newest one (only the latest state matters); writes and failures are counted, and a
//! failure is logged at powers of two.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;

/// Writes done and failed.
#[derive(Debug, Default)]
pub struct WriteCounts {
    writes: AtomicU64,
    errors: AtomicU64,
}

impl WriteCounts {
    pub fn writes(&self) -> u64 {
        self.writes.load(Ordering::Relaxed)
    }

    pub fn errors(&self) -> u64 {
        self.errors.load(Ordering::Relaxed)
    }

    /// Counts the outcome of one write; `what` says what a failure costs, in the log.
    pub fn record<E: std::fmt::Display>(&self, outcome: Result<(), E>, what: &'static str) {
        match outcome {
            Ok(()) => {
                self.writes.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => {
                let n = self.errors.fetch_add(1, Ordering::Relaxed) + 1;
                if crate::ratelimit::power_of_two_due(n) {
                    tracing::error!(error = %e, failures = n, "{what}");
                }
            }
        }
    }
}

/// The writer thread of one state file.
#[derive(Debug)]
pub struct StateWriter<T: Send + 'static> {
    tx: Option<mpsc::Sender<T>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl<T: Send + 'static> StateWriter<T> {
    /// Starts the thread `name`, which hands each newest state to `write`.
    pub fn spawn(name: &str, mut write: impl FnMut(&T) + Send + 'static) -> std::io::Result<Self> {
        let (tx, rx) = mpsc::channel::<T>();
        let thread = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || {
                while let Ok(mut s) = rx.recv() {
                    while let Ok(newer) = rx.try_recv() {
                        s = newer;
                    }
                    write(&s);
                }
            })?;
        Ok(Self {
            tx: Some(tx),
            thread: Some(thread),
        })
    }

    /// Queues `state`; gives it back when the thread is gone (the caller then writes itself).
    pub fn send(&self, state: T) -> Result<(), T> {
        match &self.tx {
            Some(tx) => tx.send(state).map_err(|e| e.0),
            None => Err(state),
        }
    }

    /// Waits until everything sent is written; later sends are refused.
    pub fn finish(&mut self) {
        drop(self.tx.take());
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl<T: Send + 'static> Drop for StateWriter<T> {
    fn drop(&mut self) {
        self.finish();
    }
}

/// Counts shared between a keeper and its writer thread.
pub type SharedCounts = Arc<WriteCounts>;
