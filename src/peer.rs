//! Which end of a UDP peer of the box is real: the part of the firmware file that the
//! peers' own config sections (`vision`, `dvrk`) share. A leaf module, so they need not import
//! `config`.

use serde::Deserialize;

/// What stands at the other end of a UDP peer of the box (the camera's tracker, the dVRK's
/// streamer): `vision.backend` and `dvrk.backend`, as `can.backend` says it for the drives.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PeerBackend {
    /// The simulator stands in for the peer (its model: the `--sim-config` settings).
    #[default]
    Sim,
    /// The real peer, over UDP.
    Udp,
}
