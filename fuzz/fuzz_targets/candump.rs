//! libFuzzer target: the candump log parser (`candump -l` / `canplayer` format) and its
//! formatter: any text parses or fails cleanly, and every line it accepts prints back to a line
//! that parses to the same frame.
#![no_main]

use benthic::wire::candump::{parse_line, parse_log};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(lines) = parse_log(&text) {
        for l in &lines {
            let printed = l.to_string();
            let back = parse_line(&printed, 1)
                .unwrap_or_else(|e| panic!("formatted line {printed:?} does not parse: {e}"))
                .unwrap_or_else(|| panic!("formatted line {printed:?} parsed as blank"));
            assert_eq!(&back, l, "round trip of {printed:?}");
        }
    }
});
