//! libFuzzer target: the MCAP reader path of `benthic replay` (records, chunks, channels,
//! the recipe metadata and the JSON frames on /can/rx, /can/tx) on arbitrary bytes — seeded with
//! real recordings, so most inputs are damaged recordings rather than noise.
#![no_main]

use benthic::replay::mcap_log::from_bytes;
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    if let Ok(log) = from_bytes(data, Path::new("fuzz.mcap")) {
        // What a replay would do next with it: every event has a time, outputs pair with ticks.
        assert!(log.outputs.len() <= log.events.len());
    }
});
