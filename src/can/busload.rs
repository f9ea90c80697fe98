//! Worst-case CAN bus load of the configured cyclic traffic, pure. Each classic frame
//! costs its fixed fields plus the worst-case number of stuff bits (Davis et al.,
//! "CAN schedulability analysis", 2007: g + 8n + 13 + ⌊(g + 8n − 1)/4⌋ bit times,
//! g = 34 standard / 54 extended, 3-bit interframe space included). Loads above 80 %
//! are rejected with the frames, bits and percentage so the operator can fix the rate,
//! the bitrate or the TPDO divider.

use crate::can::config::{CanConfig, ProfileKind};
use thiserror::Error;

/// Highest accepted mean load.
pub const MAX_LOAD_PERCENT: f64 = 80.0;

/// Worst-case bit times of one classic data frame with `len` bytes.
pub fn frame_bits(len: usize, extended: bool) -> u32 {
    let n = len.min(8) as u32;
    let g = if extended { 54 } else { 34 };
    g + 8 * n + 13 + (g + 8 * n - 1) / 4
}

/// Bus load of the configured traffic at `cycle_hz`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusLoad {
    /// Frames in the busiest cycle.
    pub peak_frames_per_cycle: u32,
    /// Worst-case bits in the busiest cycle.
    pub peak_bits_per_cycle: u32,
    /// Mean worst-case bits per cycle over the TPDO pattern, heartbeats included.
    pub mean_bits_per_cycle: f64,
    /// Mean load in percent of the bitrate.
    pub percent: f64,
    pub bitrate_bps: u32,
    pub cycle_hz: f64,
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum BusLoadError {
    #[error(
        "CAN bus load {percent:.1}% exceeds {MAX_LOAD_PERCENT}%: {frames} frames and {mean_bits:.0} bits per cycle (peak {peak_bits}) at {cycle_hz} Hz on {bitrate} bit/s"
    )]
    TooHigh {
        percent: f64,
        frames: u32,
        mean_bits: f64,
        peak_bits: u32,
        cycle_hz: f64,
        bitrate: u32,
    },
    #[error(
        "CAN peak cycle needs {peak_bits} bit times but a {cycle_hz} Hz cycle at {bitrate} bit/s has only {available}"
    )]
    PeakDoesNotFit {
        peak_bits: u32,
        available: u32,
        cycle_hz: f64,
        bitrate: u32,
    },
    #[error("cycle rate {0} Hz must be finite and > 0")]
    BadRate(f64),
}

/// Computes the load of the configured profile at `cycle_hz`.
pub fn compute(cfg: &CanConfig, cycle_hz: f64) -> Result<BusLoad, BusLoadError> {
    if !(cycle_hz.is_finite() && cycle_hz > 0.0) {
        return Err(BusLoadError::BadRate(cycle_hz));
    }
    let (peak_frames, peak_bits, mean_bits) = match cfg.profile {
        ProfileKind::Raw => {
            let ext = cfg.raw.extended_ids;
            let bits = frame_bits(8, ext) + frame_bits(4, ext);
            (2, bits, f64::from(bits))
        }
        ProfileKind::CanopenCsp => {
            let c = &cfg.canopen_csp;
            let n = u32::from(c.tpdo_every_n_sync.max(1));
            let sync_len = if n > 1 { 1 } else { 0 };
            let cyclic = frame_bits(sync_len, false) + 6 * frame_bits(6, false);
            let peak_tpdos = 6u32.div_ceil(n);
            let tpdo = frame_bits(6, false);
            // 6 drives and the master produce a 1-byte heartbeat every period.
            let hb_per_s = 7.0 * 1000.0 / f64::from(c.producer_heartbeat_ms.max(1));
            let hb_bits_per_cycle = hb_per_s * f64::from(frame_bits(1, false)) / cycle_hz;
            let mean = f64::from(cyclic) + 6.0 * f64::from(tpdo) / f64::from(n) + hb_bits_per_cycle;
            (7 + peak_tpdos, cyclic + peak_tpdos * tpdo, mean)
        }
    };
    let bitrate = cfg.bitrate_bps;
    let percent = mean_bits * cycle_hz / f64::from(bitrate) * 100.0;
    let load = BusLoad {
        peak_frames_per_cycle: peak_frames,
        peak_bits_per_cycle: peak_bits,
        mean_bits_per_cycle: mean_bits,
        percent,
        bitrate_bps: bitrate,
        cycle_hz,
    };
    let available = (f64::from(bitrate) / cycle_hz).floor() as u32;
    if peak_bits > available {
        return Err(BusLoadError::PeakDoesNotFit {
            peak_bits,
            available,
            cycle_hz,
            bitrate,
        });
    }
    if percent > MAX_LOAD_PERCENT {
        return Err(BusLoadError::TooHigh {
            percent,
            frames: peak_frames,
            mean_bits,
            peak_bits,
            cycle_hz,
            bitrate,
        });
    }
    Ok(load)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_bits_match_the_worst_case_formula() {
        assert_eq!(frame_bits(8, false), 135);
        assert_eq!(frame_bits(0, false), 55);
        assert_eq!(frame_bits(6, false), 115);
        assert_eq!(frame_bits(8, true), 160);
        assert_eq!(frame_bits(12, false), 135);
    }

    #[test]
    fn default_csp_at_1khz_fits_under_80_percent() {
        let l = compute(&CanConfig::default(), 1000.0).unwrap();
        // SYNC with counter (65) + 6 RPDO (690) + one staggered TPDO (115)
        assert_eq!(l.peak_frames_per_cycle, 8);
        assert_eq!(l.peak_bits_per_cycle, 65 + 690 + 115);
        let hb = 7.0 * 10.0 * 65.0 / 1000.0;
        assert!((l.mean_bits_per_cycle - (755.0 + 6.0 * 115.0 / 20.0 + hb)).abs() < 1e-9);
        assert!((l.percent - l.mean_bits_per_cycle / 10.0).abs() < 1e-9);
        assert!(l.percent < 80.0);
    }

    #[test]
    fn rejects_overload_with_the_numbers() {
        let mut c = CanConfig::default();
        c.canopen_csp.tpdo_every_n_sync = 1;
        // 55 + 690 + 690 = 1435 bits > 1000 available at 1 kHz
        assert_eq!(
            compute(&c, 1000.0),
            Err(BusLoadError::PeakDoesNotFit {
                peak_bits: 1435,
                available: 1000,
                cycle_hz: 1000.0,
                bitrate: 1_000_000
            })
        );
        c.canopen_csp.tpdo_every_n_sync = 4;
        let e = compute(&c, 1000.0).unwrap_err();
        let BusLoadError::TooHigh {
            frames,
            peak_bits,
            percent,
            ..
        } = e.clone()
        else {
            panic!("{e:?}")
        };
        assert_eq!((frames, peak_bits), (9, 65 + 690 + 230));
        assert!(percent > 80.0);
        assert!(e.to_string().contains("exceeds 80%"), "{e}");
        c.bitrate_bps = 500_000;
        assert!(compute(&c, 250.0).is_ok());
        assert_eq!(compute(&c, 0.0), Err(BusLoadError::BadRate(0.0)));
    }

    #[test]
    fn raw_profile_is_two_frames() {
        let c = CanConfig {
            profile: ProfileKind::Raw,
            ..Default::default()
        };
        let l = compute(&c, 1000.0).unwrap();
        assert_eq!(
            (l.peak_frames_per_cycle, l.peak_bits_per_cycle),
            (2, 135 + 95)
        );
    }
}
