//! The execution-time model `L̂`: what a command takes from being sent to being done, learned
//! online from measured completions, kept per move-length bin (plus one bin for the jaw), and
//! read at a configured quantile.
//!
//! Each bin is a fixed histogram of [`LATENCY_BUCKETS`] buckets allocated in [`LatencyModel::new`];
//! recording and reading never allocate. When a bin reaches `memory` durations its counts are
//! halved, so the model follows a link whose timing drifts. A bin with fewer than
//! `min_samples` durations answers with the configured prior.

use super::config::{LATENCY_BUCKETS, LatencyConfig};
use crate::rt::clock::s_to_ns;

/// Execution-time histograms and their cached quantiles.
#[derive(Debug, Clone)]
pub struct LatencyModel {
    quantile: f64,
    resolution_ns: u64,
    length_bin_m: f64,
    length_bins: usize,
    min_samples: u32,
    memory: u32,
    prior_move_ns: u64,
    prior_jaw_ns: u64,
    /// `(length_bins + 1) × LATENCY_BUCKETS` counts; the last row is the jaw.
    counts: Vec<u32>,
    totals: Vec<u32>,
    /// The quantile of each bin, refreshed when the bin changes.
    cached_ns: Vec<u64>,
    /// Durations beyond the histogram span (recorded in its last bucket).
    overflowed: u64,
}

impl LatencyModel {
    /// Allocates every histogram. `cfg` must have passed [`LatencyConfig::validate`].
    pub fn new(cfg: &LatencyConfig) -> LatencyModel {
        let rows = cfg.length_bins + 1;
        let mut m = LatencyModel {
            quantile: cfg.quantile,
            resolution_ns: s_to_ns(cfg.resolution_s).max(1),
            length_bin_m: cfg.length_bin_m,
            length_bins: cfg.length_bins.max(1),
            min_samples: cfg.min_samples.max(1),
            memory: cfg.memory.max(2),
            prior_move_ns: s_to_ns(cfg.initial_move_s),
            prior_jaw_ns: s_to_ns(cfg.initial_jaw_s),
            counts: vec![0; rows * LATENCY_BUCKETS],
            totals: vec![0; rows],
            cached_ns: vec![0; rows],
            overflowed: 0,
        };
        for bin in 0..rows {
            m.refresh(bin);
        }
        m
    }

    /// The bin of a move of `length_m` (non-finite lengths go to the last bin).
    pub fn move_bin(&self, length_m: f64) -> usize {
        let b = length_m / self.length_bin_m;
        if b.is_finite() && b >= 0.0 {
            (b as usize).min(self.length_bins - 1)
        } else {
            self.length_bins - 1
        }
    }

    /// The jaw's bin.
    pub fn jaw_bin(&self) -> usize {
        self.length_bins
    }

    /// Predicted execution time of a command in `bin`, ns.
    pub fn predict_ns(&self, bin: usize) -> u64 {
        self.cached_ns
            .get(bin)
            .copied()
            .unwrap_or(self.prior_move_ns)
    }

    /// Whether `bin` answers from its measurements (not the prior).
    pub fn is_learned(&self, bin: usize) -> bool {
        self.samples(bin) >= self.min_samples
    }

    /// Durations recorded in `bin` (after halvings).
    pub fn samples(&self, bin: usize) -> u32 {
        self.totals.get(bin).copied().unwrap_or(0)
    }

    /// Durations that exceeded the histogram span.
    pub fn overflowed(&self) -> u64 {
        self.overflowed
    }

    /// Learns one measured duration of a command in `bin`.
    pub fn record(&mut self, bin: usize, duration_ns: u64) {
        if bin >= self.totals.len() {
            return;
        }
        let mut bucket = (duration_ns / self.resolution_ns) as usize;
        if bucket >= LATENCY_BUCKETS {
            bucket = LATENCY_BUCKETS - 1;
            self.overflowed += 1;
        }
        let row = &mut self.counts[bin * LATENCY_BUCKETS..(bin + 1) * LATENCY_BUCKETS];
        row[bucket] = row[bucket].saturating_add(1);
        self.totals[bin] = self.totals[bin].saturating_add(1);
        if self.totals[bin] >= self.memory {
            let mut total = 0u32;
            for c in row.iter_mut() {
                *c /= 2;
                total += *c;
            }
            self.totals[bin] = total;
        }
        self.refresh(bin);
    }

    fn refresh(&mut self, bin: usize) {
        let total = self.totals[bin];
        self.cached_ns[bin] = if total < self.min_samples {
            if bin == self.length_bins {
                self.prior_jaw_ns
            } else {
                self.prior_move_ns
            }
        } else {
            let row = &self.counts[bin * LATENCY_BUCKETS..(bin + 1) * LATENCY_BUCKETS];
            let rank = self.quantile * f64::from(total);
            let mut seen = 0.0;
            let mut value = (LATENCY_BUCKETS as u64) * self.resolution_ns;
            for (i, &c) in row.iter().enumerate() {
                let c = f64::from(c);
                if c > 0.0 && seen + c >= rank {
                    // Linear within the bucket: its durations are taken as spread evenly.
                    let frac = ((rank - seen) / c).clamp(0.0, 1.0);
                    value = ((i as f64 + frac) * self.resolution_ns as f64).round() as u64;
                    break;
                }
                seen += c;
            }
            value
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prior_until_min_samples_then_the_quantile() {
        let cfg = LatencyConfig::default();
        let mut m = LatencyModel::new(&cfg);
        let bin = m.move_bin(0.003);
        assert_eq!(bin, 0);
        assert_eq!(m.predict_ns(bin), 500_000_000);
        assert_eq!(m.predict_ns(m.jaw_bin()), 500_000_000);
        m.record(bin, 200_000_000);
        m.record(bin, 200_000_000);
        assert_eq!(m.predict_ns(bin), 500_000_000);
        m.record(bin, 200_000_000);
        let p = m.predict_ns(bin);
        assert!((200_000_000..202_000_000).contains(&p), "{p}");
        // Other bins are untouched.
        assert_eq!(m.predict_ns(m.move_bin(0.012)), 500_000_000);
    }

    #[test]
    fn long_and_bad_lengths_fall_in_the_last_bin_and_overflow_is_counted() {
        let mut m = LatencyModel::new(&LatencyConfig::default());
        assert_eq!(m.move_bin(10.0), 7);
        assert_eq!(m.move_bin(f64::NAN), 7);
        m.record(7, u64::MAX);
        assert_eq!(m.overflowed(), 1);
        m.record(99, 1);
        assert_eq!(m.samples(7), 1);
    }

    #[test]
    fn memory_halves_counts() {
        let cfg = LatencyConfig {
            memory: 10,
            ..LatencyConfig::default()
        };
        let mut m = LatencyModel::new(&cfg);
        for _ in 0..10 {
            m.record(0, 100_000_000);
        }
        assert_eq!(m.samples(0), 5);
    }
}
