//! Tests of the command MAC (RFC 4493 vectors), freshness reconstruction, replay and forgery
//! refusal, and key rollover.

use super::*;
use proptest::prelude::*;

fn key(hex: &str) -> CommandKey {
    let mut b = [0u8; 16];
    for (i, x) in b.iter_mut().enumerate() {
        *x = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).unwrap();
    }
    CommandKey::from_bytes(b)
}

const RFC_KEY: &str = "2b7e151628aed2a6abf7158809cf4f3c";
const OTHER_KEY: &str = "000102030405060708090a0b0c0d0e0f";
const ID: u16 = 0x010;

fn ring(k: &str) -> KeyRing {
    KeyRing {
        current: key(k),
        previous: None,
    }
}

#[test]
fn cmac_matches_the_rfc_4493_vectors() {
    let k = key(RFC_KEY);
    let hex = |m: &[u8]| -> String {
        k.over(m)
            .finalize()
            .into_bytes()
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    };
    assert_eq!(hex(&[]), "bb1d6929e95937287fa37d129b756746");
    let m2 = [
        0x6b, 0xc1, 0xbe, 0xe2, 0x2e, 0x40, 0x9f, 0x96, 0xe9, 0x3d, 0x7e, 0x11, 0x73, 0x93, 0x17,
        0x2a,
    ];
    assert_eq!(hex(&m2), "070a16b46b4d4144f79bdd9dd04a287c");
    // the frame's tag is the leftmost 32 bits of the CMAC of the 11-byte message
    let msg = mac_message(ID, 0x21, 0x0102_0304_0506_0708);
    assert_eq!(msg, [0x10, 0x00, 0x21, 8, 7, 6, 5, 4, 3, 2, 1]);
    let full = k.over(&msg).finalize().into_bytes();
    assert_eq!(
        k.tag(ID, 0x21, 0x0102_0304_0506_0708),
        u32::from_be_bytes([full[0], full[1], full[2], full[3]])
    );
    assert_eq!(format!("{k:?}"), format!("CommandKey({})", k.id()));
    assert_ne!(key(RFC_KEY).id(), key(OTHER_KEY).id());
}

#[test]
fn authentic_commands_pass_once_and_forged_or_replayed_ones_never_move_the_reference() {
    let mut s = Signer::new(key(RFC_KEY), 1);
    let mut v = Verifier::new(ring(RFC_KEY), 0);
    let a = s.sign(ID, 0x01);
    assert_eq!(
        v.check(ID, &a),
        Verdict::Authentic {
            freshness: 1,
            key: KeySlot::Current
        }
    );
    assert_eq!(
        v.check(ID, &a),
        Verdict::Refused(Refusal::Replayed { last: 1, got: 1 })
    );
    // a flipped MAC bit, another command byte under the same MAC, another id, another key
    let b = s.sign(ID, 0x01);
    for forged in [
        Authenticated {
            mac: b.mac ^ 1,
            ..b
        },
        Authenticated { command: 0x21, ..b },
    ] {
        assert_eq!(v.check(ID, &forged), Verdict::Refused(Refusal::BadMac));
    }
    assert_eq!(v.check(ID + 1, &b), Verdict::Refused(Refusal::BadMac));
    let mut stranger = Signer::new(key(OTHER_KEY), 2);
    assert_eq!(
        v.check(ID, &stranger.sign(ID, 0x01)),
        Verdict::Refused(Refusal::BadMac)
    );
    assert_eq!(v.last(), 1, "refusals leave the reference");
    assert!(matches!(
        v.check(ID, &b),
        Verdict::Authentic { freshness: 2, .. }
    ));
    // a later authentic frame makes an earlier, never-seen one stale
    let c = s.sign(ID, 0x01);
    let d = s.sign(ID, 0x01);
    assert!(matches!(
        v.check(ID, &d),
        Verdict::Authentic { freshness: 4, .. }
    ));
    assert_eq!(
        v.check(ID, &c),
        Verdict::Refused(Refusal::Replayed { last: 4, got: 3 })
    );
    assert_eq!(
        Verifier::without_key().check(ID, &d),
        Verdict::Refused(Refusal::NoKey)
    );
}

#[test]
fn after_a_restart_frames_at_or_below_the_persisted_ceiling_are_refused() {
    let mut s = Signer::new(key(RFC_KEY), 1);
    let captured: Vec<Authenticated> = (0..10).map(|_| s.sign(ID, 0x01)).collect();
    // the previous run accepted up to 10 and persisted a ceiling of 10 + RESERVE_STEP
    let ceiling = 10 + RESERVE_STEP;
    let mut v = Verifier::new(ring(RFC_KEY), ceiling);
    for a in &captured {
        assert!(matches!(
            v.check(ID, a),
            Verdict::Refused(Refusal::Replayed { .. })
        ));
    }
    // the honest sender resumes above its own reservation and is accepted at once
    let mut resumed = Signer::new(key(RFC_KEY), ceiling + 1);
    assert!(matches!(
        v.check(ID, &resumed.sign(ID, 0x01)),
        Verdict::Authentic { .. }
    ));
}

#[test]
fn the_freshness_wraps_its_24_transmitted_bits() {
    let start = FRESHNESS_MASK - 2;
    let mut s = Signer::new(key(RFC_KEY), start);
    let mut v = Verifier::new(ring(RFC_KEY), start - 1);
    for k in 0..6 {
        let a = s.sign(ID, 0x01);
        assert!(matches!(
            v.check(ID, &a),
            Verdict::Authentic { freshness, .. } if freshness == start + k
        ));
    }
    assert_eq!(v.last(), FRESHNESS_MASK + 3);
}

#[test]
fn a_rollover_accepts_both_keys_until_the_new_one_is_used() {
    let mut old = Signer::new(key(OTHER_KEY), 1);
    let mut new = Signer::new(key(RFC_KEY), 100);
    let mut v = Verifier::new(
        KeyRing {
            current: key(RFC_KEY),
            previous: Some(key(OTHER_KEY)),
        },
        0,
    );
    assert!(matches!(
        v.check(ID, &old.sign(ID, 0x01)),
        Verdict::Authentic {
            key: KeySlot::Previous,
            ..
        }
    ));
    assert_eq!(v.retired(), None);
    assert!(matches!(
        v.check(ID, &new.sign(ID, 0x01)),
        Verdict::Authentic {
            key: KeySlot::Current,
            ..
        }
    ));
    assert_eq!(v.retired(), Some(key(OTHER_KEY).id()));
    let mut late = Signer::new(key(OTHER_KEY), 500);
    assert_eq!(
        v.check(ID, &late.sign(ID, 0x01)),
        Verdict::Refused(Refusal::BadMac)
    );
}

proptest! {
    /// Any advance of less than 2^24 is reconstructed exactly from the low bits.
    #[test]
    fn reconstruction_recovers_any_advance_below_the_window(
        last in 0u64..(u64::MAX >> 1),
        delta in 1u64..=FRESHNESS_MASK,
    ) {
        let f = last + delta;
        prop_assert_eq!(reconstruct(last, (f & FRESHNESS_MASK) as u32), f);
    }

    /// A random MAC on a random command is refused (and a refusal never moves the reference).
    #[test]
    fn random_tags_are_refused(cmd in 0u8..=0x3f, low in 0u32..(1 << 24), mac in any::<u32>()) {
        let mut v = Verifier::new(ring(RFC_KEY), 7);
        let f = reconstruct(7, low);
        prop_assume!(mac != key(RFC_KEY).tag(ID, cmd, f));
        let a = Authenticated { command: cmd, freshness_low: low, mac };
        prop_assert!(matches!(v.check(ID, &a), Verdict::Refused(_)));
        prop_assert_eq!(v.last(), 7);
    }
}
