//! `--motion FILE [--motion-format csv|interact]`: play a recording on `platform`, `run` and
//! `sim` without editing the config. The recording replaces `motion.profile` (with the
//! format's default axis map and origin, see [`PlaybackSpec`]).

use std::path::PathBuf;

use clap::builder::{PossibleValuesParser, TypedValueParser};

use crate::config::FirmwareConfig;
use crate::motion::{PlaybackFormat, PlaybackSpec};

#[derive(Debug, Clone, clap::Args)]
pub struct MotionArgs {
    /// Play this recording instead of motion.profile.
    #[arg(long, value_name = "FILE")]
    pub motion: Option<PathBuf>,
    /// How the recording is written: csv (t,x,y,z,roll,pitch,yaw in m, rad) or interact
    /// (t x y z rx ry rz in mm, degrees, superior–inferior y onto the platform's x).
    #[arg(long, value_name = "FORMAT", requires = "motion", default_value = "csv",
          value_parser = format_parser())]
    pub motion_format: PlaybackFormat,
}

/// `csv` or `interact`, listed in `--help` and in the error for anything else.
fn format_parser() -> impl clap::builder::TypedValueParser<Value = PlaybackFormat> {
    PossibleValuesParser::new(PlaybackFormat::NAMES)
        .map(|name| PlaybackFormat::from_name(&name).unwrap_or_default())
}

impl MotionArgs {
    /// The playback `--motion` asks for, if any.
    pub fn recording(&self) -> Option<PlaybackSpec> {
        let path = self.motion.as_ref()?;
        Some(PlaybackSpec::of(
            &path.display().to_string(),
            self.motion_format,
        ))
    }

    /// `cfg` playing the recording, when one is given.
    pub fn apply(&self, cfg: &mut FirmwareConfig) {
        if let Some(spec) = self.recording() {
            cfg.motion.play(spec);
        }
    }
}
