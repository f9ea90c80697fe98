//! The `raw` profile: the six setpoints scaled by the configured counts per unit,
//! rounded and saturated to int16 (each saturation counted), packed little-endian into
//! two classic frames at the configured ids — actuators 0..4 in the first (8 bytes),
//! 4..6 in the second (4 bytes). For controllers that take setpoints without CANopen.

use crate::can::config::RawConfig;
use crate::can::cycle::{CycleEncoder, CycleError, CycleFrames};
use crate::can::frame::CanFrame;

/// Encoder state: configuration plus the saturation counter.
#[derive(Debug, Clone)]
pub struct RawEncoder {
    ids: [u32; 2],
    extended: bool,
    scale: [f64; 6],
    /// Setpoints clamped to the int16 range.
    pub saturated: u64,
}

impl RawEncoder {
    /// Builds the encoder; the ids are checked by `CanConfig::validate`.
    pub fn new(cfg: &RawConfig) -> Self {
        Self {
            ids: cfg.frame_ids,
            extended: cfg.extended_ids,
            scale: cfg.counts_per_unit,
            saturated: 0,
        }
    }
}

impl CycleEncoder for RawEncoder {
    fn encode_cycle(
        &mut self,
        setpoints: &[f64; 6],
        out: &mut CycleFrames,
    ) -> Result<(), CycleError> {
        out.clear();
        // Checked before any is scaled, so a refused cycle counts no saturation.
        if let Some(axis) = setpoints.iter().position(|s| !s.is_finite()) {
            return Err(CycleError::NonFinite { axis });
        }
        let mut bytes = [0u8; 12];
        for (axis, (&sp, &k)) in setpoints.iter().zip(&self.scale).enumerate() {
            let v = (sp * k).round();
            let c = v.clamp(f64::from(i16::MIN), f64::from(i16::MAX));
            if c != v {
                self.saturated += 1;
            }
            bytes[2 * axis..2 * axis + 2].copy_from_slice(&(c as i16).to_le_bytes());
        }
        for (i, chunk) in [&bytes[..8], &bytes[8..]].into_iter().enumerate() {
            if let Ok(f) = CanFrame::data_frame(self.ids[i], self.extended, chunk) {
                out.push(f);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packs_six_int16_into_two_frames_and_counts_saturation() {
        let mut e = RawEncoder::new(&RawConfig {
            counts_per_unit: [1000.0; 6],
            ..Default::default()
        });
        let mut out = CycleFrames::default();
        e.encode_cycle(&[0.001, -0.002, 0.0, 1.0, 40.0, -40.0], &mut out)
            .unwrap();
        let f = out.as_slice();
        assert_eq!(f.len(), 2);
        assert_eq!(
            (f[0].raw_id(), f[0].bytes()),
            (0x100, &[1, 0, 0xFE, 0xFF, 0, 0, 0xE8, 0x03][..])
        );
        assert_eq!(
            (f[1].raw_id(), f[1].bytes()),
            (0x101, &[0xFF, 0x7F, 0x00, 0x80][..])
        );
        assert_eq!(e.saturated, 2);
        assert_eq!(
            e.encode_cycle(&[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0], &mut out),
            Err(CycleError::NonFinite { axis: 2 })
        );
        // A refused cycle sends nothing, so its out-of-range axes count no saturation.
        assert_eq!(
            e.encode_cycle(&[40.0, 0.0, f64::INFINITY, 0.0, 0.0, 0.0], &mut out),
            Err(CycleError::NonFinite { axis: 2 })
        );
        assert_eq!(e.saturated, 2);
    }

    #[test]
    fn extended_ids_are_honoured() {
        let mut e = RawEncoder::new(&RawConfig {
            frame_ids: [0x1000_0000, 0x1000_0001],
            extended_ids: true,
            ..Default::default()
        });
        let mut out = CycleFrames::default();
        e.encode_cycle(&[0.0; 6], &mut out).unwrap();
        assert!(out.as_slice().iter().all(CanFrame::extended));
        assert_eq!(out.as_slice()[1].raw_id(), 0x1000_0001);
    }
}
