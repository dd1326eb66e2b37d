//! The mission progress frame (`MissionProgress`): its typed form and the codec's encode of it
//! (decoding is with every other frame, in `frame.rs`).

use super::{FrameError, RawFrame};
use crate::wire::dbc::{Codec, MessageKind};
pub use crate::wire::values::ResumeState;

/// How far the mission has got, and where it started from (`MissionProgress`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionProgress {
    /// Planned route driven so far (m); the resume point while the choice is pending.
    pub progress_m: f64,
    pub route_length_m: f64,
    pub resume: ResumeState,
    pub segments_completed: u16,
}

/// DBC range of `Progress` and `RouteLength` (m).
pub const PROGRESS_LIMIT_M: f64 = 838_860.75;
/// DBC range of `SegmentsCompleted`.
pub const SEGMENTS_LIMIT: u16 = 4095;

impl MissionProgress {
    /// The values limited to what the frame can carry (a route longer than 838 km reads as that
    /// much; a non-finite length as 0).
    pub fn limited(self) -> Self {
        let lim = |m: f64| {
            if m.is_finite() {
                m.clamp(0.0, PROGRESS_LIMIT_M)
            } else {
                0.0
            }
        };
        Self {
            progress_m: lim(self.progress_m),
            route_length_m: lim(self.route_length_m),
            segments_completed: self.segments_completed.min(SEGMENTS_LIMIT),
            ..self
        }
    }
}

impl Codec {
    pub fn encode_progress(&self, p: &MissionProgress) -> Result<RawFrame, FrameError> {
        let values = [
            p.progress_m,
            p.route_length_m,
            p.resume as i64 as f64,
            f64::from(p.segments_completed),
        ];
        self.finish_encode(self.encode_values(MessageKind::MissionProgress, &values))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::frame::Decoded;
    use proptest::prelude::*;
    use std::time::Duration;

    fn codec() -> Codec {
        Codec::embedded().expect("embedded DBC")
    }

    #[test]
    fn a_pending_resume_point_crosses_the_frame_to_5_cm() {
        let c = codec();
        let p = MissionProgress {
            progress_m: 512.337,
            route_length_m: 10_240.0,
            resume: ResumeState::Pending,
            segments_completed: 7,
        };
        let f = c.encode_progress(&p).expect("encodes");
        assert_eq!((f.id, f.len), (0x201, 8));
        let Ok(Decoded::Progress(back)) = c.decode(&f, Duration::ZERO) else {
            panic!("not a progress frame: {f}");
        };
        assert!((back.progress_m - 512.35).abs() < 1e-9, "{back:?}");
        assert_eq!(back.route_length_m, 10_240.0);
        assert_eq!(
            (back.resume, back.segments_completed),
            (ResumeState::Pending, 7)
        );
    }

    #[test]
    fn limited_keeps_what_the_frame_cannot_carry_encodable() {
        let c = codec();
        let p = MissionProgress {
            progress_m: f64::NAN,
            route_length_m: 2.0e6,
            resume: ResumeState::Resumed,
            segments_completed: 9000,
        };
        assert!(c.encode_progress(&p).is_err(), "out of range unlimited");
        let l = p.limited();
        assert_eq!(
            (l.progress_m, l.route_length_m, l.segments_completed),
            (0.0, PROGRESS_LIMIT_M, SEGMENTS_LIMIT)
        );
        assert!(c.encode_progress(&l).is_ok());
    }

    proptest! {
        #[test]
        fn every_frame_the_range_allows_round_trips(
            progress in 0.0f64..=PROGRESS_LIMIT_M,
            length in 0.0f64..=PROGRESS_LIMIT_M,
            state in 0usize..6,
            segments in 0u16..=SEGMENTS_LIMIT,
        ) {
            let c = codec();
            let p = MissionProgress {
                progress_m: progress,
                route_length_m: length,
                resume: ResumeState::ALL[state],
                segments_completed: segments,
            };
            let f = c.encode_progress(&p).expect("in range");
            let Ok(Decoded::Progress(back)) = c.decode(&f, Duration::ZERO) else {
                panic!("not decoded: {f}");
            };
            prop_assert!((back.progress_m - progress).abs() <= 0.025 + 1e-9);
            prop_assert!((back.route_length_m - length).abs() <= 0.025 + 1e-9);
            prop_assert_eq!((back.resume, back.segments_completed), (p.resume, segments));
            // and the frame re-encodes to itself
            prop_assert_eq!(c.encode_progress(&back).expect("in range"), f);
        }
    }
}
