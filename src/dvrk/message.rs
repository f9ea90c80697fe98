//! The CRTK messages exchanged with a dVRK arm through the sawSocketStreamer: commands sent
//! to the arm and the arm state it reports, as plain `Copy` values.
//!
//! Owns the vocabulary only (no wire format, no I/O): a Cartesian frame in metres with its
//! rotation matrix, the four commands, the CRTK operating state (`prmOperatingState`), and
//! the rotation check shared by the encoder, the decoder and the simulated arm.

use serde::{Deserialize, Serialize};
use std::fmt;

/// A Cartesian pose as the streamer serialises a cisst `vctFrm3`: a row-major 3×3 rotation
/// matrix and a translation in metres, both in the arm's base (reference) frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ArmPose {
    #[serde(rename = "Rotation")]
    pub rotation: [[f64; 3]; 3],
    #[serde(rename = "Translation")]
    pub translation: [f64; 3],
}

/// Largest deviation of RᵀR from the identity accepted for a rotation the controller sends.
pub const SEND_ROTATION_TOLERANCE: f64 = 1e-6;
/// Largest deviation accepted for a rotation the arm reports (it prints 17 digits, but it may
/// run its own re-orthonormalisation on a longer cycle).
pub const RECEIVE_ROTATION_TOLERANCE: f64 = 1e-4;

impl ArmPose {
    /// The identity rotation at `translation`.
    pub fn from_translation(translation: [f64; 3]) -> ArmPose {
        ArmPose {
            rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            translation,
        }
    }

    /// Every element is finite.
    pub fn is_finite(&self) -> bool {
        self.rotation.iter().flatten().all(|v| v.is_finite())
            && self.translation.iter().all(|v| v.is_finite())
    }

    /// The rotation is a proper rotation: RᵀR = I within `tolerance` element-wise and
    /// det R > 0. False for any non-finite element.
    pub fn is_rotation(&self, tolerance: f64) -> bool {
        let r = &self.rotation;
        for i in 0..3 {
            for j in 0..3 {
                let dot: f64 = (0..3).map(|k| r[k][i] * r[k][j]).sum();
                let expected = if i == j { 1.0 } else { 0.0 };
                let err = (dot - expected).abs();
                if err.is_nan() || err > tolerance {
                    return false;
                }
            }
        }
        let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
            - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
        det > 0.0
    }
}

/// A command to the arm, named as in CRTK.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// Plan and execute a trajectory to the goal; the arm is busy until it arrives.
    MoveCp(ArmPose),
    /// Track this set-point now (streamed, no trajectory, never busy).
    ServoCp(ArmPose),
    /// Move the jaw to this opening angle in rad (a trajectory; busy until it arrives).
    JawMoveJp(f64),
    /// Stop where the arm is (a void command: the payload is ignored).
    Hold,
}

/// Which command, without its payload; `name()` is the streamer's command name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CommandKind {
    MoveCp,
    ServoCp,
    JawMoveJp,
    Hold,
}

impl CommandKind {
    /// The command's name on the wire and in the streamer configuration.
    pub fn name(self) -> &'static str {
        match self {
            CommandKind::MoveCp => "move_cp",
            CommandKind::ServoCp => "servo_cp",
            CommandKind::JawMoveJp => "jaw/move_jp",
            CommandKind::Hold => "hold",
        }
    }

    /// Whether the client waits for a completion of this command: moves complete at the
    /// arm's busy → idle transition, `hold` at the first idle report; `servo_cp` never.
    pub fn is_tracked(self) -> bool {
        !matches!(self, CommandKind::ServoCp)
    }

    pub(crate) fn to_code(self) -> u64 {
        match self {
            CommandKind::MoveCp => 1,
            CommandKind::ServoCp => 2,
            CommandKind::JawMoveJp => 3,
            CommandKind::Hold => 4,
        }
    }

    pub(crate) fn from_code(code: u64) -> Option<CommandKind> {
        match code {
            1 => Some(CommandKind::MoveCp),
            2 => Some(CommandKind::ServoCp),
            3 => Some(CommandKind::JawMoveJp),
            4 => Some(CommandKind::Hold),
            _ => None,
        }
    }
}

impl fmt::Display for CommandKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl Command {
    pub fn kind(&self) -> CommandKind {
        match self {
            Command::MoveCp(_) => CommandKind::MoveCp,
            Command::ServoCp(_) => CommandKind::ServoCp,
            Command::JawMoveJp(_) => CommandKind::JawMoveJp,
            Command::Hold => CommandKind::Hold,
        }
    }
}

/// The CRTK meta-state (`prmOperatingState::StateType`); on the wire it is the enum's
/// integer value (cisst serialises enums as `int`), 0 to 4 in this order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ArmMode {
    Undefined,
    Disabled,
    Enabled,
    Paused,
    Fault,
}

impl ArmMode {
    /// The cisst enum value.
    pub fn code(self) -> u8 {
        match self {
            ArmMode::Undefined => 0,
            ArmMode::Disabled => 1,
            ArmMode::Enabled => 2,
            ArmMode::Paused => 3,
            ArmMode::Fault => 4,
        }
    }

    pub fn from_code(code: u64) -> Option<ArmMode> {
        match code {
            0 => Some(ArmMode::Undefined),
            1 => Some(ArmMode::Disabled),
            2 => Some(ArmMode::Enabled),
            3 => Some(ArmMode::Paused),
            4 => Some(ArmMode::Fault),
            _ => None,
        }
    }

    /// The cisst enum name (`StateTypeToString`), also accepted on the wire.
    pub fn name(self) -> &'static str {
        match self {
            ArmMode::Undefined => "UNDEFINED",
            ArmMode::Disabled => "DISABLED",
            ArmMode::Enabled => "ENABLED",
            ArmMode::Paused => "PAUSED",
            ArmMode::Fault => "FAULT",
        }
    }

    pub fn from_name(name: &str) -> Option<ArmMode> {
        [
            ArmMode::Undefined,
            ArmMode::Disabled,
            ArmMode::Enabled,
            ArmMode::Paused,
            ArmMode::Fault,
        ]
        .into_iter()
        .find(|m| m.name() == name)
    }
}

impl fmt::Display for ArmMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The arm's `operating_state` (State, IsHomed, IsBusy).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OperatingState {
    pub mode: ArmMode,
    pub is_homed: bool,
    pub is_busy: bool,
}

impl OperatingState {
    /// Enabled and homed: the arm accepts motion commands.
    pub fn is_ready(&self) -> bool {
        self.mode == ArmMode::Enabled && self.is_homed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_check_rejects_scaled_reflected_and_nan_matrices() {
        let mut f = ArmPose::from_translation([0.0, 0.0, -0.1]);
        assert!(f.is_rotation(SEND_ROTATION_TOLERANCE));
        let (s, c) = (0.3f64.sin(), 0.3f64.cos());
        f.rotation = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
        assert!(f.is_rotation(SEND_ROTATION_TOLERANCE));
        f.rotation[2][2] = -1.0;
        assert!(!f.is_rotation(SEND_ROTATION_TOLERANCE), "reflection");
        f.rotation[2][2] = 1.01;
        assert!(!f.is_rotation(SEND_ROTATION_TOLERANCE), "scaled");
        f.rotation[2][2] = f64::NAN;
        assert!(!f.is_rotation(SEND_ROTATION_TOLERANCE) && !f.is_finite());
    }

    #[test]
    fn codes_and_names_round_trip() {
        for code in 0..5 {
            let m = ArmMode::from_code(code).unwrap();
            assert_eq!(u64::from(m.code()), code);
            assert_eq!(ArmMode::from_name(m.name()), Some(m));
        }
        assert_eq!(ArmMode::from_code(5), None);
        for k in [
            CommandKind::MoveCp,
            CommandKind::ServoCp,
            CommandKind::JawMoveJp,
            CommandKind::Hold,
        ] {
            assert_eq!(CommandKind::from_code(k.to_code()), Some(k));
        }
        assert_eq!(CommandKind::from_code(0), None);
        assert!(!CommandKind::ServoCp.is_tracked() && CommandKind::Hold.is_tracked());
    }
}
