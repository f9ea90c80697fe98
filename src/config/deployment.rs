//! `[deployment]`: which parts of the controller box must be real hardware, and the one line
//! that says, at start, which parts are real and which are simulated.
//!
//! On the box a simulated part standing in for a real one is a hazard that shows nowhere: a
//! simulated camera sees the motion the profile commands, not the one the platform makes, and
//! a simulated arm completes every cut. So a box config names the parts it needs real
//! (`require_real = ["can", "camera", "arm"]`); a config or command line that would simulate
//! one of them is refused before anything starts. Simulation is then opt-in: it takes
//! removing the part from `require_real` as well as selecting the simulator.

use serde::Deserialize;

pub use crate::peer::PeerBackend;

use crate::can::Backend;
use crate::dvrk::DvrkConfig;

/// A part of the box that has a simulated stand-in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Part {
    /// The CAN bus and the platform's drives.
    Can,
    /// The vision input (a tracker sending observation datagrams).
    Camera,
    /// The dVRK arm behind its streamer.
    Arm,
}

impl Part {
    /// The key a config sets to choose the real part or its simulator.
    fn selector(self) -> &'static str {
        match self {
            Part::Can => "can.backend",
            Part::Camera => "vision.backend",
            Part::Arm => "dvrk.backend",
        }
    }

    fn label(self) -> &'static str {
        match self {
            Part::Can => "CAN drives",
            Part::Camera => "camera",
            Part::Arm => "dVRK arm",
        }
    }

    fn name(self) -> &'static str {
        match self {
            Part::Can => "can",
            Part::Camera => "camera",
            Part::Arm => "arm",
        }
    }
}

/// Whether one part is real, and what it is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PartStatus {
    pub part: Part,
    pub real: bool,
    /// The device or address of a real part, or what simulates it.
    pub detail: String,
}

/// The three parts as `can` (the config's backend or a `--can` override), `camera`
/// (`vision.backend`) and the arm config select them.
pub fn parts(can: &Backend, camera: PeerBackend, dvrk: &DvrkConfig) -> [PartStatus; 3] {
    let can_status = match can {
        Backend::Sim => PartStatus {
            part: Part::Can,
            real: false,
            detail: "six simulated CiA 402 drives".to_string(),
        },
        Backend::Slcan { path } => PartStatus {
            part: Part::Can,
            real: true,
            detail: format!("slcan:{}", path.display()),
        },
        Backend::SocketCan { iface } => PartStatus {
            part: Part::Can,
            real: true,
            detail: format!("socketcan:{iface}"),
        },
    };
    let camera_status = PartStatus {
        part: Part::Camera,
        real: camera == PeerBackend::Udp,
        detail: match camera {
            PeerBackend::Sim => "simulated camera".to_string(),
            PeerBackend::Udp => "observation datagrams from a tracker".to_string(),
        },
    };
    let arm_status = PartStatus {
        part: Part::Arm,
        real: dvrk.backend == PeerBackend::Udp,
        detail: match dvrk.backend {
            PeerBackend::Sim => "simulated arm".to_string(),
            PeerBackend::Udp => format!("{} through the streamer at {}", dvrk.arm, dvrk.streamer),
        },
    };
    [can_status, camera_status, arm_status]
}

/// One line naming each part in `parts`, real or simulated, for the start of a run.
pub fn banner(parts: &[PartStatus]) -> String {
    let items: Vec<String> = parts
        .iter()
        .map(|p| {
            let kind = if p.real { "real" } else { "SIMULATED" };
            format!("{} {kind} ({})", p.part.label(), p.detail)
        })
        .collect();
    format!("parts: {}", items.join(", "))
}

/// The `[deployment]` section.
#[derive(Debug, Clone, Default, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeploymentConfig {
    /// Parts that must be real; a simulated one is refused. Empty (the default): any.
    #[serde(default)]
    pub require_real: Vec<Part>,
}

impl DeploymentConfig {
    /// The list itself: no part twice. (key path relative to `deployment`, reason).
    pub fn validate(&self) -> Result<(), (String, String)> {
        for (i, part) in self.require_real.iter().enumerate() {
            if self.require_real[..i].contains(part) {
                return Err((
                    "require_real".to_string(),
                    format!("names `{}` twice", part.name()),
                ));
            }
        }
        Ok(())
    }

    /// Every required part among `parts` is real; else the first that is not, with the key
    /// that selected its simulator. Parts not in `parts` (a command that does not use them)
    /// are not checked.
    pub fn check(&self, parts: &[PartStatus]) -> Result<(), (String, String)> {
        let simulated = parts
            .iter()
            .find(|p| !p.real && self.require_real.contains(&p.part));
        match simulated {
            None => Ok(()),
            Some(p) => Err((
                "require_real".to_string(),
                format!(
                    "requires a real `{}`, but {} selects the {}",
                    p.part.name(),
                    p.part.selector(),
                    p.detail
                ),
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn all_simulated() -> [PartStatus; 3] {
        parts(&Backend::Sim, PeerBackend::Sim, &DvrkConfig::default())
    }

    fn all_real() -> [PartStatus; 3] {
        let dvrk = DvrkConfig {
            backend: PeerBackend::Udp,
            ..DvrkConfig::default()
        };
        parts(
            &Backend::Slcan {
                path: PathBuf::from("/dev/ttyACM0"),
            },
            PeerBackend::Udp,
            &dvrk,
        )
    }

    fn requiring(parts: &[Part]) -> DeploymentConfig {
        DeploymentConfig {
            require_real: parts.to_vec(),
        }
    }

    #[test]
    fn each_part_reports_what_selects_it() {
        let sim = all_simulated();
        assert!(sim.iter().all(|p| !p.real));
        let real = all_real();
        assert!(real.iter().all(|p| p.real));
        assert_eq!(real[0].detail, "slcan:/dev/ttyACM0");
        let socketcan = parts(
            &Backend::SocketCan {
                iface: "can0".to_string(),
            },
            PeerBackend::Sim,
            &DvrkConfig::default(),
        );
        assert!(socketcan[0].real && !socketcan[1].real && !socketcan[2].real);
        assert_eq!(socketcan[0].detail, "socketcan:can0");
    }

    #[test]
    fn the_banner_names_every_part_and_shouts_simulated_ones() {
        let line = banner(&all_simulated());
        assert!(line.starts_with("parts: CAN drives SIMULATED ("), "{line}");
        assert!(line.contains("camera SIMULATED ("), "{line}");
        assert!(
            line.contains("dVRK arm SIMULATED (simulated arm)"),
            "{line}"
        );
        let line = banner(&all_real());
        assert!(!line.contains("SIMULATED"), "{line}");
        assert!(
            line.contains("CAN drives real (slcan:/dev/ttyACM0)"),
            "{line}"
        );
        assert!(
            line.contains("dVRK arm real (PSM1 through the streamer at"),
            "{line}"
        );
    }

    #[test]
    fn a_required_part_that_is_simulated_is_refused_with_its_selector() {
        let (key, reason) = requiring(&[Part::Can, Part::Camera, Part::Arm])
            .check(&all_simulated())
            .unwrap_err();
        assert_eq!(key, "require_real");
        assert!(
            reason.contains("real `can`") && reason.contains("can.backend"),
            "{reason}"
        );
        let mut mixed = all_real();
        mixed[2] = all_simulated()[2].clone();
        let (_, reason) = requiring(&[Part::Arm]).check(&mixed).unwrap_err();
        assert!(
            reason.contains("real `arm`") && reason.contains("dvrk.backend"),
            "{reason}"
        );
        let (_, reason) = requiring(&[Part::Camera])
            .check(&all_simulated()[1..2])
            .unwrap_err();
        assert!(reason.contains("vision.backend"), "{reason}");
    }

    #[test]
    fn real_parts_unrequired_parts_and_unused_parts_pass() {
        let every = requiring(&[Part::Can, Part::Camera, Part::Arm]);
        assert_eq!(every.check(&all_real()), Ok(()));
        assert_eq!(DeploymentConfig::default().check(&all_simulated()), Ok(()));
        // `platform` uses only the CAN part: the simulated camera and arm are not its concern.
        let mut platform_only = all_real();
        platform_only[1] = all_simulated()[1].clone();
        assert_eq!(every.check(&platform_only[..1]), Ok(()));
    }

    #[test]
    fn a_part_named_twice_is_an_error() {
        let (key, reason) = requiring(&[Part::Arm, Part::Can, Part::Arm])
            .validate()
            .unwrap_err();
        assert_eq!(key, "require_real");
        assert!(reason.contains("`arm` twice"), "{reason}");
        assert_eq!(requiring(&[Part::Arm, Part::Can]).validate(), Ok(()));
    }
}
