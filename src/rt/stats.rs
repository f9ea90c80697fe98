//! Latency statistics: per-cycle samples, fixed-bin histograms, percentiles, and the
//! cyclictest output format so our loop can be put beside `cyclictest` line for line.

/// What the RT thread records each cycle; sent to the monitor through an SPSC ring.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CycleSample {
    /// Actual wake-up minus deadline.
    pub latency_ns: u64,
    /// Wake-up to end of the cycle's work (profile, IK, limits, bus write).
    pub compute_ns: u64,
    /// Deadlines skipped after this cycle because it overran.
    pub missed: u64,
}

/// A histogram of nanosecond values in bins of `bin_ns`, with overflow, min, max and mean.
#[derive(Debug, Clone)]
pub struct Histogram {
    bin_ns: u64,
    bins: Vec<u64>,
    overflow: u64,
    count: u64,
    sum_ns: u128,
    min_ns: u64,
    max_ns: u64,
}

impl Histogram {
    pub fn new(bin_ns: u64, bins: usize) -> Histogram {
        Histogram {
            bin_ns,
            bins: vec![0; bins],
            overflow: 0,
            count: 0,
            sum_ns: 0,
            min_ns: u64::MAX,
            max_ns: 0,
        }
    }

    pub fn record(&mut self, v_ns: u64) {
        match self.bins.get_mut((v_ns / self.bin_ns) as usize) {
            Some(b) => *b += 1,
            None => self.overflow += 1,
        }
        self.count += 1;
        self.sum_ns += u128::from(v_ns);
        self.min_ns = self.min_ns.min(v_ns);
        self.max_ns = self.max_ns.max(v_ns);
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    pub fn overflow(&self) -> u64 {
        self.overflow
    }

    pub fn bins(&self) -> &[u64] {
        &self.bins
    }

    pub fn min_ns(&self) -> u64 {
        if self.count == 0 { 0 } else { self.min_ns }
    }

    pub fn max_ns(&self) -> u64 {
        self.max_ns
    }

    pub fn mean_ns(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            self.sum_ns as f64 / self.count as f64
        }
    }

    /// The smallest bin upper edge below which a fraction `q` of the samples lie (the
    /// maximum when the quantile falls among the overflows).
    pub fn quantile_ns(&self, q: f64) -> u64 {
        let rank = (q * self.count as f64).ceil().max(1.0) as u64;
        let mut seen = 0;
        for (i, b) in self.bins.iter().enumerate() {
            seen += b;
            if seen >= rank {
                return ((i as u64 + 1) * self.bin_ns).min(self.max_ns);
            }
        }
        self.max_ns
    }
}

/// The loop's latency and compute-time record.
#[derive(Debug, Clone)]
pub struct LatencyStats {
    /// Wake-up latency in 1 µs bins (cyclictest's resolution).
    pub latency: Histogram,
    /// Compute time per cycle in 10 ns bins.
    pub compute: Histogram,
    pub missed: u64,
    pub last_latency_ns: u64,
}

impl LatencyStats {
    /// Room for latencies up to `max_latency_us` and compute times up to 1 ms.
    pub fn new(max_latency_us: usize) -> LatencyStats {
        LatencyStats {
            latency: Histogram::new(1_000, max_latency_us),
            compute: Histogram::new(10, 100_000),
            missed: 0,
            last_latency_ns: 0,
        }
    }

    pub fn record(&mut self, s: &CycleSample) {
        self.latency.record(s.latency_ns);
        self.compute.record(s.compute_ns);
        self.missed += s.missed;
        self.last_latency_ns = s.latency_ns;
    }

    /// `T: 0 ( PID) P:80 I:1000 C:  30000 Min:      5 Act:    9 Avg:   12 Max:     310`, in µs.
    pub fn cyclictest_line(&self, pid: u32, priority: i32, interval_us: u64) -> String {
        let us = |ns: u64| ns / 1_000;
        format!(
            "T: 0 ({pid:5}) P:{priority:2} I:{interval_us} C:{:7} Min:{:7} Act:{:5} Avg:{:5} Max:{:8}",
            self.latency.count(),
            us(self.latency.min_ns()),
            us(self.last_latency_ns),
            (self.latency.mean_ns() / 1_000.0).round() as u64,
            us(self.latency.max_ns()),
        )
    }

    /// cyclictest's `-h` block: one `%06d %06d` row per µs bin, then the summary lines.
    pub fn cyclictest_histogram(&self) -> String {
        use std::fmt::Write;
        let mut s = String::from("# Histogram\n");
        for (us, n) in self.latency.bins().iter().enumerate() {
            let _ = writeln!(s, "{us:06} {n:06}");
        }
        let _ = writeln!(s, "# Total: {:09}", self.latency.count());
        let _ = writeln!(s, "# Min Latencies: {:05}", self.latency.min_ns() / 1_000);
        let _ = writeln!(
            s,
            "# Avg Latencies: {:05}",
            (self.latency.mean_ns() / 1_000.0).round() as u64
        );
        let _ = writeln!(s, "# Max Latencies: {:05}", self.latency.max_ns() / 1_000);
        let _ = writeln!(s, "# Histogram Overflows: {:05}", self.latency.overflow());
        s
    }

    /// `compute p50 … p99 … p99.9 … max …` in µs.
    pub fn compute_line(&self) -> String {
        let c = &self.compute;
        let us = |ns: u64| ns as f64 / 1_000.0;
        format!(
            "compute per cycle: p50 {:.2} µs, p99 {:.2} µs, p99.9 {:.2} µs, max {:.2} µs",
            us(c.quantile_ns(0.5)),
            us(c.quantile_ns(0.99)),
            us(c.quantile_ns(0.999)),
            us(c.max_ns())
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_quantiles_and_overflow() {
        let mut h = Histogram::new(1_000, 10);
        for v in [500, 1_500, 1_600, 2_500, 20_000] {
            h.record(v);
        }
        assert_eq!(h.count(), 5);
        assert_eq!(h.overflow(), 1);
        assert_eq!(h.bins()[1], 2);
        assert_eq!(h.quantile_ns(0.2), 1_000);
        assert_eq!(h.quantile_ns(0.6), 2_000);
        assert_eq!(h.quantile_ns(1.0), 20_000);
        assert_eq!((h.min_ns(), h.max_ns()), (500, 20_000));
        assert!((h.mean_ns() - 5_220.0).abs() < 1e-9);
    }

    #[test]
    fn cyclictest_formats() {
        let mut s = LatencyStats::new(4);
        for latency_ns in [5_000, 9_000, 3_100] {
            s.record(&CycleSample {
                latency_ns,
                compute_ns: 800,
                missed: 0,
            });
        }
        assert_eq!(
            s.cyclictest_line(42, 80, 1000),
            "T: 0 (   42) P:80 I:1000 C:      3 Min:      3 Act:    3 Avg:    6 Max:       9"
        );
        let h = s.cyclictest_histogram();
        assert!(h.starts_with("# Histogram\n000000 000000\n000001 000000\n000002 000000\n000003 000001\n# Total: 000000003\n"), "{h}");
        assert!(h.contains("# Min Latencies: 00003\n# Avg Latencies: 00006\n# Max Latencies: 00009\n# Histogram Overflows: 00002\n"));
    }
}
