//! The DBC codec's frames through the kernel's CAN stack (carried over from the first vcan
//! tests): bit-exact round trips, and corrupt, short and unknown frames rejected after the bus.

use crate::harness::{Vcan, codec};
use benthic::runtime::socket::{BusEvent, from_can_frame, to_can_frame};
use benthic::wire::frame::{Decoded, FrameError, MotorSetpoint, RawFrame};
use socketcan::{CanSocket, Socket};
use std::time::Duration;

fn sockets(name: &str) -> (Vcan, CanSocket, CanSocket) {
    let vcan = Vcan::new(name);
    let tx = CanSocket::open(name).expect("tx socket");
    let rx = CanSocket::open(name).expect("rx socket");
    rx.set_read_timeout(Duration::from_secs(2))
        .expect("timeout");
    (vcan, tx, rx)
}

fn send(tx: &CanSocket, f: &RawFrame) {
    tx.write_frame(&to_can_frame(f).expect("standard id"))
        .expect("sent");
}

fn recv(rx: &CanSocket) -> RawFrame {
    match from_can_frame(&rx.read_frame().expect("frame"), None) {
        BusEvent::Frame { frame, .. } => frame,
        other => panic!("{other:?}"),
    }
}

fn setpoint(l: f64, r: f64, counter: u8) -> MotorSetpoint {
    MotorSetpoint {
        left_rad_s: l,
        right_rad_s: r,
        enable: true,
        counter,
    }
}

#[test]
fn setpoint_frames_cross_the_kernel_bus_bit_exact() {
    let codec = codec();
    let (_vcan, tx, rx) = sockets("bvcan6");
    for (i, (l, r)) in [(1.5, -1.5), (3.333, 3.9), (0.0, 0.0), (-29.999, 29.999)]
        .into_iter()
        .enumerate()
    {
        let raw = codec
            .encode_setpoint(&setpoint(l, r, i as u8))
            .expect("encodes");
        send(&tx, &raw);
        let got = recv(&rx);
        assert_eq!(got, raw, "frame changed on the bus");
        match codec.decode(&got, Duration::from_secs(1)) {
            Ok(Decoded::Setpoint(d)) => {
                assert!((d.left_rad_s - l).abs() <= 0.0005 && (d.right_rad_s - r).abs() <= 0.0005);
                assert_eq!((d.counter, d.enable), (i as u8, true));
            }
            other => panic!("decoded as {other:?}"),
        }
    }
}

#[test]
fn corrupt_short_and_unknown_frames_from_the_bus_are_rejected() {
    let codec = codec();
    let (_vcan, tx, rx) = sockets("bvcan7");
    let good = codec
        .encode_setpoint(&setpoint(1.0, 1.0, 3))
        .expect("encodes");
    let mut corrupt = good;
    corrupt.data[0] ^= 0x10;
    send(&tx, &corrupt);
    assert!(matches!(
        codec.decode(&recv(&rx), Duration::ZERO),
        Err(FrameError::BadCrc { .. })
    ));
    send(&tx, &RawFrame { len: 3, ..good });
    assert!(matches!(
        codec.decode(&recv(&rx), Duration::ZERO),
        Err(FrameError::WrongDlc { .. })
    ));
    send(&tx, &RawFrame::new(0x7FF, &[0; 8]).expect("valid"));
    assert!(matches!(
        codec.decode(&recv(&rx), Duration::ZERO),
        Err(FrameError::UnknownId { .. })
    ));
}
