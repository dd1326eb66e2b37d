//! A self-healing CAN link on top of a [`BusOpener`]: re-opens the bus with exponential back-off
//! after the interface goes down or disappears, keeps a bounded transmit queue (oldest frame
//! dropped first: a newer setpoint supersedes an older one), and counts everything.
//!
//! [`Link::next`] is the only `await` point: it re-opens, flushes the queue and receives. It is
//! cancel-safe (the re-open deadline is stored, not slept), so a control loop can `select!` it
//! against its tick timer.

use crate::runtime::socket::{BusEvent, BusOpener, CanBus, is_link_down, is_tx_overflow};
pub use crate::wire::bus::{ErrorFrame, LinkConfig, LinkEvent, TxOutcome};
use crate::wire::frame::RawFrame;
use serde::Serialize;
use std::collections::VecDeque;
use std::future::Future;
use std::io;
use std::time::Duration;
use tokio::time::Instant;

/// Counters of a [`Link`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct LinkStats {
    pub opens: u64,
    pub open_failures: u64,
    pub downs: u64,
    pub rx_frames: u64,
    pub rx_foreign: u64,
    pub error_frames: u64,
    pub bus_off_events: u64,
    pub restarts: u64,
    pub tx_frames: u64,
    pub tx_queued: u64,
    pub tx_dropped_queue_full: u64,
    pub tx_dropped_link_down: u64,
    pub tx_dropped_no_buffer: u64,
    pub tx_errors: u64,
}

pub struct Link<O: BusOpener> {
    opener: O,
    cfg: LinkConfig,
    bus: Option<O::Bus>,
    reopen_at: Instant,
    backoff: Duration,
    txq: VecDeque<RawFrame>,
    bus_off: bool,
    /// A send found the link down: [`Link::next`] reports [`LinkEvent::Down`] first.
    down_unreported: bool,
    stats: LinkStats,
}

enum Step {
    Rx(io::Result<BusEvent>),
    Sent(io::Result<()>),
}

impl<O: BusOpener> Link<O> {
    /// A link that opens on the first [`Link::next`].
    pub fn new(opener: O, cfg: LinkConfig) -> Self {
        Self {
            opener,
            cfg,
            bus: None,
            reopen_at: Instant::now(),
            backoff: cfg.backoff_min,
            txq: VecDeque::with_capacity(cfg.tx_queue),
            bus_off: false,
            down_unreported: false,
            stats: LinkStats::default(),
        }
    }

    pub fn stats(&self) -> LinkStats {
        self.stats
    }

    pub fn is_up(&self) -> bool {
        self.bus.is_some()
    }

    /// The last error frame said bus-off and no restart has been seen since.
    pub fn is_bus_off(&self) -> bool {
        self.bus_off
    }

    pub fn queued(&self) -> usize {
        self.txq.len()
    }

    pub fn name(&self) -> &str {
        self.opener.name()
    }

    /// Opens now if the link is down (instead of waiting for [`Link::next`]).
    pub fn try_open(&mut self) -> bool {
        if self.bus.is_none() && Instant::now() >= self.reopen_at {
            self.open_once();
        }
        self.bus.is_some()
    }

    fn open_once(&mut self) {
        match self.opener.open() {
            Ok(b) => {
                self.stats.opens += 1;
                if self.stats.opens > 1 {
                    tracing::warn!(iface = self.opener.name(), "CAN link re-opened");
                }
                self.bus = Some(b);
                self.backoff = self.cfg.backoff_min;
                self.bus_off = false;
            }
            Err(e) => {
                self.stats.open_failures += 1;
                if self.stats.open_failures.is_power_of_two() {
                    tracing::warn!(iface = self.opener.name(), error = %e, failures = self.stats.open_failures, "cannot open CAN interface; retrying");
                }
                self.reopen_at = Instant::now() + self.backoff;
                self.backoff = (self.backoff * 2).min(self.cfg.backoff_max);
            }
        }
    }

    fn go_down(&mut self, e: &io::Error) {
        tracing::warn!(iface = self.opener.name(), error = %e, "CAN link down; re-opening with back-off");
        self.bus = None;
        self.stats.downs += 1;
        self.stats.tx_dropped_link_down += self.txq.len() as u64;
        self.txq.clear();
        self.reopen_at = Instant::now() + self.cfg.backoff_min;
        self.backoff = (self.cfg.backoff_min * 2).min(self.cfg.backoff_max);
    }

    fn enqueue(&mut self, f: RawFrame) -> TxOutcome {
        if self.txq.len() >= self.cfg.tx_queue.max(1) {
            self.txq.pop_front();
            self.stats.tx_dropped_queue_full += 1;
        }
        self.stats.tx_queued += 1;
        self.txq.push_back(f);
        TxOutcome::Queued
    }

    fn on_send_error(&mut self, e: io::Error) -> TxOutcome {
        if is_link_down(&e) {
            self.stats.tx_dropped_link_down += 1;
            self.go_down(&e);
            TxOutcome::DroppedLinkDown
        } else if is_tx_overflow(&e) {
            self.stats.tx_dropped_no_buffer += 1;
            if self.stats.tx_dropped_no_buffer.is_power_of_two() {
                tracing::warn!(error = %e, count = self.stats.tx_dropped_no_buffer, "CAN transmit queue full; frame dropped");
            }
            TxOutcome::DroppedNoBuffer
        } else {
            self.stats.tx_errors += 1;
            if crate::ratelimit::power_of_two_due(self.stats.tx_errors) {
                tracing::warn!(error = %e, count = self.stats.tx_errors, "CAN send failed; frame dropped");
            }
            TxOutcome::Failed
        }
    }

    /// Sends without waiting: straight to the socket, or into the bounded queue when its
    /// buffer is full (or frames are already waiting), or dropped (and counted) when the link
    /// is down.
    pub fn send(&mut self, f: RawFrame) -> TxOutcome {
        let Some(bus) = &self.bus else {
            self.stats.tx_dropped_link_down += 1;
            return TxOutcome::DroppedLinkDown;
        };
        if !self.txq.is_empty() {
            return self.enqueue(f);
        }
        match bus.try_send(&f) {
            Ok(()) => {
                self.stats.tx_frames += 1;
                TxOutcome::Sent
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => self.enqueue(f),
            Err(e) => {
                let outcome = self.on_send_error(e);
                self.down_unreported |= outcome == TxOutcome::DroppedLinkDown;
                outcome
            }
        }
    }

    /// Waits for the next event: a frame, an error frame, or the link going down or coming up.
    pub async fn next(&mut self) -> LinkEvent {
        if std::mem::take(&mut self.down_unreported) {
            return LinkEvent::Down;
        }
        loop {
            let Some(bus) = &self.bus else {
                tokio::time::sleep_until(self.reopen_at).await;
                self.open_once();
                if self.bus.is_some() {
                    return LinkEvent::Up;
                }
                continue;
            };
            let step = match self.txq.front() {
                Some(front) => {
                    tokio::select! {
                        r = bus.recv() => Step::Rx(r),
                        r = bus.send(front) => Step::Sent(r),
                    }
                }
                None => Step::Rx(bus.recv().await),
            };
            match step {
                Step::Sent(r) => {
                    self.txq.pop_front();
                    match r {
                        Ok(()) => self.stats.tx_frames += 1,
                        Err(e) => {
                            let down = is_link_down(&e);
                            self.on_send_error(e);
                            if down {
                                return LinkEvent::Down;
                            }
                        }
                    }
                }
                Step::Rx(Ok(BusEvent::Frame { frame, kernel_time })) => {
                    self.stats.rx_frames += 1;
                    return LinkEvent::Frame { frame, kernel_time };
                }
                Step::Rx(Ok(BusEvent::Foreign(f))) => {
                    self.stats.rx_foreign += 1;
                    return LinkEvent::Foreign(f);
                }
                Step::Rx(Ok(BusEvent::Error(ef))) => {
                    self.on_error_frame(ef);
                    return LinkEvent::Error(ef);
                }
                Step::Rx(Err(e)) if e.kind() == io::ErrorKind::Interrupted => {}
                Step::Rx(Err(e)) => {
                    self.go_down(&e);
                    return LinkEvent::Down;
                }
            }
        }
    }

    /// Hands every event that is ready right now (at most `max`) to `f` without waiting, so
    /// a control tick can first take in everything that arrived before it.
    pub fn drain_ready(&mut self, max: usize, mut f: impl FnMut(LinkEvent)) -> usize {
        let mut cx = std::task::Context::from_waker(std::task::Waker::noop());
        let mut n = 0;
        while n < max {
            let fut = std::pin::pin!(self.next());
            match fut.poll(&mut cx) {
                std::task::Poll::Ready(ev) => {
                    n += 1;
                    f(ev);
                }
                std::task::Poll::Pending => break,
            }
        }
        n
    }

    fn on_error_frame(&mut self, ef: ErrorFrame) {
        self.stats.error_frames += 1;
        if ef.bus_off() {
            self.stats.bus_off_events += 1;
            self.bus_off = true;
            // The controller restarts itself if `restart-ms` is set on the interface; if it
            // is not, an operator's `ip link set down/up` shows up here as ENETDOWN + re-open.
            tracing::error!(iface = self.opener.name(), "CAN controller bus-off");
        }
        if ef.restarted() {
            self.stats.restarts += 1;
            self.bus_off = false;
            tracing::warn!(
                iface = self.opener.name(),
                "CAN controller restarted after bus-off"
            );
        }
        if self.stats.error_frames.is_power_of_two() {
            tracing::warn!(
                class = ef.class,
                count = self.stats.error_frames,
                "CAN error frames"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::socket::{FakeOpener, err_class};
    use crate::wire::candump::{FrameKind, LogFrame};

    fn frame(id: u16) -> RawFrame {
        RawFrame::new(id, &[id as u8]).expect("valid")
    }

    #[tokio::test(flavor = "current_thread", start_paused = true)]
    async fn reopens_with_backoff_after_the_interface_goes_down() {
        let (opener, h) = FakeOpener::new();
        let mut link = Link::new(opener, LinkConfig::default());
        assert_eq!(link.next().await, LinkEvent::Up);
        h.inject(frame(0x100));
        assert!(matches!(link.next().await, LinkEvent::Frame { frame: f, .. } if f.id == 0x100));
        h.set_up(false);
        assert_eq!(link.next().await, LinkEvent::Down);
        link.send(frame(0x20));
        assert_eq!(link.stats().tx_dropped_link_down, 1);
        // Down for 1 s: attempts at +20, +40, +80, ... ms, capped at 500 ms.
        let t0 = Instant::now();
        let up = tokio::spawn(async move {
            tokio::time::sleep(Duration::from_secs(1)).await;
            h.set_up(true);
            h
        });
        assert_eq!(link.next().await, LinkEvent::Up);
        let waited = Instant::now() - t0;
        assert!(
            waited >= Duration::from_secs(1) && waited <= Duration::from_millis(1500),
            "{waited:?}"
        );
        let h = up.await.expect("joined");
        let st = link.stats();
        assert_eq!((st.opens, st.downs), (2, 1));
        assert!(st.open_failures >= 4, "{st:?}");
        link.send(frame(0x20));
        assert_eq!(h.take_sent(), vec![frame(0x20)]);
    }

    #[tokio::test(flavor = "current_thread", start_paused = true)]
    async fn a_full_socket_queues_then_flushes_and_drops_the_oldest() {
        let (opener, h) = FakeOpener::new();
        let cfg = LinkConfig {
            tx_queue: 3,
            ..LinkConfig::default()
        };
        let mut link = Link::new(opener, cfg);
        assert!(link.try_open());
        h.set_tx_blocked(true);
        for id in 1..=5 {
            link.send(frame(id));
        }
        assert_eq!(link.queued(), 3);
        assert_eq!(link.stats().tx_dropped_queue_full, 2);
        h.set_tx_blocked(false);
        h.inject(frame(0x100));
        // Flushes while waiting for frames; once idle only the timeout fires.
        let mut got = 0;
        while let Ok(ev) = tokio::time::timeout(Duration::from_secs(1), link.next()).await {
            got += usize::from(matches!(ev, LinkEvent::Frame { .. }));
        }
        assert_eq!((got, link.queued()), (1, 0));
        let sent: Vec<u16> = h.take_sent().iter().map(|f| f.id).collect();
        assert_eq!(sent, vec![3, 4, 5], "oldest dropped, order kept");
    }

    #[tokio::test(flavor = "current_thread", start_paused = true)]
    async fn drain_ready_takes_what_is_queued_without_waiting() {
        let (opener, h) = FakeOpener::new();
        let mut link = Link::new(opener, LinkConfig::default());
        assert!(link.try_open());
        for id in 1..=5 {
            h.inject(frame(id));
        }
        let mut ids = Vec::new();
        let n = link.drain_ready(3, |ev| {
            if let LinkEvent::Frame { frame, .. } = ev {
                ids.push(frame.id);
            }
        });
        assert_eq!((n, ids), (3, vec![1, 2, 3]));
        assert_eq!(link.drain_ready(10, |_| {}), 2);
        assert_eq!(
            link.drain_ready(10, |_| {}),
            0,
            "nothing left: returns at once"
        );
    }

    #[tokio::test(flavor = "current_thread", start_paused = true)]
    async fn error_frames_track_bus_off_and_restart() {
        let (opener, h) = FakeOpener::new();
        let mut link = Link::new(opener, LinkConfig::default());
        assert!(link.try_open());
        h.inject_event(Ok(BusEvent::Error(ErrorFrame {
            class: err_class::BUS_OFF,
            controller: 0,
        })));
        assert!(matches!(link.next().await, LinkEvent::Error(_)));
        assert!(link.is_bus_off());
        h.inject_event(Ok(BusEvent::Error(ErrorFrame {
            class: err_class::RESTARTED,
            controller: 0,
        })));
        link.next().await;
        assert!(!link.is_bus_off());
        let ext = LogFrame {
            id: 0x18FF_0001,
            extended: true,
            kind: FrameKind::Data,
            len: 1,
            data: [7, 0, 0, 0, 0, 0, 0, 0],
        };
        h.inject_event(Ok(BusEvent::Foreign(ext)));
        assert_eq!(link.next().await, LinkEvent::Foreign(ext));
        let st = link.stats();
        assert_eq!(
            (
                st.error_frames,
                st.bus_off_events,
                st.restarts,
                st.rx_foreign
            ),
            (2, 1, 1, 1)
        );
    }

    #[test]
    fn back_off_scales_with_the_time_scale() {
        let c = LinkConfig::default();
        let s = c.scaled(16.0);
        assert_eq!(s.backoff_min, Duration::from_micros(1250));
        assert_eq!(s.backoff_max, Duration::from_micros(31250));
        assert_eq!(s.tx_queue, c.tx_queue);
        assert_eq!(c.scaled(1.0), c);
        assert_eq!(c.scaled(1000.0).backoff_min, Duration::from_millis(1));
        assert_eq!(c.scaled(f64::NAN), c);
        assert_eq!(c.scaled(0.0), c);
        assert_eq!(c.scaled(0.5).backoff_max, Duration::from_secs(1));
    }
}
