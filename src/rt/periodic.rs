//! The periodic loop shell: sleep to each absolute deadline, run one controller cycle,
//! hand the setpoints to the sink, record latency. Runs on the RT thread.
//!
//! Critical path rules: no allocation, no locks, no printing, no blocking call but the
//! deadline sleep and the sink's non-blocking write. Statistics leave through an SPSC ring
//! and relaxed atomics. Deadlines already past are skipped and counted, never run late: a
//! cycle woken after its successor's deadline computes for the latest deadline passed, and
//! an overrun skips the deadlines it ran into, as cyclictest does.

use std::sync::atomic::{AtomicU8, AtomicU64, Ordering};

use ringbuf::HeapProd;
use ringbuf::traits::Producer;

use super::clock::Clock;
use super::controller::{LoopState, PlatformController, StopLevel, StopReason};
use super::sink::{SetpointSink, SinkError};
use super::stats::CycleSample;
use crate::counters::counters;
use crate::kinematics::Pose;
use crate::safety::{Heartbeat, Latch, Source};

counters! {
    /// The RT loop's counters (a plain copy of [`LoopCounters`]).
    CounterSnapshot, LoopCounters;
    cycles,
    missed_deadlines,
    ik_faults,
    clamps,
    queue_full,
    bus_off,
    /// Cycles whose setpoints the sink refused (nothing was sent for them).
    rejected,
    samples_dropped,
    ;
    /// CLOCK time of the loop's first deadline, t = 0 of the motion profile (0 until set).
    start_ns: AtomicU64,
}

/// Stop requests raised from outside the loop: signals, the CLI. Faults go through the
/// safety latch ([`crate::safety::Latch`]) instead.
#[derive(Debug, Default)]
pub struct StopSignal {
    requests: AtomicU8,
}

impl StopSignal {
    pub const fn new() -> StopSignal {
        StopSignal {
            requests: AtomicU8::new(0),
        }
    }

    /// One more request (a signal): the first ramps home, the second quick-stops.
    pub fn request(&self) {
        let _ = self
            .requests
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| {
                Some(n.saturating_add(1))
            });
    }

    /// A ramp home unless a stop is already requested: never escalates to a quick stop
    /// (the CLI's own stop after a trial).
    pub fn request_ramp(&self) {
        let _ = self
            .requests
            .compare_exchange(0, 1, Ordering::SeqCst, Ordering::SeqCst);
    }

    pub fn level(&self) -> StopLevel {
        StopLevel::of_requests(self.requests.load(Ordering::SeqCst))
    }
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopEnd {
    /// The configured duration elapsed (and the loop ramped home).
    Completed,
    Stopped(StopReason),
}

pub struct PeriodicLoop<'a, C: Clock, S: SetpointSink> {
    pub clock: &'a C,
    pub sink: &'a mut S,
    pub samples: &'a mut HeapProd<CycleSample>,
    pub counters: &'a LoopCounters,
    pub stop: &'a StopSignal,
    /// The safety latch, read every cycle; a raise stops the loop (ramp or quick stop).
    pub latch: &'a Latch,
    /// Beaten every cycle, for the supervisor's dead/stalled-thread check.
    pub heartbeat: Option<&'a Heartbeat<'a>>,
    pub period_ns: u64,
}

impl<C: Clock, S: SetpointSink> PeriodicLoop<'_, C, S> {
    /// Runs `controller` from the next period boundary until it stops; after `duration_ns`
    /// of motion from the profile's start (if given) it ramps home.
    pub fn run<M: Fn(f64) -> Pose>(
        &mut self,
        controller: &mut PlatformController<M>,
        duration_ns: Option<u64>,
    ) -> LoopEnd {
        let loop_start_ns = self.clock.now_ns() + self.period_ns;
        let mut deadline = loop_start_ns;
        let mut duration_elapsed = false;
        let mut start_published = false;
        let mut latch_seen = false;
        loop {
            self.clock.sleep_until(deadline);
            let woke = self.clock.now_ns();
            if let Some(hb) = self.heartbeat {
                hb.beat(woke);
            }
            // A wake-up past the next deadline serves the latest deadline passed: the
            // set-point goes out with this SYNC for the slot the drives are in, never for
            // one already superseded (a period stale, then a double step to catch up).
            let slept_to = deadline;
            let woke_late;
            (deadline, woke_late) = latest_deadline(slept_to, woke, self.period_ns);
            let t_ns = deadline - loop_start_ns;
            let t_s = super::clock::ns_to_s(t_ns);
            if let Some(p) = controller.profile_start_ns() {
                if !start_published {
                    start_published = true;
                    self.counters
                        .start_ns
                        .store(loop_start_ns + p, Ordering::Release);
                }
                if !duration_elapsed && duration_ns.is_some_and(|d| t_ns >= p + d) {
                    duration_elapsed = true;
                    controller.stop(t_s, StopReason::Requested);
                }
            }
            if !latch_seen && self.latch.is_raised() {
                latch_seen = true;
                let healthy = self.latch.source().is_some_and(Source::drives_healthy);
                let reason = if healthy {
                    StopReason::SafetyFault
                } else {
                    StopReason::DriveFault
                };
                controller.stop(t_s, reason);
            }
            if let Some(setpoints) = controller.step(t_ns, self.stop.level()) {
                if controller.state().quick_stop() {
                    self.sink.quick_stop();
                }
                match self.sink.write(deadline, &setpoints) {
                    Ok(()) => {}
                    Err(SinkError::QueueFull) => self.counters.queue_full.incr(),
                    Err(SinkError::BusOff) => {
                        self.counters.bus_off.incr();
                        self.latch
                            .raise(Source::RtLoop, "CAN controller bus-off (transmit refused)");
                    }
                    Err(SinkError::Rejected) => self.counters.rejected.incr(),
                }
            }
            let done = self.clock.now_ns();
            // Deadlines already past are skipped, never run as a burst of catch-up cycles
            // (a SYNC right after this one).
            let next = deadline + self.period_ns;
            let missed = if done > next {
                (done - next) / self.period_ns + 1
            } else {
                0
            };
            self.publish(
                controller,
                CycleSample {
                    // Against the deadline slept to. A clock that woke early (or stepped
                    // back) is no latency, never a panic.
                    latency_ns: woke.saturating_sub(slept_to),
                    compute_ns: done.saturating_sub(woke),
                    missed: woke_late + missed,
                },
            );
            deadline = next + missed * self.period_ns;
            if let LoopState::Stopped(reason) = controller.state() {
                return match reason {
                    StopReason::Requested if duration_elapsed => LoopEnd::Completed,
                    _ => LoopEnd::Stopped(reason),
                };
            }
        }
    }

    /// After the loop failed (a caught panic): `cycles` more cycles of quick stop holding
    /// `hold`, so the drives stop under control rather than on a lost master heartbeat.
    pub fn quick_stop_for(&mut self, hold: &crate::kinematics::Actuators, cycles: u64) {
        let mut deadline = self.clock.now_ns() + self.period_ns;
        self.sink.quick_stop();
        for _ in 0..cycles {
            self.clock.sleep_until(deadline);
            let _ = self.sink.write(deadline, hold);
            deadline += self.period_ns;
        }
    }

    fn publish<M: Fn(f64) -> Pose>(
        &mut self,
        controller: &PlatformController<M>,
        sample: CycleSample,
    ) {
        let counts = controller.counts();
        self.counters.cycles.incr();
        self.counters.missed_deadlines.add(sample.missed);
        self.counters.ik_faults.set(counts.ik_faults);
        self.counters.clamps.set(counts.clamps.total());
        if self.samples.try_push(sample).is_err() {
            self.counters.samples_dropped.incr();
        }
    }
}

/// The deadline a cycle woken at `woke` serves, and how many deadlines it skipped: the
/// latest of `deadline`, `deadline + period`, ... not after `woke`.
fn latest_deadline(deadline: u64, woke: u64, period_ns: u64) -> (u64, u64) {
    let skipped = woke.saturating_sub(deadline) / period_ns.max(1);
    (deadline + skipped * period_ns, skipped)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_late_wake_serves_the_latest_deadline_passed() {
        assert_eq!(latest_deadline(10, 10, 5), (10, 0));
        assert_eq!(latest_deadline(10, 14, 5), (10, 0));
        assert_eq!(latest_deadline(10, 15, 5), (15, 1));
        assert_eq!(latest_deadline(10, 31, 5), (30, 4));
        assert_eq!(latest_deadline(10, 3, 5), (10, 0), "an early wake");
    }

    #[test]
    fn requests_escalate_and_a_ramp_request_never_does() {
        let s = StopSignal::new();
        assert_eq!(s.level(), StopLevel::None);
        s.request_ramp();
        s.request_ramp();
        assert_eq!(s.level(), StopLevel::RampHome);
        s.request();
        assert_eq!(s.level(), StopLevel::QuickStop);
        for _ in 0..300 {
            s.request();
        }
        assert_eq!(
            s.level(),
            StopLevel::QuickStop,
            "the count saturates, never wraps to 0"
        );
        let fresh = StopSignal::new();
        fresh.request();
        assert_eq!(fresh.level(), StopLevel::RampHome);
    }
}
