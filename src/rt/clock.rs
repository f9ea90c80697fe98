//! Where the program gets time, and the one place seconds and nanoseconds are converted:
//! CLOCK_MONOTONIC on the box, a simulated clock elsewhere.
//!
//! Times are u64 nanoseconds. The loop only ever asks "what time is it" and "wake me at
//! this absolute deadline", so the same loop runs in real time and on simulated time.
//! Pure code takes `now` as a parameter; shells that only read time take a `Fn() -> u64`
//! (e.g. [`monotonic_ns`] or `|| clock.now_ns()`), shells shared across threads a
//! [`SharedClock`].

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use nix::sys::time::TimeSpec;
use nix::time::{ClockId, ClockNanosleepFlags, clock_gettime, clock_nanosleep};

pub const NS_PER_S: u64 = 1_000_000_000;

/// Nanoseconds to seconds, for the edges (profiles, messages).
pub fn ns_to_s(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

/// Seconds to nanoseconds, rounded to the nearest ns and saturating: negative → 0, beyond
/// u64 → u64::MAX, NaN → 0 (configuration is validated before it gets here; this only keeps
/// a bad value from wrapping).
pub fn s_to_ns(s: f64) -> u64 {
    (s * 1e9).round().clamp(0.0, u64::MAX as f64) as u64
}

/// CLOCK_MONOTONIC in ns. It cannot fail on Linux; a 0 here would show as a huge latency.
pub fn monotonic_ns() -> u64 {
    clock_gettime(ClockId::CLOCK_MONOTONIC).map_or(0, timespec_ns)
}

fn timespec_ns(t: TimeSpec) -> u64 {
    (t.tv_sec() as u64)
        .saturating_mul(NS_PER_S)
        .saturating_add(t.tv_nsec() as u64)
}

/// CLOCK_REALTIME − CLOCK_MONOTONIC now: adds to a monotonic time to give wall-clock ns
/// since the epoch (for logs read by other tools, e.g. candump).
pub fn epoch_offset_ns() -> u64 {
    let real = clock_gettime(ClockId::CLOCK_REALTIME).map_or(0, timespec_ns);
    real.saturating_sub(monotonic_ns())
}

/// A time source: real ([`MonotonicClock`]), simulated ([`SimClock`]) or wrapped (the
/// recorder's `RecordedClock`).
pub trait Clock: Send + Sync {
    fn now_ns(&self) -> u64;
    /// Blocks until `now_ns() ≥ deadline_ns` (returns at once if it already is).
    fn sleep_until(&self, deadline_ns: u64);
}

/// A clock shared by the threads of one backend (the CAN readers and writers, the monitor).
pub type SharedClock = Arc<dyn Clock>;

/// CLOCK_MONOTONIC, with absolute-deadline sleeps (`clock_nanosleep(TIMER_ABSTIME)`).
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }

    fn sleep_until(&self, deadline_ns: u64) {
        let request = TimeSpec::new(
            (deadline_ns / NS_PER_S) as i64,
            (deadline_ns % NS_PER_S) as i64,
        );
        // EINTR (a signal) ends the sleep early: sleep again until the deadline.
        while let Err(nix::errno::Errno::EINTR) = clock_nanosleep(
            ClockId::CLOCK_MONOTONIC,
            ClockNanosleepFlags::TIMER_ABSTIME,
            &request,
        ) {}
    }
}

/// Simulated time: `sleep_until` jumps straight to the deadline, so a loop runs as fast as
/// the machine allows and identically every time. `advance` stands for time spent computing.
#[derive(Debug, Default)]
pub struct SimClock {
    now: AtomicU64,
}

impl SimClock {
    pub fn starting_at(t_ns: u64) -> SimClock {
        SimClock {
            now: AtomicU64::new(t_ns),
        }
    }

    pub fn advance(&self, dt_ns: u64) {
        self.now.fetch_add(dt_ns, Ordering::SeqCst);
    }
}

impl Clock for SimClock {
    fn now_ns(&self) -> u64 {
        self.now.load(Ordering::SeqCst)
    }

    fn sleep_until(&self, deadline_ns: u64) {
        self.now.fetch_max(deadline_ns, Ordering::SeqCst);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_clock_jumps_to_deadlines_and_never_back() {
        let c = SimClock::starting_at(1_000);
        c.sleep_until(5_000);
        assert_eq!(c.now_ns(), 5_000);
        c.sleep_until(2_000);
        assert_eq!(c.now_ns(), 5_000);
        c.advance(250);
        assert_eq!(c.now_ns(), 5_250);
    }

    #[test]
    fn monotonic_clock_sleeps_to_an_absolute_deadline() {
        let c = MonotonicClock;
        let deadline = c.now_ns() + 2_000_000;
        c.sleep_until(deadline);
        assert!(c.now_ns() >= deadline);
    }

    #[test]
    fn conversions() {
        assert_eq!(s_to_ns(1.5), 1_500_000_000);
        assert_eq!(s_to_ns(-1.0), 0);
        assert_eq!(s_to_ns(f64::NAN), 0);
        assert_eq!(s_to_ns(1e30), u64::MAX);
        assert_eq!(s_to_ns(0.1 + 0.2), 300_000_000);
        assert!((ns_to_s(2_500_000) - 0.0025).abs() < 1e-15);
    }
}
