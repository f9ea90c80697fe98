//! The monitor thread: drains the RT thread's samples into histograms and logs a short
//! status line once a second. Everything that allocates or prints lives here, not in the loop.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ringbuf::HeapCons;
use ringbuf::traits::Consumer;

use super::periodic::LoopCounters;
use super::stats::{CycleSample, LatencyStats};

/// How often the monitor wakes to drain the ring (the ring holds well over this much).
const DRAIN_INTERVAL: Duration = Duration::from_millis(20);
const STATUS_INTERVAL: Duration = Duration::from_secs(1);

/// Runs until `done` is set and the ring is empty; returns the whole run's statistics.
pub fn monitor(
    mut samples: HeapCons<CycleSample>,
    counters: &LoopCounters,
    done: &AtomicBool,
    max_latency_us: usize,
    mut log: impl FnMut(&str),
) -> LatencyStats {
    let mut total = LatencyStats::new(max_latency_us);
    let mut second = LatencyStats::new(max_latency_us);
    let mut next_status = Instant::now() + STATUS_INTERVAL;
    let started = Instant::now();
    loop {
        let finished = done.load(Ordering::Acquire);
        while let Some(s) = samples.try_pop() {
            total.record(&s);
            second.record(&s);
        }
        if finished {
            return total;
        }
        if Instant::now() >= next_status {
            let c = counters.snapshot();
            log(&format!(
                "platform: {:.0} s, {} cycles, {} missed, {} clamps, {} IK faults, {} TX queue full; latency last second avg {:.1} µs max {:.1} µs",
                started.elapsed().as_secs_f64(),
                c.cycles,
                c.missed_deadlines,
                c.clamps,
                c.ik_faults,
                c.queue_full,
                second.latency.mean_ns() / 1e3,
                second.latency.max_ns() as f64 / 1e3
            ));
            second = LatencyStats::new(max_latency_us);
            next_status += STATUS_INTERVAL;
        }
        std::thread::sleep(DRAIN_INTERVAL);
    }
}
