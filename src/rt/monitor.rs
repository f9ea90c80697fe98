//! The monitor thread: drains the RT thread's samples into histograms and logs a short
//! status line once a second. Everything that allocates or prints lives here, not in the loop.
//! It is also the supervisor's watch on the threads' heartbeats: a lost one raises the
//! safety latch, and an RT thread that does not end within [`STALL_GRACE`] after its own
//! heartbeat was lost ends the process (exit status 4; the drives fault on the master's
//! missing heartbeat), so that nothing waits forever on a dead loop.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ringbuf::HeapCons;
use ringbuf::traits::Consumer;

use super::clock::{duration_to_ns, ns_to_s};
use super::periodic::LoopCounters;
use super::stats::{CycleSample, LatencyStats};
use crate::safety::{ExitStatus, Latch, Source};

/// How long the RT thread may go on without a heartbeat, once lost, before the process ends.
pub const STALL_GRACE: Duration = Duration::from_secs(1);

/// How often the monitor wakes to drain the ring (the ring holds well over this much).
const DRAIN_INTERVAL: Duration = Duration::from_millis(20);
const STATUS_INTERVAL: Duration = Duration::from_secs(1);

/// Runs until `done` is set and the ring is empty; returns the whole run's statistics.
pub fn monitor(
    mut samples: HeapCons<CycleSample>,
    counters: &LoopCounters,
    done: &AtomicBool,
    max_latency_us: usize,
    latch: &Latch,
    now_ns: impl Fn() -> u64,
    mut log: impl FnMut(&str),
) -> LatencyStats {
    let mut rt_lost: Option<Instant> = None;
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
        if latch.check_heartbeats(now_ns()) == Some(Source::RtLoop) && rt_lost.is_none() {
            rt_lost = Some(Instant::now());
            log("safety fault (RT loop): heartbeat lost (thread dead or stalled)");
        }
        if rt_lost.is_some_and(|t| t.elapsed() >= STALL_GRACE) {
            log(&format!(
                "intersync: the RT loop is stalled; exiting with status {} (the drives fault on the missing master heartbeat)",
                ExitStatus::FaultQuickStop as u8
            ));
            std::process::exit(i32::from(ExitStatus::FaultQuickStop as u8));
        }
        if Instant::now() >= next_status {
            let c = counters.snapshot();
            log(&format!(
                "platform: {:.0} s, {} cycles, {} missed, {} clamps, {} IK faults, {} TX queue full; latency last second avg {:.1} µs max {:.1} µs",
                ns_to_s(duration_to_ns(started.elapsed())),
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
