//! The CAN bus behind a small [`CanBus`] trait: SocketCAN (`socketcan` crate, tokio) for real
//! interfaces and vcan, and [`FakeBus`] for deterministic tests of the runtime.
//!
//! Receive timestamps: SocketCAN sockets are opened with `SO_TIMESTAMPNS`, so every frame carries
//! the kernel's arrival time (wall clock, `CLOCK_REALTIME`). The runtime converts it onto its own
//! monotonic clock by subtracting the frame's time in the socket queue from "now"; this keeps the
//! arrival order and spacing exact even when the control tick kept the task busy. Where the option
//! is refused (or for the fake bus) the frame has no kernel time and the runtime stamps it with its
//! injected clock when it reads it.
//!
//! Error frames: the socket subscribes to every error class (`CAN_ERR_MASK`); the controller
//! states that matter to the runtime (bus-off, restarted, error passive) are decoded into
//! [`ErrorFrame`]. Interface state: the opener refuses an interface whose `IFF_UP` flag is clear
//! (read from `/sys/class/net/IFACE/flags`, no netlink needed), so a re-open loop waits for the
//! interface instead of binding to a dead one.

pub use crate::wire::bus::{ErrorFrame, err_class};
use crate::wire::candump::{FrameKind, LogFrame};
use crate::wire::frame::RawFrame;
use socketcan::{CanFrame, EmbeddedFrame, Id, SocketOptions, StandardId, tokio::CanSocket};
use std::collections::VecDeque;
use std::future::Future;
use std::io;
use std::sync::{Arc, Mutex};
use std::time::SystemTime;

/// One thing read from the bus.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BusEvent {
    /// A classic data frame with an 11-bit id; `kernel_time` is the kernel's arrival stamp.
    Frame {
        frame: RawFrame,
        kernel_time: Option<SystemTime>,
    },
    Error(ErrorFrame),
    /// A frame benthic's contract cannot carry (29-bit id, remote frame): counted, recorded,
    /// not fed to the core.
    Foreign(LogFrame),
}

/// A CAN bus as the runtime uses it. Methods take `&self` so that a receive and a send can wait
/// at the same time; the futures are cancel-safe (readiness based: nothing is consumed until
/// they complete).
pub trait CanBus {
    fn recv(&self) -> impl Future<Output = io::Result<BusEvent>>;
    /// Non-blocking send; `WouldBlock` when the socket's send buffer is full.
    fn try_send(&self, frame: &RawFrame) -> io::Result<()>;
    /// Waits until the frame is handed to the kernel.
    fn send(&self, frame: &RawFrame) -> impl Future<Output = io::Result<()>>;
}

/// Opens (and re-opens after a failure) a bus.
pub trait BusOpener {
    type Bus: CanBus;
    fn open(&mut self) -> io::Result<Self::Bus>;
    /// Interface name for logs.
    fn name(&self) -> &str;
}

/// `RawFrame` as a SocketCAN frame; `None` only for an id above 0x7FF.
pub fn to_can_frame(f: &RawFrame) -> Option<CanFrame> {
    let id = StandardId::new(f.id)?;
    CanFrame::new(id, f.payload())
}

fn foreign(id: u32, extended: bool, kind: FrameKind, payload: &[u8]) -> LogFrame {
    let mut data = [0u8; 8];
    let n = payload.len().min(8);
    data[..n].copy_from_slice(&payload[..n]);
    LogFrame {
        id,
        extended,
        kind,
        len: n as u8,
        data,
    }
}

/// A SocketCAN frame as a [`BusEvent`].
pub fn from_can_frame(f: &CanFrame, kernel_time: Option<SystemTime>) -> BusEvent {
    match f {
        CanFrame::Data(d) => match d.id() {
            Id::Standard(id) => RawFrame::new(id.as_raw(), d.data()).map_or_else(
                || {
                    BusEvent::Foreign(foreign(
                        u32::from(id.as_raw()),
                        false,
                        FrameKind::Data,
                        d.data(),
                    ))
                },
                |frame| BusEvent::Frame { frame, kernel_time },
            ),
            Id::Extended(id) => {
                BusEvent::Foreign(foreign(id.as_raw(), true, FrameKind::Data, d.data()))
            }
        },
        CanFrame::Remote(r) => {
            let (id, extended) = match r.id() {
                Id::Standard(id) => (u32::from(id.as_raw()), false),
                Id::Extended(id) => (id.as_raw(), true),
            };
            let mut f = foreign(id, extended, FrameKind::Remote, &[]);
            f.len = u8::try_from(r.dlc()).unwrap_or(8).min(8);
            BusEvent::Foreign(f)
        }
        CanFrame::Error(e) => BusEvent::Error(ErrorFrame {
            class: e.error_bits(),
            controller: e.data().get(1).copied().unwrap_or(0),
        }),
    }
}

/// A bound SocketCAN raw socket.
#[derive(Debug)]
pub struct SocketCanBus {
    sock: CanSocket,
    timestamps: bool,
}

impl SocketCanBus {
    /// Opens `iface` (which must exist and be up), subscribes to error frames and asks for
    /// kernel receive timestamps.
    pub fn open(iface: &str) -> io::Result<Self> {
        Self::open_filtered(iface, &[])
    }

    /// As [`Self::open`], with the kernel delivering only standard frames of `ids`
    /// (`CAN_RAW_FILTER`; empty: every id): a flood of other ids never reaches the process,
    /// so it cannot crowd the sensor frames out of the socket queue or cost a wake-up each.
    pub fn open_filtered(iface: &str, ids: &[u16]) -> io::Result<Self> {
        if !interface_is_up(iface)? {
            return Err(io::Error::from_raw_os_error(ENETDOWN));
        }
        let sock = CanSocket::open(iface)?;
        sock.set_error_filter(err_class::ALL)?;
        if !ids.is_empty() {
            // Exact standard id: the mask covers the 11 id bits and the EFF and RTR flags.
            let mask = 0x7FF | 0x8000_0000 | 0x4000_0000;
            let filters: Vec<socketcan::CanFilter> = ids
                .iter()
                .map(|&id| socketcan::CanFilter::new(u32::from(id), mask))
                .collect();
            sock.set_filters(&filters)?;
        }
        let timestamps = match sock.set_recv_timestamp(true) {
            Ok(()) => true,
            Err(e) => {
                tracing::warn!(iface, error = %e, "no kernel receive timestamps; stamping on read");
                false
            }
        };
        Ok(Self { sock, timestamps })
    }

    pub fn has_kernel_timestamps(&self) -> bool {
        self.timestamps
    }
}

impl CanBus for SocketCanBus {
    async fn recv(&self) -> io::Result<BusEvent> {
        if self.timestamps {
            let (f, ts) = self.sock.read_frame_with_timestamps().await?;
            Ok(from_can_frame(&f, ts.socket))
        } else {
            let f = self.sock.read_frame().await?;
            Ok(from_can_frame(&f, None))
        }
    }

    fn try_send(&self, frame: &RawFrame) -> io::Result<()> {
        let f = to_can_frame(frame).ok_or_else(|| io::Error::from(io::ErrorKind::InvalidInput))?;
        self.sock.try_write_frame(f)
    }

    async fn send(&self, frame: &RawFrame) -> io::Result<()> {
        let f = to_can_frame(frame).ok_or_else(|| io::Error::from(io::ErrorKind::InvalidInput))?;
        self.sock.write_frame(f).await
    }
}

/// Opens SocketCAN interface `iface` by name each time.
#[derive(Debug, Clone)]
pub struct SocketCanOpener {
    pub iface: String,
    /// Ids the kernel delivers (the DBC's); empty: every id.
    pub ids: Vec<u16>,
}

impl BusOpener for SocketCanOpener {
    type Bus = SocketCanBus;
    fn open(&mut self) -> io::Result<SocketCanBus> {
        SocketCanBus::open_filtered(&self.iface, &self.ids)
    }
    fn name(&self) -> &str {
        &self.iface
    }
}

const ENETDOWN: i32 = 100;
const ENODEV: i32 = 19;
const ENXIO: i32 = 6;
const ENOBUFS: i32 = 105;
const EBADF: i32 = 9;

/// Errors after which the socket is useless and must be re-opened (interface down, deleted,
/// or the socket itself broken).
pub fn is_link_down(e: &io::Error) -> bool {
    matches!(e.raw_os_error(), Some(ENETDOWN | ENODEV | ENXIO | EBADF))
        || e.kind() == io::ErrorKind::NotFound
}

/// The kernel's transmit queue is full (no ACK on the bus, bus-off): the frame is lost.
pub fn is_tx_overflow(e: &io::Error) -> bool {
    e.raw_os_error() == Some(ENOBUFS)
}

/// `IFF_UP` of `iface` from sysfs; `NotFound` when the interface does not exist.
pub fn interface_is_up(iface: &str) -> io::Result<bool> {
    if iface.is_empty() || iface.contains('/') || iface.starts_with('.') {
        return Err(io::Error::from(io::ErrorKind::InvalidInput));
    }
    let text = std::fs::read_to_string(format!("/sys/class/net/{iface}/flags"))?;
    let hex = text.trim().trim_start_matches("0x");
    let flags =
        u32::from_str_radix(hex, 16).map_err(|_| io::Error::from(io::ErrorKind::InvalidData))?;
    Ok(flags & 1 != 0)
}

// ---------------------------------------------------------------------------------------------
// Fake bus for tests

#[derive(Debug, Default)]
struct FakeState {
    rx: VecDeque<io::Result<BusEvent>>,
    sent: Vec<RawFrame>,
    /// `open` fails with ENETDOWN while false.
    up: bool,
    /// `try_send` answers `WouldBlock` while true (a full send buffer).
    tx_blocked: bool,
    opens: u64,
    generation: u64,
}

/// Handle the test keeps to drive a [`FakeOpener`]'s buses.
#[derive(Debug, Clone)]
pub struct FakeBusHandle {
    state: Arc<Mutex<FakeState>>,
    notify: Arc<tokio::sync::Notify>,
}

impl FakeBusHandle {
    fn with<R>(&self, f: impl FnOnce(&mut FakeState) -> R) -> R {
        let mut g = match self.state.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        f(&mut g)
    }

    /// Queues a data frame for the bus's next `recv`.
    pub fn inject(&self, frame: RawFrame) {
        self.with(|s| {
            s.rx.push_back(Ok(BusEvent::Frame {
                frame,
                kernel_time: None,
            }))
        });
        self.notify.notify_one();
    }

    pub fn inject_event(&self, ev: io::Result<BusEvent>) {
        self.with(|s| s.rx.push_back(ev));
        self.notify.notify_one();
    }

    /// Takes the interface down (the open bus reports ENETDOWN, re-opens fail) or up.
    pub fn set_up(&self, up: bool) {
        self.with(|s| {
            s.up = up;
            if !up {
                s.rx.clear();
                s.rx.push_back(Err(io::Error::from_raw_os_error(ENETDOWN)));
            }
        });
        self.notify.notify_one();
    }

    pub fn set_tx_blocked(&self, blocked: bool) {
        self.with(|s| s.tx_blocked = blocked);
        self.notify.notify_one();
    }

    /// Frames sent so far (drained).
    pub fn take_sent(&self) -> Vec<RawFrame> {
        self.with(|s| std::mem::take(&mut s.sent))
    }

    pub fn opens(&self) -> u64 {
        self.with(|s| s.opens)
    }
}

/// Opener of in-memory buses sharing one [`FakeBusHandle`].
#[derive(Debug, Clone)]
pub struct FakeOpener {
    handle: FakeBusHandle,
}

impl FakeOpener {
    /// An opener whose interface starts up.
    pub fn new() -> (Self, FakeBusHandle) {
        let handle = FakeBusHandle {
            state: Arc::new(Mutex::new(FakeState {
                up: true,
                ..FakeState::default()
            })),
            notify: Arc::new(tokio::sync::Notify::new()),
        };
        (
            Self {
                handle: handle.clone(),
            },
            handle,
        )
    }
}

/// An in-memory bus: frames injected by the test, sent frames recorded.
#[derive(Debug)]
pub struct FakeBus {
    handle: FakeBusHandle,
    generation: u64,
}

impl BusOpener for FakeOpener {
    type Bus = FakeBus;
    fn open(&mut self) -> io::Result<FakeBus> {
        self.handle.with(|s| {
            if !s.up {
                return Err(io::Error::from_raw_os_error(ENETDOWN));
            }
            s.opens += 1;
            s.generation += 1;
            s.rx.retain(|e| e.is_ok());
            Ok(FakeBus {
                handle: self.handle.clone(),
                generation: s.generation,
            })
        })
    }
    fn name(&self) -> &str {
        "fake"
    }
}

impl CanBus for FakeBus {
    async fn recv(&self) -> io::Result<BusEvent> {
        loop {
            let notified = self.handle.notify.notified();
            let next = self.handle.with(|s| {
                if s.generation != self.generation {
                    return Some(Err(io::Error::from_raw_os_error(EBADF)));
                }
                s.rx.pop_front()
            });
            if let Some(ev) = next {
                return ev;
            }
            notified.await;
        }
    }

    fn try_send(&self, frame: &RawFrame) -> io::Result<()> {
        self.handle.with(|s| {
            if !s.up {
                Err(io::Error::from_raw_os_error(ENETDOWN))
            } else if s.tx_blocked {
                Err(io::Error::from(io::ErrorKind::WouldBlock))
            } else {
                s.sent.push(*frame);
                Ok(())
            }
        })
    }

    async fn send(&self, frame: &RawFrame) -> io::Result<()> {
        loop {
            let notified = self.handle.notify.notified();
            match self.try_send(frame) {
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => notified.await,
                r => return r,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_convert_both_ways_and_foreign_ones_are_marked() {
        let raw = RawFrame::new(0x100, &[1, 2, 3, 4, 5, 6]).expect("valid");
        let cf = to_can_frame(&raw).expect("standard id");
        assert_eq!(
            from_can_frame(&cf, None),
            BusEvent::Frame {
                frame: raw,
                kernel_time: None
            }
        );
        let ext = socketcan::ExtendedId::new(0x100).expect("valid");
        let cf = CanFrame::new(ext, &[0u8; 2]).expect("frame");
        match from_can_frame(&cf, None) {
            BusEvent::Foreign(f) => assert_eq!(
                (f.id, f.extended, f.kind, f.len),
                (0x100, true, FrameKind::Data, 2)
            ),
            other => panic!("expected a foreign frame, got {other:?}"),
        }
        let e = socketcan::CanErrorFrame::new_error(err_class::BUS_OFF, &[0; 8]).expect("frame");
        match from_can_frame(&CanFrame::Error(e), None) {
            BusEvent::Error(ef) => assert!(ef.bus_off() && !ef.restarted()),
            other => panic!("{other:?}"),
        }
        let e = socketcan::CanErrorFrame::new_error(err_class::CONTROLLER, &[0, 0x20]).expect("f");
        match from_can_frame(&CanFrame::Error(e), None) {
            BusEvent::Error(ef) => assert!(ef.error_passive()),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn link_down_errors_are_classified() {
        assert!(is_link_down(&io::Error::from_raw_os_error(ENETDOWN)));
        assert!(is_link_down(&io::Error::from_raw_os_error(ENODEV)));
        assert!(!is_link_down(&io::Error::from(io::ErrorKind::WouldBlock)));
        assert!(is_tx_overflow(&io::Error::from_raw_os_error(ENOBUFS)));
    }

    #[test]
    fn interface_flags_are_read_from_sysfs() {
        assert!(interface_is_up("lo").expect("lo exists"));
        assert_eq!(
            interface_is_up("benthic-nope0").map_err(|e| e.kind()),
            Err(io::ErrorKind::NotFound)
        );
        assert!(interface_is_up("../x").is_err());
        let e = SocketCanBus::open("benthic-nope0").expect_err("no such interface");
        assert!(is_link_down(&e), "{e}");
    }

    #[tokio::test(flavor = "current_thread")]
    async fn fake_bus_delivers_records_and_goes_down() {
        let (mut opener, h) = FakeOpener::new();
        let bus = opener.open().expect("up");
        let f = RawFrame::new(0x10, &[1]).expect("valid");
        h.inject(f);
        assert!(matches!(bus.recv().await, Ok(BusEvent::Frame { frame, .. }) if frame == f));
        bus.try_send(&f).expect("sent");
        assert_eq!(h.take_sent(), vec![f]);
        h.set_up(false);
        let e = bus.recv().await.expect_err("down");
        assert!(is_link_down(&e));
        assert!(opener.open().is_err());
        h.set_up(true);
        let bus2 = opener.open().expect("up again");
        assert!(bus.recv().await.is_err(), "the old bus is dead");
        h.set_tx_blocked(true);
        assert_eq!(
            bus2.try_send(&f).map_err(|e| e.kind()),
            Err(io::ErrorKind::WouldBlock)
        );
        assert_eq!(h.opens(), 2);
    }
}
