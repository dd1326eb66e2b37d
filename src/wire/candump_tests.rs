//! candump log lines: the forms can-utils writes, the refusals, and a property round trip.
use super::*;
use proptest::prelude::*;

fn one(s: &str) -> LogLine {
    parse_line(s, 1).expect("parses").expect("a frame")
}

#[test]
fn parses_the_forms_candump_writes() {
    let l = one("(1436509052.249713) vcan0 044#2A366C2BBA");
    assert_eq!(l.time, Duration::new(1_436_509_052, 249_713_000));
    assert_eq!(l.iface, "vcan0");
    assert_eq!(l.frame.id, 0x044);
    assert!(!l.frame.extended);
    assert_eq!(l.frame.kind, FrameKind::Data);
    assert_eq!(l.frame.payload(), &[0x2A, 0x36, 0x6C, 0x2B, 0xBA]);
    assert_eq!(l.frame.to_raw().map(|r| r.id), Some(0x044));

    let e = one("(0000000001.000001) can1 1ABCDEF0#00FF");
    assert!(e.frame.extended);
    assert_eq!(e.frame.id, 0x1ABC_DEF0);
    assert_eq!(
        e.frame.to_raw(),
        None,
        "29-bit ids are outside the contract"
    );

    let r = one("(1.5) vcan0 123#R");
    assert_eq!(r.frame.kind, FrameKind::Remote);
    assert_eq!(r.frame.len, 0);
    assert_eq!(r.time, Duration::from_millis(1500));
    let r3 = one("(2.000000) vcan0 123#R3");
    assert_eq!((r3.frame.kind, r3.frame.len), (FrameKind::Remote, 3));

    let err = one("(3.000000) can0 20000040#0000000000000000");
    assert_eq!(err.frame.kind, FrameKind::Error);
    assert_eq!(err.frame.id, 0x40, "bus-off class");
    assert_eq!(err.frame.len, 8);

    let empty = one("(4.000000) vcan0 7FF#");
    assert_eq!(empty.frame.len, 0);
    let dots = one("(4.000000) vcan0 100#11.22.33 T");
    assert_eq!(dots.frame.payload(), &[0x11, 0x22, 0x33]);
    assert_eq!(dots.dir, Some(Direction::Tx));
    assert_eq!(parse_line("   ", 1), Ok(None));
    assert_eq!(parse_line("# comment", 1), Ok(None));
}

#[test]
fn formats_as_candump_does() {
    let l = one("(1436509052.249713) vcan0 044#2a366c2bba");
    assert_eq!(l.to_string(), "(1436509052.249713) vcan0 044#2A366C2BBA");
    assert_eq!(
        one("(1.000000) x 20000004#0004000000000000").to_string(),
        "(1.000000) x 20000004#0004000000000000"
    );
    assert_eq!(
        one("(1.000000) x 00000123#R2").to_string(),
        "(1.000000) x 00000123#R2"
    );
    let raw = RawFrame::new(0x020, &[1, 2, 3]).expect("frame");
    assert_eq!(LogFrame::from_raw(&raw).to_string(), "020#010203");
    assert_eq!(LogFrame::from_raw(&raw).to_raw(), Some(raw));
}

#[test]
fn malformed_lines_are_errors_that_name_the_line() {
    let cases = [
        ("vcan0 123#00", "expected"),
        ("(1.0 vcan0 123#00", "timestamp"),
        ("(abc.0) vcan0 123#00", "timestamp"),
        ("(1.0) vcan0 12#00", "CAN id"),
        ("(1.0) vcan0 800#00", "CAN id"),
        ("(1.0) vcan0 40000000#00", "CAN id"),
        ("(1.0) vcan0 123#0", "data"),
        ("(1.0) vcan0 123#GG", "data"),
        ("(1.0) vcan0 123#001122334455667788", "data"),
        ("(1.0) vcan0 123#R9", "data"),
        ("(1.0) vcan0 123#1122_C", "data"),
        ("(1.0) vcan0 123##1AABB", "FD"),
        ("(1.0) vcan0 123#00 X", "expected"),
        ("(1.0) vcan0 123#00 T extra", "expected"),
    ];
    for (text, what) in cases {
        let e = parse_line(text, 7).expect_err(text);
        let msg = e.to_string();
        assert!(msg.starts_with("line 7"), "{text}: {msg}");
        assert!(msg.contains(what), "{text}: {msg}");
    }
    let log = "(1.0) a 123#00\n\n(2.0) a 124#\nbad\n";
    assert!(matches!(
        parse_log(log),
        Err(CandumpError::Shape { line: 4, .. })
    ));
    assert_eq!(
        parse_log("(1.0) a 123#00\n(2.0) a 124#\n").map(|v| v.len()),
        Ok(2)
    );
}

fn frame_strategy() -> impl Strategy<Value = LogFrame> {
    let data = prop::collection::vec(any::<u8>(), 0..=8);
    prop_oneof![
        (0u32..=0x7FF, data.clone()).prop_map(|(id, d)| (id, false, FrameKind::Data, d)),
        (0u32..=MAX_EXTENDED_ID, data.clone()).prop_map(|(id, d)| (id, true, FrameKind::Data, d)),
        (0u32..=0x7FF, 0u8..=8).prop_map(|(id, n)| (
            id,
            false,
            FrameKind::Remote,
            vec![0; n as usize]
        )),
        (0u32..=MAX_EXTENDED_ID, 0u8..=8).prop_map(|(id, n)| (
            id,
            true,
            FrameKind::Remote,
            vec![0; n as usize]
        )),
        (0u32..=MAX_EXTENDED_ID, data).prop_map(|(id, d)| (id, true, FrameKind::Error, d)),
    ]
    .prop_map(|(id, extended, kind, d)| {
        let mut data = [0u8; 8];
        if kind != FrameKind::Remote {
            data[..d.len()].copy_from_slice(&d);
        }
        LogFrame {
            id,
            extended,
            kind,
            len: d.len() as u8,
            data,
        }
    })
}

proptest! {
    #[test]
    fn lines_round_trip(
        secs in 0u64..4_000_000_000,
        micros in 0u32..1_000_000,
        iface in "[a-z][a-z0-9]{0,14}",
        frame in frame_strategy(),
        dir in prop_oneof![Just(None), Just(Some(Direction::Rx)), Just(Some(Direction::Tx))],
    ) {
        let line = LogLine { time: Duration::new(secs, micros * 1000), iface, frame, dir };
        let text = line.to_string();
        let back = parse_line(&text, 1).expect("own output parses").expect("a frame");
        prop_assert_eq!(back, line);
    }

    #[test]
    fn arbitrary_text_never_panics(s in "\\PC{0,60}") {
        let _ = parse_line(&s, 1);
    }
}

/// Found by the `candump` fuzz target: a line with a nanosecond time stamp and control bytes in
/// the interface name parsed, but printed back to a different line.
#[test]
fn fuzz_candump_round_trip_nanosecond_stamp_and_control_bytes_in_iface() {
    let nanos = one("(1702000.460051615) vcan0 100#0ABEEF");
    assert_eq!(nanos.time, Duration::new(1_702_000, 460_051_000));
    assert_eq!(
        one(&nanos.to_string()),
        nanos,
        "prints back to the same line"
    );
    let e = parse_line("(1702000.460051615) vca\u{3}\0\0=n5 100#0ABEEF", 4).unwrap_err();
    assert!(matches!(e, CandumpError::Iface { line: 4, .. }), "{e}");
    assert!(parse_line("(1.0) can/0 100#", 1).is_err());
    assert!(parse_line("(1.0) abcdefghijklmnop 100#", 1).is_err());
    assert!(parse_line("(1.0) abcdefghijklmno 100#", 1).is_ok());
}
