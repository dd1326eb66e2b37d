//! Tests of the DBC contract and of the generic signal conversion.
use super::*;

static CODEC: std::sync::LazyLock<Codec> =
    std::sync::LazyLock::new(|| Codec::embedded().expect("embedded DBC builds a codec"));

fn codec() -> &'static Codec {
    &CODEC
}

fn edited(from: &str, to: &str) -> Result<Codec, DbcError> {
    assert!(
        EMBEDDED_DBC.contains(from),
        "test edit target {from:?} not in the DBC"
    );
    Codec::from_dbc_str(&EMBEDDED_DBC.replacen(from, to, 1), "test.dbc")
}

fn signal(c: &Codec, kind: MessageKind, name: &str) -> SignalSpec {
    c.message(kind)
        .signals
        .iter()
        .find(|s| s.name == name)
        .cloned()
        .expect("signal exists")
}

#[test]
fn message_table_ids_dlc_cycle_times() {
    let c = codec();
    let ms = |v| Some(Duration::from_millis(v));
    let want = [
        (MessageKind::SurfaceCommand, 0x010, 8, ms(100), "SURFACE"),
        (MessageKind::MotorSetpoint, 0x020, 6, ms(100), "SUPERVISOR"),
        (MessageKind::TrackEncoderLeft, 0x100, 6, ms(20), "TRACK_L"),
        (MessageKind::TrackEncoderRight, 0x101, 6, ms(20), "TRACK_R"),
        (MessageKind::InsAttitude, 0x110, 8, ms(20), "INS"),
        (MessageKind::InsPosition, 0x111, 8, ms(1000), "INS"),
        (MessageKind::UsblFix, 0x120, 8, None, "USBL"),
        (
            MessageKind::SupervisorStatus,
            0x200,
            8,
            ms(100),
            "SUPERVISOR",
        ),
        (
            MessageKind::MissionProgress,
            0x201,
            8,
            ms(1000),
            "SUPERVISOR",
        ),
    ];
    for (kind, id, dlc, cycle, tx) in want {
        let m = c.message(kind);
        assert_eq!(
            (m.kind, m.id, m.dlc, m.cycle_time),
            (kind, id, dlc, cycle),
            "{kind:?}"
        );
        assert_eq!(m.transmitter.as_deref(), Some(tx), "{kind:?}");
        assert_eq!(c.kind_of(id), Some(kind));
        let names: Vec<_> = m.signals.iter().map(|s| s.name).collect();
        assert_eq!(names, kind.signal_names(), "{kind:?}");
    }
    assert_eq!(c.kind_of(0x7FF), None);
    assert_eq!(
        c.message(MessageKind::SurfaceCommand).crc_byte,
        None,
        "a MAC"
    );
    assert_eq!(c.message(MessageKind::MotorSetpoint).crc_byte, Some(5));
    assert_eq!(c.message(MessageKind::InsPosition).crc_byte, None);
}

#[test]
fn layouts_and_ranges_from_the_dbc() {
    let c = codec();
    let east = signal(c, MessageKind::InsPosition, "East");
    assert_eq!((east.start_bit, east.len, east.signed), (0, 25, true));
    assert_eq!((east.raw_min, east.raw_max), (-16_000_000, 16_000_000));
    assert_eq!((east.factor, east.unit.as_str()), (0.01, "m"));
    let age = signal(c, MessageKind::UsblFix, "Age");
    assert_eq!((age.start_bit, age.len, age.signed), (54, 10, false));
    assert_eq!((age.raw_min, age.raw_max, age.max), (0, 1023, 20.46));
    let heading = signal(c, MessageKind::InsAttitude, "Heading");
    assert_eq!((heading.raw_min, heading.raw_max), (-31_416, 31_416));
    let ticks = signal(c, MessageKind::TrackEncoderRight, "Ticks");
    assert_eq!(
        (ticks.start_bit, ticks.len, ticks.raw_max),
        (16, 32, 4_294_967_295)
    );
    let solve = signal(c, MessageKind::SupervisorStatus, "SolveTime");
    assert_eq!(
        (solve.factor, solve.raw_max, solve.unit.as_str()),
        (20.0, 65_535, "us")
    );
}

#[test]
fn every_message_and_signal_is_commented_and_nodes_are_declared() {
    let dbc = Dbc::try_from(EMBEDDED_DBC).expect("parses");
    let nodes: Vec<_> = dbc.nodes.iter().map(|n| n.0.clone()).collect();
    assert_eq!(
        nodes,
        [
            "SUPERVISOR",
            "INS",
            "USBL",
            "TRACK_L",
            "TRACK_R",
            "SURFACE",
            "MOTOR"
        ]
    );
    assert_eq!(dbc.messages.len(), 9);
    for m in &dbc.messages {
        let c = dbc.message_comment(m.id).unwrap_or("");
        assert!(c.len() > 10, "{} lacks a comment", m.name);
        for s in &m.signals {
            let c = dbc.signal_comment(m.id, &s.name).unwrap_or("");
            assert!(c.len() > 10, "{}.{} lacks a comment", m.name, s.name);
        }
    }
    let baud = dbc
        .attribute_values_database
        .iter()
        .find(|a| a.name == "Baudrate");
    assert_eq!(baud.map(|a| &a.value), Some(&AttributeValue::Uint(500_000)));
}

#[test]
fn rejects_big_endian_signals() {
    let e = edited("LeftSetpoint : 0|16@1-", "LeftSetpoint : 7|16@0-").unwrap_err();
    assert!(matches!(
        e,
        DbcError::Unsupported {
            message: "MotorSetpoint",
            signal: "LeftSetpoint",
            ..
        }
    ));
    assert!(
        e.to_string()
            .starts_with("test.dbc: MotorSetpoint.LeftSetpoint: big-endian")
    );
}

#[test]
fn rejects_missing_and_unexpected_messages_and_signals() {
    let e = edited("BO_ 288 UsblFix:", "BO_ 288 UsblFixes:").unwrap_err();
    assert!(
        matches!(
            e,
            DbcError::MissingMessage {
                message: "UsblFix",
                ..
            }
        ),
        "{e}"
    );
    let e = edited(" SG_ Cycle :", " SG_ Cycles :").unwrap_err();
    assert!(
        matches!(
            e,
            DbcError::UnexpectedSignal {
                message: "SupervisorStatus",
                ..
            }
        ),
        "{e}"
    );
    let extra =
        "BO_ 1024 Battery: 1 MOTOR\n SG_ Soc : 0|8@1+ (1,0) [0|100] \"%\" SUPERVISOR\n\nCM_ \"";
    let e = edited("CM_ \"", extra).unwrap_err();
    assert!(
        matches!(e, DbcError::UnexpectedMessage { id: 1024, .. }),
        "{e}"
    );
}

#[test]
fn rejects_bad_ids() {
    let e = edited("BO_ 257 TrackEncoderRight", "BO_ 256 TrackEncoderRight").unwrap_err();
    assert!(matches!(e, DbcError::DuplicateId { id: 0x100, .. }), "{e}");
    let e = edited(
        "BO_ 257 TrackEncoderRight",
        "BO_ 2147483905 TrackEncoderRight",
    )
    .unwrap_err();
    assert!(
        matches!(
            e,
            DbcError::BadId {
                message: "TrackEncoderRight",
                ..
            }
        ),
        "{e}"
    );
    let e = edited("BO_ 257 TrackEncoderRight", "BO_ 2048 TrackEncoderRight").unwrap_err();
    assert!(matches!(e, DbcError::BadId { id: 2048, .. }), "{e}");
}

#[test]
fn rejects_layout_errors() {
    let e = edited("Pitch : 43|11@1-", "Pitch : 42|11@1-").unwrap_err();
    assert!(
        matches!(
            e,
            DbcError::Overlap {
                signal: "Pitch",
                ..
            }
        ),
        "{e}"
    );
    let e = edited("SurfaceCommand: 8 SURFACE", "SurfaceCommand: 7 SURFACE").unwrap_err();
    assert!(
        matches!(
            e,
            DbcError::OutsideFrame {
                signal: "Mac",
                end_bit: 64,
                dlc: 7,
                ..
            }
        ),
        "{e}"
    );
    let e = edited("SupervisorStatus: 8", "SupervisorStatus: 9").unwrap_err();
    assert!(matches!(e, DbcError::BadDlc { dlc: 9, .. }), "{e}");
    let e = edited("Ticks : 16|32@1+", "Ticks : 16|33@1+").unwrap_err();
    assert!(
        matches!(
            e,
            DbcError::Unsupported {
                signal: "Ticks",
                ..
            }
        ),
        "{e}"
    );
    let e = edited(
        "(0.001,0) [-30|30] \"rad/s\" MOTOR",
        "(0,0) [-30|30] \"rad/s\" MOTOR",
    )
    .unwrap_err();
    assert!(
        matches!(
            e,
            DbcError::BadScaling {
                signal: "LeftSetpoint",
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn rejects_ranges_off_grid_or_not_representable() {
    let e = edited("[-3.1416|3.1416]", "[-3.14159|3.14159]").unwrap_err();
    assert_eq!(
        e.to_string(),
        "test.dbc: InsAttitude.Heading range [-3.14159|3.14159] is unusable: \
         min and max must be whole multiples of the factor (after offset)"
    );
    let e = edited(
        "(0.001,0) [-30|30] \"rad/s\" MOTOR",
        "(0.001,0) [-40|40] \"rad/s\" MOTOR",
    )
    .unwrap_err();
    assert!(matches!(
        e,
        DbcError::BadRange {
            signal: "LeftSetpoint",
            min: -40.0,
            max: 40.0,
            ..
        }
    ));
    let e = edited("[0|12.75]", "[12.75|12.75]").unwrap_err();
    assert!(
        matches!(
            e,
            DbcError::BadRange {
                signal: "Sigma",
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn rejects_bad_counter_or_crc_shape() {
    let e = edited(
        "Counter : 32|4@1+ (1,0) [0|15]",
        "Counter : 32|4@1+ (1,0) [0|14]",
    )
    .unwrap_err();
    assert!(
        matches!(
            e,
            DbcError::BadProtection {
                signal: "Counter",
                ..
            }
        ),
        "{e}"
    );
    let e = edited("Crc : 40|8@1+", "Crc : 39|8@1+").unwrap_err();
    assert!(
        matches!(
            e,
            DbcError::BadProtection {
                message: "MotorSetpoint",
                signal: "Crc",
                ..
            }
        ),
        "{e}"
    );
    // the authenticated command's freshness and MAC must be the raw integers the MAC covers
    for (from, to, signal) in [
        (
            "Freshness : 8|24@1+ (1,0) [0|16777215]",
            "Freshness : 8|16@1+ (1,0) [0|65535]",
            "Freshness",
        ),
        (
            "Mac : 32|32@1+ (1,0) [0|4294967295]",
            "Mac : 32|32@1+ (1,0) [0|65535]",
            "Mac",
        ),
    ] {
        let e = edited(from, to).unwrap_err();
        assert!(
            matches!(
                e,
                DbcError::BadProtection {
                    message: "SurfaceCommand",
                    signal: s,
                    ..
                } if s == signal
            ),
            "{e}"
        );
    }
}

#[test]
fn rejects_value_tables_that_disagree_with_the_enums() {
    let e = edited("3 \"Hold\"", "3 \"Pause\"").unwrap_err();
    match e {
        DbcError::ValueTable {
            signal,
            value,
            expected,
            found,
            ..
        } => {
            assert_eq!((signal, value, expected), ("ModeRequest", 3, "Hold"));
            assert_eq!(found.as_deref(), Some("Pause"));
        }
        other => panic!("unexpected {other}"),
    }
    let e = edited("2048 \"Internal\" ", "").unwrap_err();
    assert!(matches!(
        e,
        DbcError::ValueTable {
            signal: "Faults",
            value: 2048,
            found: None,
            ..
        }
    ));
}

#[test]
fn rejects_text_that_does_not_parse() {
    let e = Codec::from_dbc_str("BO_ this is not a dbc", "junk.dbc").unwrap_err();
    assert!(matches!(e, DbcError::Parse { .. }));
    assert!(
        e.to_string().starts_with("junk.dbc: DBC does not parse"),
        "{e}"
    );
}

#[test]
fn only_the_status_solve_time_is_masked_for_replay_comparison() {
    use crate::wire::frame::{FaultBits, StatusMode, SupervisorStatus};
    let c = codec();
    let status = |solve_time_us| SupervisorStatus {
        mode: StatusMode::Tracking,
        faults: FaultBits::NONE,
        lateral_deviation_m: 0.25,
        solve_time_us,
        cycle: 7,
    };
    let a = c.encode_status(&status(40)).expect("encodes");
    let b = c.encode_status(&status(1_000)).expect("encodes");
    assert_ne!(a, b);
    assert_eq!(c.without_solve_time(&a), c.without_solve_time(&b));
    // Another field still differs after masking.
    let mut other = status(40);
    other.cycle = 8;
    let o = c.encode_status(&other).expect("encodes");
    assert_ne!(c.without_solve_time(&a), c.without_solve_time(&o));
    // Frames of other messages pass unchanged.
    let sp = RawFrame {
        id: c.message(MessageKind::MotorSetpoint).id,
        data: [1, 2, 3, 4, 5, 6, 7, 8],
        len: 6,
    };
    assert_eq!(c.without_solve_time(&sp), sp);
}
