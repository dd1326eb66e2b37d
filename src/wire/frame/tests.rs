//! Tests of the typed frames: round trips, rejections, CRC and rolling counter.
use super::*;
use crate::wire::crc::crc8_sae_j1850;
use crate::wire::dbc::EMBEDDED_DBC;
use proptest::prelude::*;

/// DBC limit of InsAttitude.Heading: π rounded up onto the 1e-4 rad grid.
const HEADING_MAX_RAD: f64 = 31_416.0e-4;

static CODEC: std::sync::LazyLock<Codec> =
    std::sync::LazyLock::new(|| Codec::embedded().expect("embedded DBC builds a codec"));

fn codec() -> &'static Codec {
    &CODEC
}

fn secs(s: f64) -> Duration {
    Duration::from_secs_f64(s)
}

/// Half an LSB plus float noise.
fn close(a: f64, b: f64, lsb: f64) -> bool {
    (a - b).abs() <= 0.5 * lsb + 1e-9
}

/// Inclusive range with both endpoints drawn often.
fn span(lo: f64, hi: f64) -> impl Strategy<Value = f64> {
    prop_oneof![1 => Just(lo), 1 => Just(hi), 1 => Just(0.0f64.clamp(lo, hi)), 8 => lo..=hi]
}

fn setpoint(left: f64, right: f64, counter: u8) -> MotorSetpoint {
    MotorSetpoint {
        left_rad_s: left,
        right_rad_s: right,
        enable: true,
        counter,
    }
}

#[test]
fn setpoint_frame_bytes_are_as_documented() {
    let f = codec()
        .encode_setpoint(&setpoint(1.5, -1.5, 3))
        .expect("encodes");
    // 1500 = 0x05DC, -1500 = 0xFA24, byte 4 = counter 3 | enable << 4.
    let body = [0xDC, 0x05, 0x24, 0xFA, 0x13];
    let crc = crc8_sae_j1850(&[0x20, 0x00, 0xDC, 0x05, 0x24, 0xFA, 0x13]);
    assert_eq!((f.id, f.len), (0x020, 6));
    assert_eq!(&f.data[..5], &body);
    assert_eq!(f.data[5], crc);
    assert_eq!(&f.data[6..], &[0, 0]);
    assert_eq!(f.to_string(), format!("020#DC0524FA13{crc:02X}"));
}

#[test]
fn rounding_is_to_nearest_not_truncation() {
    let f = codec()
        .encode_setpoint(&setpoint(0.0016, -0.0016, 0))
        .expect("encodes");
    match codec().decode(&f, Duration::ZERO) {
        Ok(Decoded::Setpoint(s)) => {
            assert_eq!((s.left_rad_s, s.right_rad_s), (0.002, -0.002));
        }
        other => panic!("{other:?}"),
    }
}

proptest! {
    #[test]
    fn setpoint_round_trip(left in span(-30.0, 30.0), right in span(-30.0, 30.0),
                           enable in any::<bool>(), counter in 0u8..=15) {
        let s = MotorSetpoint { left_rad_s: left, right_rad_s: right, enable, counter };
        let f = codec().encode_setpoint(&s).expect("in range");
        let Ok(Decoded::Setpoint(d)) = codec().decode(&f, Duration::ZERO) else {
            return Err(TestCaseError::fail("not a setpoint"));
        };
        prop_assert!(close(d.left_rad_s, left, 0.001) && close(d.right_rad_s, right, 0.001));
        prop_assert_eq!((d.enable, d.counter), (enable, counter));
    }

    #[test]
    fn command_round_trip(mode in 0usize..ModeRequest::ALL.len(), estop in any::<bool>(), clear in any::<bool>(),
                          freshness_low in 0u32..(1 << 24), mac in any::<u32>()) {
        let c = SurfaceCommand {
            mode_request: ModeRequest::ALL[mode], estop, clear_estop: clear, freshness_low, mac,
        };
        let f = codec().encode_command(&c).expect("in range");
        prop_assert_eq!(f.len, 8);
        prop_assert_eq!(codec().decode(&f, Duration::ZERO), Ok(Decoded::Command(c)));
    }

    /// Every single-bit error of an authentic command frame is refused: by the codec (an
    /// out-of-range mode) or by the MAC; none is acted on as anything but an EStop.
    #[test]
    fn any_single_bit_flip_of_an_authentic_command_is_refused(
        mode in 0usize..ModeRequest::ALL.len(), estop in any::<bool>(), next in 1u64..(1 << 40), bit in 0usize..64
    ) {
        use crate::auth::{CommandKey, KeyRing, Signer, Verdict, Verifier};
        let key = CommandKey::from_bytes(*b"frame-tests-key!");
        let c = codec();
        let f = c
            .sign_command(ModeRequest::ALL[mode], estop, false, &mut Signer::new(key.clone(), next))
            .expect("signs");
        let mut bad = f;
        bad.data[bit / 8] ^= 1 << (bit % 8);
        let ring = KeyRing { current: key, previous: None };
        let mut v = Verifier::new(ring, next - 1);
        let Ok(Decoded::Command(good)) = c.decode(&f, Duration::ZERO) else {
            return Err(TestCaseError::fail("the original decodes"));
        };
        // A flip of a bit outside every signal (byte 0 bits 6-7) changes nothing that is acted
        // on; every other one is refused.
        if let Ok(Decoded::Command(cmd)) = c.decode(&bad, Duration::ZERO)
            && cmd != good
        {
            let verdict = v.check(c.command_id(), &cmd.authenticated());
            prop_assert!(matches!(verdict, Verdict::Refused(_)), "bit {} of {} accepted", bit, f);
        }
        let verdict = v.check(c.command_id(), &good.authenticated());
        prop_assert!(matches!(verdict, Verdict::Authentic { .. }), "{:?}", verdict);
    }

    #[test]
    fn status_round_trip(mode in 0usize..6, faults in 0u16..=0x0FFF, dev in span(-32.767, 32.767),
                         solve in prop_oneof![Just(0u32), Just(1_310_700u32), 0u32..=1_310_700],
                         cycle in any::<u16>()) {
        let s = SupervisorStatus {
            mode: StatusMode::ALL[mode], faults: FaultBits::from_bits(faults),
            lateral_deviation_m: dev, solve_time_us: solve, cycle,
        };
        let f = codec().encode_status(&s).expect("in range");
        let Ok(Decoded::Status(d)) = codec().decode(&f, Duration::ZERO) else {
            return Err(TestCaseError::fail("not a status"));
        };
        prop_assert_eq!((d.mode, d.faults, d.cycle), (s.mode, s.faults, s.cycle));
        prop_assert!(close(d.lateral_deviation_m, dev, 0.001));
        prop_assert!(d.solve_time_us.abs_diff(solve) <= 10, "{} vs {}", d.solve_time_us, solve);
    }

    #[test]
    fn encoder_round_trip(left in any::<bool>(), speed in span(-30.0, 30.0), ticks in any::<u32>()) {
        let track = if left { Track::Left } else { Track::Right };
        let s = SensorInput::Encoder { track, wheel_speed_rad_s: speed, ticks };
        let f = codec().encode_sensor(&s, Duration::ZERO).expect("in range");
        prop_assert_eq!(f.id, if left { 0x100 } else { 0x101 });
        let Ok(Decoded::Sensor(SensorInput::Encoder { track: t, wheel_speed_rad_s: w, ticks: k })) =
            codec().decode(&f, Duration::ZERO) else {
            return Err(TestCaseError::fail("not an encoder frame"));
        };
        prop_assert_eq!((t, k), (track, ticks));
        prop_assert!(close(w, speed, 0.001));
    }

    #[test]
    fn attitude_round_trip(h in span(-HEADING_MAX_RAD, HEADING_MAX_RAD), y in span(-3.0, 3.0), r in span(-1.57, 1.57),
                           p in span(-1.57, 1.57), sg in span(0.0, 0.1023)) {
        let a = Attitude { heading_rad: h, yaw_rate_rad_s: y, heading_sigma_rad: sg, roll_rad: r, pitch_rad: p };
        let f = codec().encode_attitude(&a).expect("in range");
        let d = codec().decode_attitude(&f).expect("decodes");
        prop_assert!(close(d.heading_rad, h, 1e-4) && close(d.yaw_rate_rad_s, y, 1e-4));
        prop_assert!(close(d.roll_rad, r, 2e-3) && close(d.pitch_rad, p, 2e-3));
        prop_assert!(close(d.heading_sigma_rad, sg, 1e-4));
        let Ok(Decoded::Sensor(SensorInput::InsAttitude { heading_rad, yaw_rate_rad_s, heading_sigma_rad })) =
            codec().decode(&f, Duration::ZERO) else {
            return Err(TestCaseError::fail("not an attitude frame"));
        };
        prop_assert_eq!((heading_rad, yaw_rate_rad_s, heading_sigma_rad), (d.heading_rad, d.yaw_rate_rad_s, d.heading_sigma_rad));
    }

    #[test]
    fn ins_position_round_trip(e in span(-160_000.0, 160_000.0), n in span(-160_000.0, 160_000.0),
                               sg in span(0.0, 12.75), age in span(0.0, 0.63), sent in 1.0f64..1e6) {
        let valid_at = secs(sent) - secs(age).min(secs(sent));
        let s = SensorInput::InsPosition { east_m: e, north_m: n, sigma_m: sg, valid_at };
        let f = codec().encode_sensor(&s, secs(sent)).expect("in range");
        let Ok(Decoded::Sensor(SensorInput::InsPosition { east_m, north_m, sigma_m, valid_at: v })) =
            codec().decode(&f, secs(sent)) else {
            return Err(TestCaseError::fail("not an INS position"));
        };
        prop_assert!(close(east_m, e, 0.01) && close(north_m, n, 0.01) && close(sigma_m, sg, 0.05));
        let dt = v.as_secs_f64() - valid_at.as_secs_f64();
        prop_assert!(dt.abs() <= 0.005 + 1e-6, "valid_at off by {dt} s");
    }

    #[test]
    fn usbl_round_trip(e in span(-160_000.0, 160_000.0), n in span(-160_000.0, 160_000.0),
                       sg in span(0.0, 25.5), age in span(0.0, 20.46), sent in 21.0f64..1e6) {
        let valid_at = secs(sent) - secs(age);
        let s = SensorInput::UsblFix { east_m: e, north_m: n, sigma_m: sg, valid_at };
        let f = codec().encode_sensor(&s, secs(sent)).expect("in range");
        let Ok(Decoded::Sensor(SensorInput::UsblFix { east_m, north_m, sigma_m, valid_at: v })) =
            codec().decode(&f, secs(sent)) else {
            return Err(TestCaseError::fail("not a USBL fix"));
        };
        prop_assert!(close(east_m, e, 0.05) && close(north_m, n, 0.05) && close(sigma_m, sg, 0.1));
        let dt = v.as_secs_f64() - valid_at.as_secs_f64();
        prop_assert!(dt.abs() <= 0.010 + 1e-6, "valid_at off by {dt} s");
    }

    #[test]
    fn any_single_bit_flip_of_a_setpoint_is_caught(
        left in -30.0f64..=30.0, right in -30.0f64..=30.0, counter in 0u8..=15, bit in 0usize..48
    ) {
        let f = codec().encode_setpoint(&setpoint(left, right, counter)).expect("in range");
        let bit = bit % (usize::from(f.len) * 8);
        let mut bad = f;
        bad.data[bit / 8] ^= 1 << (bit % 8);
        let caught = matches!(codec().decode(&bad, Duration::ZERO), Err(FrameError::BadCrc { .. }));
        prop_assert!(caught, "bit {} of {} not caught", bit, f);
    }
}

#[test]
fn every_double_bit_error_of_a_setpoint_is_caught() {
    let f = codec()
        .encode_setpoint(&setpoint(2.345, -0.678, 9))
        .expect("encodes");
    let bits = usize::from(f.len) * 8;
    let mut undetected = 0;
    for i in 0..bits {
        for j in i + 1..bits {
            let mut bad = f;
            bad.data[i / 8] ^= 1 << (i % 8);
            bad.data[j / 8] ^= 1 << (j % 8);
            if !matches!(
                codec().decode(&bad, Duration::ZERO),
                Err(FrameError::BadCrc { .. })
            ) {
                undetected += 1;
            }
        }
    }
    assert_eq!(
        undetected,
        0,
        "of {} double-bit errors",
        bits * (bits - 1) / 2
    );
}

#[test]
fn out_of_range_values_are_rejected_on_encode() {
    let c = codec();
    let before = c.stats().encode_rejected;
    let e = c.encode_setpoint(&setpoint(30.001, 0.0, 0)).unwrap_err();
    assert_eq!(
        e,
        FrameError::OutOfRange {
            message: "MotorSetpoint",
            signal: "LeftSetpoint",
            value: 30.001,
            min: -30.0,
            max: 30.0
        }
    );
    let e = c.encode_setpoint(&setpoint(0.0, f64::NAN, 0)).unwrap_err();
    assert!(matches!(
        e,
        FrameError::NonFinite {
            signal: "RightSetpoint",
            ..
        }
    ));
    assert_eq!(
        c.encode_setpoint(&setpoint(0.0, 0.0, 16)),
        Err(FrameError::CounterOutOfRange { counter: 16 })
    );
    let status = SupervisorStatus {
        mode: StatusMode::Fault,
        faults: FaultBits::from_bits(0x1000),
        lateral_deviation_m: 0.0,
        solve_time_us: 0,
        cycle: 0,
    };
    assert!(matches!(
        c.encode_status(&status),
        Err(FrameError::OutOfRange {
            signal: "Faults",
            value: 4096.0,
            ..
        })
    ));
    let slow = SupervisorStatus {
        faults: FaultBits::NONE,
        solve_time_us: 1_310_701,
        ..status
    };
    assert!(matches!(
        c.encode_status(&slow),
        Err(FrameError::OutOfRange {
            signal: "SolveTime",
            ..
        })
    ));
    let fix = SensorInput::UsblFix {
        east_m: 0.0,
        north_m: 0.0,
        sigma_m: 5.0,
        valid_at: secs(100.0),
    };
    assert!(matches!(
        c.encode_sensor(&fix, secs(120.5)),
        Err(FrameError::OutOfRange { signal: "Age", .. })
    ));
    assert!(matches!(
        c.encode_sensor(&fix, secs(99.0)),
        Err(FrameError::ValidAfterSend { .. })
    ));
    let far = SensorInput::InsPosition {
        east_m: 160_000.01,
        north_m: 0.0,
        sigma_m: 0.1,
        valid_at: secs(1.0),
    };
    assert!(matches!(
        c.encode_sensor(&far, secs(1.0)),
        Err(FrameError::OutOfRange { signal: "East", .. })
    ));
    let heading = SensorInput::InsAttitude {
        heading_rad: 3.2,
        yaw_rate_rad_s: 0.0,
        heading_sigma_rad: 0.001,
    };
    assert!(matches!(
        c.encode_sensor(&heading, Duration::ZERO),
        Err(FrameError::OutOfRange {
            signal: "Heading",
            ..
        })
    ));
    assert!(c.stats().encode_rejected >= before + 8);
}

#[test]
fn out_of_range_raw_values_are_rejected_on_decode_and_counted() {
    let c = codec();
    let before = c.stats().out_of_range;
    // Encoder wheel speed raw 30001 (0x7531): 30.001 rad/s > 30.
    let f = RawFrame::new(0x100, &[0x31, 0x75, 0, 0, 0, 0]).expect("valid frame");
    assert_eq!(
        c.decode(&f, Duration::ZERO),
        Err(FrameError::OutOfRange {
            message: "TrackEncoderLeft",
            signal: "WheelSpeed",
            value: 30.001,
            min: -30.0,
            max: 30.0
        })
    );
    // Heading raw 31417 = 0x7AB9.
    let f = RawFrame::new(0x110, &[0xB9, 0x7A, 0, 0, 0, 0, 0, 0]).expect("valid frame");
    assert!(matches!(
        c.decode(&f, Duration::ZERO),
        Err(FrameError::OutOfRange {
            signal: "Heading",
            ..
        })
    ));
    // Status mode 6 (max 5).
    let f = RawFrame::new(0x200, &[0x06, 0, 0, 0, 0, 0, 0, 0]).expect("valid frame");
    assert!(matches!(
        c.decode(&f, Duration::ZERO),
        Err(FrameError::OutOfRange {
            signal: "Mode",
            value: 6.0,
            ..
        })
    ));
    // A setpoint with a correct CRC but raw -32768 on the left track.
    let mut data = [0x00, 0x80, 0, 0, 0x10, 0];
    data[5] = crate::wire::crc::frame_crc(0x020, &data, 5);
    let f = RawFrame::new(0x020, &data).expect("valid frame");
    assert!(matches!(
        c.decode(&f, Duration::ZERO),
        Err(FrameError::OutOfRange {
            signal: "LeftSetpoint",
            ..
        })
    ));
    assert!(c.stats().out_of_range >= before + 4);
}

#[test]
fn values_outside_the_enum_are_unknown_values() {
    // A DBC that allows ModeRequest up to 15 still cannot produce a mode the enum lacks.
    let text = EMBEDDED_DBC.replacen(
        "ModeRequest : 0|4@1+ (1,0) [0|6]",
        "ModeRequest : 0|4@1+ (1,0) [0|15]",
        1,
    );
    let c = Codec::from_dbc_str(&text, "wide.dbc").expect("builds");
    let f = RawFrame::new(0x010, &[0x07, 0, 0, 0, 0, 0, 0, 0]).expect("valid frame");
    assert_eq!(
        c.decode(&f, Duration::ZERO),
        Err(FrameError::UnknownValue {
            message: "SurfaceCommand",
            signal: "ModeRequest",
            raw: 7
        })
    );
    assert_eq!(c.stats().out_of_range, 1);
}

#[test]
fn wrong_dlc_and_unknown_ids_are_rejected() {
    let c = Codec::embedded().expect("builds");
    for m in c.messages() {
        for len in [m.dlc - 1, m.dlc + 1, 9] {
            let f = RawFrame {
                id: m.id,
                data: [0; 8],
                len,
            };
            assert_eq!(
                c.decode(&f, Duration::ZERO),
                Err(FrameError::WrongDlc {
                    message: m.kind.dbc_name(),
                    expected: m.dlc,
                    got: len
                })
            );
        }
    }
    for id in [0x000, 0x011, 0x102, 0x121, 0x202, 0x7FF, 0xFFFF] {
        let f = RawFrame {
            id,
            data: [0; 8],
            len: 8,
        };
        assert_eq!(
            c.decode(&f, Duration::ZERO),
            Err(FrameError::UnknownId { id })
        );
    }
    let st = c.stats();
    assert_eq!((st.wrong_dlc, st.unknown_id, st.decoded), (27, 7, 0));
    assert_eq!(RawFrame::new(0x800, &[]), None);
    assert_eq!(RawFrame::new(0x10, &[0; 9]), None);
}

#[test]
fn crc_mismatch_is_counted() {
    let c = Codec::embedded().expect("builds");
    let sp = setpoint(1.5, -2.0, 5);
    let f = c.encode_setpoint(&sp).expect("encodes");
    let mut bad = f;
    bad.data[5] ^= 0xFF;
    assert!(matches!(
        c.decode(&bad, Duration::ZERO),
        Err(FrameError::BadCrc {
            message: "MotorSetpoint",
            ..
        })
    ));
    assert_eq!(c.stats().bad_crc, 1);
    assert!(matches!(
        c.decode(&f, Duration::ZERO),
        Ok(Decoded::Setpoint(_))
    ));
    assert_eq!(c.stats().decoded, 1);
}

#[test]
fn validity_time_is_arrival_minus_age() {
    let c = codec();
    let s = SensorInput::InsPosition {
        east_m: 12.34,
        north_m: -56.78,
        sigma_m: 0.1,
        valid_at: secs(99.95),
    };
    let f = c.encode_sensor(&s, secs(100.0)).expect("encodes");
    // Age 0.05 s → raw 5 in bits 58..64 = 0x14 in byte 7.
    assert_eq!(f.data[7] & 0xFC, 5 << 2);
    let Ok(Decoded::Sensor(SensorInput::InsPosition {
        valid_at, east_m, ..
    })) = c.decode(&f, secs(100.0005))
    else {
        panic!("not a position");
    };
    assert!(
        (valid_at.as_secs_f64() - 99.9505).abs() < 1e-9,
        "{valid_at:?}"
    );
    assert_eq!(east_m, 12.34);
    let fix = SensorInput::UsblFix {
        east_m: 1.0,
        north_m: 2.0,
        sigma_m: 7.5,
        valid_at: secs(10.0),
    };
    let f = c.encode_sensor(&fix, secs(15.0)).expect("encodes");
    let Ok(Decoded::Sensor(SensorInput::UsblFix {
        valid_at, sigma_m, ..
    })) = c.decode(&f, secs(15.2))
    else {
        panic!("not a fix");
    };
    assert!(
        (valid_at.as_secs_f64() - 10.2).abs() < 1e-9 && sigma_m == 7.5,
        "{valid_at:?}"
    );
    // Received 2 s into the run, describing 5 s earlier: before the epoch.
    assert_eq!(
        c.decode(&f, secs(2.0)),
        Err(FrameError::ValidBeforeEpoch {
            message: "UsblFix",
            age: secs(5.0),
            received_at: secs(2.0)
        })
    );
}
