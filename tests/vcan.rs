//! Tests on real kernel SocketCAN (vcan): run by `scripts/vcan/test.sh`, natively where the host
//! has vcan, in a user-mode-linux guest otherwise. Each test creates its own vcan interface.

use benthic::io::dbc::Codec;
use benthic::io::frame::{Decoded, FrameError, MotorSetpoint, RawFrame};
use embedded_can::{Frame as _, StandardId};
use socketcan::{CanFrame, CanSocket, Socket};
use std::process::Command;
use std::time::Duration;

/// Creates (or recreates) a vcan interface and brings it up.
fn vcan(name: &str) {
    let _ = Command::new("ip")
        .args(["link", "del", "dev", name])
        .stderr(std::process::Stdio::null())
        .status();
    let ok = Command::new("ip")
        .args(["link", "add", "dev", name, "type", "vcan"])
        .status()
        .is_ok_and(|s| s.success())
        && Command::new("ip")
            .args(["link", "set", "up", name])
            .status()
            .is_ok_and(|s| s.success());
    assert!(
        ok,
        "cannot create {name}: run these tests through scripts/vcan/test.sh"
    );
}

fn to_can(f: &RawFrame) -> CanFrame {
    CanFrame::new(StandardId::new(f.id).unwrap(), &f.data[..f.len as usize]).unwrap()
}

fn from_can(f: &CanFrame) -> RawFrame {
    let mut data = [0u8; 8];
    data[..f.data().len()].copy_from_slice(f.data());
    let id = match f.id() {
        embedded_can::Id::Standard(s) => s.as_raw(),
        embedded_can::Id::Extended(_) => u16::MAX,
    };
    RawFrame {
        id,
        data,
        len: f.data().len() as u8,
    }
}

fn sockets(name: &str) -> (CanSocket, CanSocket) {
    vcan(name);
    let tx = CanSocket::open(name).unwrap();
    let rx = CanSocket::open(name).unwrap();
    rx.set_read_timeout(Duration::from_secs(2)).unwrap();
    (tx, rx)
}

#[test]
fn setpoint_frames_cross_the_kernel_bus_bit_exact() {
    let codec = Codec::embedded().unwrap();
    let (tx, rx) = sockets("vcan0");
    for (i, (l, r)) in [(1.5, -1.5), (3.333, 3.9), (0.0, 0.0), (-29.999, 29.999)]
        .into_iter()
        .enumerate()
    {
        let sp = MotorSetpoint {
            left_rad_s: l,
            right_rad_s: r,
            enable: true,
            counter: i as u8,
        };
        let raw = codec.encode_setpoint(&sp).unwrap();
        tx.write_frame(&to_can(&raw)).unwrap();
        let got = from_can(&rx.read_frame().unwrap());
        assert_eq!(got, raw, "frame changed on the bus");
        match codec.decode(&got, Duration::from_secs(1)).unwrap() {
            Decoded::Setpoint(d) => {
                assert!((d.left_rad_s - l).abs() <= 0.0005 && (d.right_rad_s - r).abs() <= 0.0005);
                assert_eq!(d.counter, i as u8);
                assert!(d.enable);
            }
            other => panic!("decoded as {other:?}"),
        }
    }
}

#[test]
fn corrupt_and_short_frames_from_the_bus_are_rejected() {
    let codec = Codec::embedded().unwrap();
    let (tx, rx) = sockets("vcan1");
    let sp = MotorSetpoint {
        left_rad_s: 1.0,
        right_rad_s: 1.0,
        enable: true,
        counter: 3,
    };
    let mut raw = codec.encode_setpoint(&sp).unwrap();
    raw.data[0] ^= 0x10;
    tx.write_frame(&to_can(&raw)).unwrap();
    let got = from_can(&rx.read_frame().unwrap());
    assert!(matches!(
        codec.decode(&got, Duration::ZERO),
        Err(FrameError::BadCrc { .. })
    ));
    let short = RawFrame {
        len: 3,
        ..codec.encode_setpoint(&sp).unwrap()
    };
    tx.write_frame(&to_can(&short)).unwrap();
    let got = from_can(&rx.read_frame().unwrap());
    assert!(matches!(
        codec.decode(&got, Duration::ZERO),
        Err(FrameError::WrongDlc { .. })
    ));
    let unknown = RawFrame {
        id: 0x7FF,
        data: [0; 8],
        len: 8,
    };
    tx.write_frame(&to_can(&unknown)).unwrap();
    let got = from_can(&rx.read_frame().unwrap());
    assert!(matches!(
        codec.decode(&got, Duration::ZERO),
        Err(FrameError::UnknownId { .. })
    ));
}
