//! The surface command frame (`SurfaceCommand`): its typed form, the command byte the MAC
//! covers, and the codec's encode, sign and EStop-read of it (the MAC and freshness themselves
//! are `crate::auth`'s).

use super::{FrameError, RawFrame, flag};
pub use crate::inputs::{SurfaceCommand, command_byte};
use crate::wire::dbc::{Codec, MessageKind};
use crate::wire::values::ModeRequest;

impl Codec {
    /// `SurfaceCommand` with the freshness and MAC it carries (see [`Codec::sign_command`]).
    pub fn encode_command(&self, c: &SurfaceCommand) -> Result<RawFrame, FrameError> {
        let values = [
            c.mode_request as i64 as f64,
            flag(c.estop),
            flag(c.clear_estop),
            f64::from(c.freshness_low),
            f64::from(c.mac),
        ];
        self.finish_encode(self.encode_values(MessageKind::SurfaceCommand, &values))
    }

    /// Whether `f`, on the command identifier, has its EStop signal set: read even when the
    /// frame is otherwise undecodable (wrong DLC, a bad signal), since an EStop is always
    /// honoured. Only bits inside the frame's length count.
    pub fn estop_asserted(&self, f: &RawFrame) -> bool {
        let m = self.message(MessageKind::SurfaceCommand);
        if f.id != m.id {
            return false;
        }
        m.signals.iter().any(|s| {
            s.name == "EStop"
                && u32::from(s.start_bit) + u32::from(s.len) <= u32::from(f.len.min(8)) * 8
                && s.extract(&f.data) != 0
        })
    }

    /// The identifier the command MAC covers (this contract's `SurfaceCommand`).
    pub fn command_id(&self) -> u16 {
        self.message(MessageKind::SurfaceCommand).id
    }

    /// An authenticated `SurfaceCommand`: `signer`'s next freshness value and its MAC.
    pub fn sign_command(
        &self,
        mode_request: ModeRequest,
        estop: bool,
        clear_estop: bool,
        signer: &mut crate::auth::Signer,
    ) -> Result<RawFrame, FrameError> {
        let byte = command_byte(mode_request, estop, clear_estop);
        let a = signer.sign(self.command_id(), byte);
        self.encode_command(&SurfaceCommand {
            mode_request,
            estop,
            clear_estop,
            freshness_low: a.freshness_low,
            mac: a.mac,
        })
    }
}
