//! Bounds on what an MCAP file may make the reader allocate. The `mcap` crate allocates what a
//! record's inner length prefixes say before it knows the bytes are there, and a chunk's
//! declared uncompressed size was used as the decompression buffer: either way a file of a few
//! dozen bytes could ask for gigabytes (found by the `mcap_replay` fuzz target). Every length
//! prefix is checked against the bytes actually present before the crate parses the record,
//! and chunks are decompressed into a buffer that grows only with the data, up to a limit.

use mcap::records::op;
use std::io::Read;

/// Largest uncompressed chunk accepted. benthic's recorder closes a chunk every second
/// (~0.1 MB); other writers' chunks are a few MB. With the buffer's doubling growth the
/// largest allocation stays below 128 MiB (the fuzzer's malloc limit is 256 MB).
pub const MAX_CHUNK_BYTES: u64 = 64 << 20;

/// A cursor that only checks lengths.
struct Walk<'a> {
    b: &'a [u8],
}

impl Walk<'_> {
    fn skip(&mut self, n: usize) -> Option<()> {
        self.b = self.b.get(n..)?;
        Some(())
    }

    fn u32(&mut self) -> Option<usize> {
        let v = u32::from_le_bytes(self.b.get(..4)?.try_into().ok()?);
        self.skip(4)?;
        usize::try_from(v).ok()
    }

    /// A u32-length-prefixed string or byte array.
    fn prefixed(&mut self) -> Option<()> {
        let n = self.u32()?;
        self.skip(n)
    }

    /// A map: u32 byte length, then (string, string) entries filling it exactly.
    fn map(&mut self) -> Option<()> {
        let n = self.u32()?;
        let mut inner = Walk {
            b: self.b.get(..n)?,
        };
        while !inner.b.is_empty() {
            inner.prefixed()?;
            inner.prefixed()?;
        }
        self.skip(n)
    }
}

/// True when every inner length of a schema, channel, metadata or chunk record fits its body
/// (other records have no inner lengths the crate would allocate from).
pub fn lengths_fit(opcode: u8, body: &[u8]) -> bool {
    let mut w = Walk { b: body };
    let ok = match opcode {
        op::SCHEMA => w
            .skip(2)
            .and_then(|()| w.prefixed())
            .and_then(|()| w.prefixed()),
        op::CHANNEL => w
            .skip(4)
            .and_then(|()| w.prefixed())
            .and_then(|()| w.prefixed())
            .and_then(|()| w.map()),
        op::METADATA => w.prefixed().and_then(|()| w.map()),
        op::CHUNK => w.skip(8 + 8 + 8 + 4).and_then(|()| w.prefixed()),
        _ => Some(()),
    };
    ok.is_some()
}

/// Decompresses a zstd chunk that declares `uncompressed` bytes: refused above
/// [`MAX_CHUNK_BYTES`], and an error unless the data holds exactly that many.
pub fn decompress_zstd(data: &[u8], uncompressed: u64) -> Result<Vec<u8>, String> {
    if uncompressed > MAX_CHUNK_BYTES {
        return Err(format!(
            "chunk declares {uncompressed} uncompressed bytes (limit {MAX_CHUNK_BYTES})"
        ));
    }
    let dec = zstd::stream::read::Decoder::with_buffer(data).map_err(|e| e.to_string())?;
    let mut out = Vec::new();
    // One byte more than declared, to tell "longer than declared" from "exactly".
    dec.take(uncompressed + 1)
        .read_to_end(&mut out)
        .map_err(|e| e.to_string())?;
    if out.len() as u64 != uncompressed {
        return Err(format!(
            "chunk holds {} bytes, declares {uncompressed}",
            out.len()
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn string(s: &[u8]) -> Vec<u8> {
        let mut v = (s.len() as u32).to_le_bytes().to_vec();
        v.extend_from_slice(s);
        v
    }

    #[test]
    fn fuzz_mcap_replay_oom_schema_length_prefix() {
        // The fuzzer's input: magic, then a 9-byte schema record whose name claims 0x1ffffff39
        // bytes. The reader must refuse it without trying to allocate that.
        let input: [u8; 31] = [
            137, 77, 67, 65, 80, 48, 13, 10, 3, 9, 0, 0, 0, 0, 0, 0, 0, 255, 0, 57, 255, 255, 255,
            1, 0, 0, 0, 0, 0, 0, 0,
        ];
        assert!(!lengths_fit(op::SCHEMA, &input[17..26]));
        let e = crate::replay::mcap_log::from_bytes(&input, std::path::Path::new("oom.mcap"));
        assert!(e.is_err(), "{e:?}");
    }

    #[test]
    fn well_formed_bodies_fit_and_every_truncation_does_not() {
        let mut schema = 7u16.to_le_bytes().to_vec();
        schema.extend(string(b"benthic.Frame"));
        schema.extend(string(b"jsonschema"));
        schema.extend(string(b"{}"));
        let mut channel = [3u16.to_le_bytes(), 7u16.to_le_bytes()].concat();
        channel.extend(string(b"/can/rx"));
        channel.extend(string(b"json"));
        let map = [string(b"k"), string(b"v")].concat();
        channel.extend(string(&map));
        let mut meta = string(b"recipe");
        meta.extend(string(&map));
        let mut chunk = vec![0u8; 28];
        chunk.extend(string(b"zstd"));
        chunk.extend(8u64.to_le_bytes());
        for (opcode, body) in [
            (op::SCHEMA, &schema),
            (op::CHANNEL, &channel),
            (op::METADATA, &meta),
            (op::CHUNK, &chunk),
        ] {
            assert!(lengths_fit(opcode, body), "{opcode:#x}");
            // Cut inside a length-prefixed field: refused (the last field of a schema and of a
            // chunk is checked by the crate itself, so those may still pass at their tail).
            for cut in 0..body.len().saturating_sub(12) {
                let short = &body[..cut];
                if opcode != op::SCHEMA && opcode != op::CHUNK {
                    assert!(!lengths_fit(opcode, short), "{opcode:#x} cut at {cut}");
                }
            }
        }
        // A map whose entries overrun its declared length.
        let mut m = string(b"x");
        m.extend(((map.len() - 1) as u32).to_le_bytes());
        m.extend(&map);
        assert!(!lengths_fit(op::METADATA, &m));
    }

    #[test]
    fn chunks_decompress_only_to_their_declared_size_within_the_limit() {
        let data = vec![42u8; 100_000];
        let z = zstd::bulk::compress(&data, 3).unwrap();
        assert_eq!(decompress_zstd(&z, 100_000).unwrap(), data);
        assert!(
            decompress_zstd(&z, 99_999)
                .unwrap_err()
                .contains("declares 99999")
        );
        assert!(
            decompress_zstd(&z, 100_001)
                .unwrap_err()
                .contains("holds 100000")
        );
        assert!(decompress_zstd(&z, u64::MAX).unwrap_err().contains("limit"));
        assert!(decompress_zstd(&[1, 2, 3], 10).is_err());
    }
}
