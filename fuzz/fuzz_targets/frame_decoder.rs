//! libFuzzer target: one CAN frame (id, DLC, payload) through the DBC decoder.
#![no_main]

use benthic::inputs::SensorInput;
use benthic::wire::dbc::Codec;
use benthic::wire::frame::{Decoded, RawFrame};
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;
use std::time::Duration;

fn codec() -> &'static std::sync::Mutex<Codec> {
    static C: OnceLock<std::sync::Mutex<Codec>> = OnceLock::new();
    C.get_or_init(|| std::sync::Mutex::new(Codec::embedded().expect("embedded DBC")))
}

fuzz_target!(|data: &[u8]| {
    if data.len() < 3 {
        return;
    }
    let id = u16::from_le_bytes([data[0], data[1]]) & 0x7FF;
    let len = usize::from(data[2] % 9).min(data.len() - 3);
    let Some(mut f) = RawFrame::new(id, &data[3..3 + len]) else {
        return;
    };
    // Bytes past the DLC arrive as garbage on a real bus.
    for (i, b) in data.iter().skip(3 + len).take(8 - len).enumerate() {
        f.data[len + i] = *b;
    }
    let c = codec().lock().unwrap_or_else(|e| e.into_inner());
    if let Ok(d) = c.decode(&f, Duration::from_millis(1)) {
        let ok = match d {
            Decoded::Sensor(SensorInput::Encoder {
                wheel_speed_rad_s, ..
            }) => wheel_speed_rad_s.is_finite(),
            Decoded::Sensor(SensorInput::InsAttitude { heading_rad, .. }) => heading_rad.is_finite(),
            Decoded::Sensor(SensorInput::InsPosition { east_m, north_m, .. })
            | Decoded::Sensor(SensorInput::UsblFix { east_m, north_m, .. }) => {
                east_m.is_finite() && north_m.is_finite()
            }
            Decoded::Setpoint(s) => s.left_rad_s.is_finite() && s.right_rad_s.is_finite(),
            Decoded::Progress(p) => {
                p.progress_m.is_finite() && p.progress_m >= 0.0 && p.route_length_m.is_finite()
            }
            Decoded::Command(_) | Decoded::Status(_) => true,
        };
        assert!(ok, "non-finite value decoded from {f:?}");
    }
});
