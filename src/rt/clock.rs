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
use std::time::Duration;

use nix::sys::time::TimeSpec;
use nix::time::{ClockId, ClockNanosleepFlags, clock_gettime, clock_nanosleep};

pub const NS_PER_S: u64 = 1_000_000_000;

/// Nanoseconds to seconds, for the edges (profiles, messages).
pub fn ns_to_s(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

/// The signed time from `from_ns` to `to_ns`, s (negative when `to_ns` is earlier).
pub fn elapsed_s(from_ns: u64, to_ns: u64) -> f64 {
    if to_ns >= from_ns {
        ns_to_s(to_ns - from_ns)
    } else {
        -ns_to_s(from_ns - to_ns)
    }
}

/// Seconds to nanoseconds kept as f64, for arithmetic on fractional ns (rates, spans
/// compared with differences); round with [`s_to_ns`] at the edge.
pub fn s_to_ns_f64(s: f64) -> f64 {
    s * 1e9
}

/// Seconds to nanoseconds, rounded to the nearest ns and saturating: negative → 0, beyond
/// u64 → u64::MAX, NaN → 0 (configuration is validated before it gets here; this only keeps
/// a bad value from wrapping).
pub fn s_to_ns(s: f64) -> u64 {
    (s * 1e9).round().clamp(0.0, u64::MAX as f64) as u64
}

/// Seconds to nanoseconds for input that must be rejected rather than clamped (a file's
/// time stamps): `None` if `s` is negative, NaN, or rounds beyond u64.
pub fn checked_s_to_ns(s: f64) -> Option<u64> {
    let ns = (s * 1e9).round();
    (s >= 0.0 && ns < u64::MAX as f64).then_some(ns as u64)
}

/// Signed seconds to signed nanoseconds (offsets, jitter), rounded to the nearest ns and
/// saturating at i64's range; NaN → 0.
pub fn s_to_signed_ns(s: f64) -> i64 {
    // `as` saturates and maps NaN to 0.
    (s * 1e9).round() as i64
}

/// The period of a rate, in ns, rounded to the nearest ns and saturating like [`s_to_ns`]
/// (a rate ≤ 0 or NaN gives u64::MAX or 0; rates are validated before they get here).
pub fn hz_to_period_ns(rate_hz: f64) -> u64 {
    (1e9 / rate_hz).round().clamp(0.0, u64::MAX as f64) as u64
}

/// Seconds to a [`Duration`] (for `std` sleeps and timeouts), rounded and saturating like
/// [`s_to_ns`]; unlike `Duration::from_secs_f64` it cannot panic on a negative or NaN value.
pub fn s_to_duration(s: f64) -> Duration {
    Duration::from_nanos(s_to_ns(s))
}

/// A [`Duration`] in ns, saturating at u64::MAX (584 years).
pub fn duration_to_ns(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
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
    fn elapsed_is_signed_and_f64_ns_is_exact_scaling() {
        assert_eq!(elapsed_s(1_000_000_000, 3_500_000_000), 2.5);
        assert_eq!(elapsed_s(3_500_000_000, 1_000_000_000), -2.5);
        assert_eq!(elapsed_s(7, 7), 0.0);
        assert_eq!(s_to_ns_f64(0.25), 250_000_000.0);
        assert_eq!(s_to_ns_f64(-1.5e-9), -1.5);
    }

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

    #[test]
    fn checked_conversion_rejects_what_cannot_be_a_time() {
        assert_eq!(checked_s_to_ns(0.0), Some(0));
        assert_eq!(checked_s_to_ns(2.000_000_000_4), Some(2_000_000_000));
        assert_eq!(checked_s_to_ns(2.000_000_000_6), Some(2_000_000_001));
        assert_eq!(checked_s_to_ns(-1e-12), None);
        assert_eq!(checked_s_to_ns(f64::NAN), None);
        assert_eq!(checked_s_to_ns(1.9e10), None);
        assert_eq!(checked_s_to_ns(1.8e10), Some(18_000_000_000_000_000_000));
    }

    #[test]
    fn signed_conversion_rounds_both_ways_and_saturates() {
        assert_eq!(s_to_signed_ns(-0.0015), -1_500_000);
        assert_eq!(s_to_signed_ns(1.2e-9), 1);
        assert_eq!(s_to_signed_ns(-1.6e-9), -2);
        assert_eq!(s_to_signed_ns(-1e30), i64::MIN);
        assert_eq!(s_to_signed_ns(1e30), i64::MAX);
        assert_eq!(s_to_signed_ns(f64::NAN), 0);
    }

    #[test]
    fn periods_of_rates() {
        assert_eq!(hz_to_period_ns(1000.0), 1_000_000);
        assert_eq!(hz_to_period_ns(15.0), 66_666_667);
        assert_eq!(hz_to_period_ns(30.0), 33_333_333);
        assert_eq!(hz_to_period_ns(0.0), u64::MAX);
        assert_eq!(hz_to_period_ns(-5.0), 0);
    }

    #[test]
    fn durations() {
        assert_eq!(s_to_duration(0.25), Duration::from_millis(250));
        assert_eq!(s_to_duration(-3.0), Duration::ZERO);
        assert_eq!(s_to_duration(f64::NAN), Duration::ZERO);
        assert_eq!(duration_to_ns(Duration::from_micros(1_500)), 1_500_000);
        assert_eq!(duration_to_ns(Duration::MAX), u64::MAX);
    }
}
