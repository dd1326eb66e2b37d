//! libFuzzer target: the file parsers (scenario, calibration, terrain, chassis log, DBC); the
//! first byte picks the parser, the rest is the file.
#![no_main]

use benthic::calibrate::{InputKind, parse_log};
use benthic::correction::Calibration;
use benthic::wire::dbc::Codec;
use benthic::route::terrain::Terrain;
use benthic::scenario::Scenario;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&which, rest)) = data.split_first() else {
        return;
    };
    let text = String::from_utf8_lossy(rest);
    match which % 5 {
        0 => drop(Scenario::from_toml_str(&text, "fuzz.toml")),
        1 => drop(Calibration::from_toml_str(&text, "fuzz.toml")),
        2 => {
            if let Ok(t) = Terrain::from_asc_str(&text, "fuzz.asc") {
                drop(t.slope_map_deg());
            }
        }
        3 => drop(parse_log(&text, "fuzz.csv", InputKind::Auto)),
        _ => drop(Codec::from_dbc_str(&text, "fuzz.dbc")),
    }
});
