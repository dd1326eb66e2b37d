//! CRC-8/SAE-J1850 and the frame-protection checksum of benthic's safety-relevant CAN frames.
//!
//! Algorithm: CRC-8/SAE-J1850 as catalogued (and as AUTOSAR's `Crc_CalculateCRC8`): width 8,
//! polynomial 0x1D, init 0xFF, no reflection, final XOR 0xFF, check("123456789") = 0x4B.
//! It detects every single-bit and every odd-weight error, and every burst up to 8 bits.
//!
//! Frame checksum: like AUTOSAR E2E profiles, the data id is part of the protected data, so a
//! payload delivered under the wrong identifier (a gateway mix-up, a mis-configured sender) fails
//! the check instead of being read as a different message. The bytes fed to the CRC are
//! `[id & 0xFF, id >> 8]` followed by the payload bytes in order, skipping the CRC byte itself.

/// CRC-8/SAE-J1850 generator polynomial (x^8 + x^4 + x^3 + x^2 + 1, normal form).
pub const POLY: u8 = 0x1D;
const INIT: u8 = 0xFF;
const XOR_OUT: u8 = 0xFF;

// Table-driven because the codec runs this on every setpoint and command frame; the table is
// built at compile time from the polynomial so there is no hand-typed constant table to get wrong.
const TABLE: [u8; 256] = build_table();

const fn build_table() -> [u8; 256] {
    let mut table = [0u8; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u8;
        let mut bit = 0;
        while bit < 8 {
            c = if c & 0x80 != 0 {
                (c << 1) ^ POLY
            } else {
                c << 1
            };
            bit += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
}

fn update(mut crc: u8, bytes: &[u8]) -> u8 {
    for &b in bytes {
        crc = TABLE[usize::from(crc ^ b)];
    }
    crc
}

/// CRC-8/SAE-J1850 of `bytes`.
pub fn crc8_sae_j1850(bytes: &[u8]) -> u8 {
    update(INIT, bytes) ^ XOR_OUT
}

/// Checksum of one protected frame: the 11-bit id (two bytes, little-endian), then `payload`
/// without the byte at `crc_index`. A `crc_index` past the payload just protects the whole payload.
pub fn frame_crc(id: u16, payload: &[u8], crc_index: usize) -> u8 {
    let mut crc = update(INIT, &id.to_le_bytes());
    for (i, &b) in payload.iter().enumerate() {
        if i != crc_index {
            crc = TABLE[usize::from(crc ^ b)];
        }
    }
    crc ^ XOR_OUT
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_value_of_the_catalogue() {
        assert_eq!(crc8_sae_j1850(b"123456789"), 0x4B);
    }

    #[test]
    fn autosar_crc_library_vectors() {
        // AUTOSAR SWS CRC Library, Crc_CalculateCRC8 (SAE J1850) test table.
        let cases: [(&[u8], u8); 7] = [
            (&[0x00, 0x00, 0x00, 0x00], 0x59),
            (&[0xF2, 0x01, 0x83], 0x37),
            (&[0x0F, 0xAA, 0x00, 0x55], 0x79),
            (&[0x00, 0xFF, 0x55, 0x11], 0xB8),
            (
                &[0x33, 0x22, 0x55, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE, 0xFF],
                0xCB,
            ),
            (&[0x92, 0x6B, 0x55], 0x8C),
            (&[0xFF, 0xFF, 0xFF, 0xFF], 0x74),
        ];
        for (data, want) in cases {
            assert_eq!(crc8_sae_j1850(data), want, "data {data:02X?}");
        }
    }

    #[test]
    fn bitwise_and_table_implementations_agree() {
        fn bitwise(bytes: &[u8]) -> u8 {
            let mut c = INIT;
            for &b in bytes {
                c ^= b;
                for _ in 0..8 {
                    c = if c & 0x80 != 0 {
                        (c << 1) ^ POLY
                    } else {
                        c << 1
                    };
                }
            }
            c ^ XOR_OUT
        }
        let data: Vec<u8> = (0u16..600)
            .map(|i| (i.wrapping_mul(37) ^ (i >> 3)) as u8)
            .collect();
        for n in 0..data.len() {
            assert_eq!(
                crc8_sae_j1850(&data[..n]),
                bitwise(&data[..n]),
                "length {n}"
            );
        }
    }

    #[test]
    fn frame_crc_covers_the_id_and_skips_the_crc_byte() {
        let payload = [0x10, 0x27, 0xF0, 0xD8, 0x13, 0xAB];
        let plain = crc8_sae_j1850(&[0x20, 0x00, 0x10, 0x27, 0xF0, 0xD8, 0x13]);
        assert_eq!(frame_crc(0x020, &payload, 5), plain);
        // The byte at the CRC position does not influence the checksum ...
        let mut other = payload;
        other[5] = 0x00;
        assert_eq!(frame_crc(0x020, &other, 5), plain);
        // ... the identifier does.
        assert_ne!(frame_crc(0x021, &payload, 5), plain);
        assert_ne!(frame_crc(0x120, &payload, 5), plain);
    }
}
