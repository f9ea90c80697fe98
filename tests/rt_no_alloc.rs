//! Proof that the RT loop's cycle does not allocate: a counting global allocator watches
//! the loop thread through 10⁵ cycles of ramp in → profile → IK → limits → sink →
//! statistics, with the safety latch read and a heartbeat beaten every cycle.

mod alloc_counter;

use intersync::config::FirmwareConfig;
use intersync::motion::Profile;
use intersync::rt::clock::{Clock, MonotonicClock, SimClock, s_to_ns};
use intersync::rt::controller::{ControllerTiming, PlatformController};
use intersync::rt::periodic::{CounterSnapshot, LoopCounters, LoopEnd, PeriodicLoop, StopSignal};
use intersync::rt::sink::MemorySink;
use intersync::rt::stats::CycleSample;
use intersync::safety::{Latch, Source};
use ringbuf::HeapRb;
use ringbuf::traits::Split;

const CYCLES: u64 = 100_000;

/// Runs the real loop (a shipped motion profile, IK, limits, sink, statistics) on `clock`
/// and returns how it ended, its counters and the allocations made on this thread.
fn run_counting<C: Clock>(
    clock: &C,
    period_ns: u64,
    profile: &str,
    duration_s: f64,
) -> (LoopEnd, CounterSnapshot, u64) {
    let cfg = FirmwareConfig::embedded_default().unwrap();
    let timing = ControllerTiming {
        period_s: period_ns as f64 * 1e-9,
        stop_ramp_s: 0.01,
        ik_fault_timeout_s: 0.05,
    };
    let motion = cfg.motion.build(Some(profile), Some(duration_s)).unwrap();
    let home = cfg
        .platform
        .inverse(&intersync::kinematics::Pose::ZERO)
        .unwrap();
    // The drives powered on 0.2 rad away from home: the loop ramps in first.
    let mut controller =
        PlatformController::new(cfg.platform, cfg.limits, timing, |t| motion.pose_at(t))
            .unwrap()
            .starting_at(&home.map(|q| q + 0.2))
            .unwrap();
    let latch = Latch::new();
    let heartbeat = latch.heartbeat(Source::RtLoop, u64::MAX, 0);
    let (mut producer, _consumer) = HeapRb::<CycleSample>::new(1_000).split();
    let counters = LoopCounters::default();
    let stop = StopSignal::default();
    let mut sink = MemorySink::default();
    let mut periodic = PeriodicLoop {
        clock,
        sink: &mut sink,
        samples: &mut producer,
        counters: &counters,
        stop: &stop,
        latch: &latch,
        heartbeat: heartbeat.as_ref(),
        period_ns,
    };

    let (end, allocated) = alloc_counter::allocations_during(|| {
        periodic.run(&mut controller, Some(s_to_ns(duration_s)))
    });
    (end, counters.snapshot(), allocated)
}

#[test]
fn the_loop_does_not_allocate_in_100k_cycles() {
    for profile in ["x", "6d", "breathing-heartbeat"] {
        let (end, c, allocated) = run_counting(
            &SimClock::starting_at(0),
            1_000_000,
            profile,
            CYCLES as f64 * 1e-3,
        );
        assert_eq!(end, LoopEnd::Completed, "{profile}");
        assert!(c.cycles >= CYCLES, "{profile}: {}", c.cycles);
        // The ring overflowed (nobody drained it): dropping samples must not allocate either.
        assert!(c.samples_dropped > 0);
        assert_eq!(
            allocated, 0,
            "{profile}: allocations on the RT loop's thread"
        );
    }
}

#[test]
fn the_loop_on_the_monotonic_clock_does_not_allocate() {
    // A 10 µs period makes most deadlines overrun: the sleep and skip paths both run.
    let (end, c, allocated) = run_counting(&MonotonicClock, 10_000, "x", 0.5);
    assert_eq!(end, LoopEnd::Completed);
    assert!(c.cycles > 1_000 && c.missed_deadlines > 0, "{c:?}");
    assert_eq!(allocated, 0, "allocations on the RT loop's thread");
}
