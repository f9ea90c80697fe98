//! The periodic loop shell: sleep to each absolute deadline, run one controller cycle,
//! hand the setpoints to the sink, record latency. Runs on the RT thread.
//!
//! Critical path rules: no allocation, no locks, no printing, no blocking call but the
//! deadline sleep and the sink's non-blocking write. Statistics leave through an SPSC ring
//! and relaxed atomics; an overrun skips the deadlines already past, as cyclictest does.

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
            // Deadlines already past are skipped, never run as a burst of catch-up cycles.
            let next = deadline + self.period_ns;
            let missed = if done > next {
                (done - next) / self.period_ns + 1
            } else {
                0
            };
            self.publish(
                controller,
                CycleSample {
                    // A clock that woke early (or stepped back) is no latency, never a panic.
                    latency_ns: woke.saturating_sub(deadline),
                    compute_ns: done.saturating_sub(woke),
                    missed,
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

#[cfg(test)]
mod tests {
    use super::*;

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
