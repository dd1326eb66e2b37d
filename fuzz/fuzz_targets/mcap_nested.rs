//! libFuzzer target: nested MCAP structures with valid framing. The input is a program that
//! opens and closes chunks (to any depth), writes records of any opcode and body, and ends the
//! file with or without a footer; every chunk gets its true length, size and CRC, so the reader
//! gets past the integrity checks to its structural ones (a chunk inside a chunk, records that
//! run past a chunk, unknown opcodes) — where a recursive walk once overflowed its stack.
#![no_main]

use benthic::replay::mcap_log::from_bytes;
use libfuzzer_sys::fuzz_target;
use std::path::Path;

const MAGIC: &[u8] = b"\x89MCAP0\r\n";

fn record(op: u8, body: &[u8]) -> Vec<u8> {
    let mut r = vec![op];
    r.extend_from_slice(&(body.len() as u64).to_le_bytes());
    r.extend_from_slice(body);
    r
}

fn chunk(inner: &[u8]) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend_from_slice(&0u64.to_le_bytes());
    b.extend_from_slice(&0u64.to_le_bytes());
    b.extend_from_slice(&(inner.len() as u64).to_le_bytes());
    b.extend_from_slice(&crc32fast::hash(inner).to_le_bytes());
    b.extend_from_slice(&0u32.to_le_bytes()); // compression "" (none)
    b.extend_from_slice(&(inner.len() as u64).to_le_bytes());
    b.extend_from_slice(inner);
    record(0x06, &b)
}

fuzz_target!(|data: &[u8]| {
    let mut stack: Vec<Vec<u8>> = vec![record(0x01, &[0, 0, 0, 0, 0, 0, 0, 0])];
    let mut i = 0;
    while i < data.len() && stack.len() < 100_000 {
        let op = data[i];
        i += 1;
        match op % 4 {
            0 => stack.push(Vec::new()),
            1 if stack.len() > 1 => {
                let inner = stack.pop().unwrap_or_default();
                let c = chunk(&inner);
                if let Some(top) = stack.last_mut() {
                    top.extend_from_slice(&c);
                }
            }
            _ => {
                let opcode = data.get(i).copied().unwrap_or(0);
                let len = usize::from(data.get(i + 1).copied().unwrap_or(0));
                let body = data.get(i + 2..(i + 2 + len).min(data.len())).unwrap_or(&[]);
                i += 2 + body.len();
                if let Some(top) = stack.last_mut() {
                    top.extend_from_slice(&record(opcode, body));
                }
            }
        }
    }
    // Unclosed chunks close at the end (the deepest first).
    while stack.len() > 1 {
        let inner = stack.pop().unwrap_or_default();
        let c = chunk(&inner);
        if let Some(top) = stack.last_mut() {
            top.extend_from_slice(&c);
        }
    }
    let mut file = MAGIC.to_vec();
    file.extend_from_slice(&stack[0]);
    if data.first().is_some_and(|b| b & 0x80 != 0) {
        let mut footer = Vec::new();
        footer.extend_from_slice(&[0u8; 20]);
        file.extend_from_slice(&record(0x02, &footer));
        file.extend_from_slice(MAGIC);
    }
    let _ = from_bytes(&file, Path::new("fuzz.mcap"));
});
