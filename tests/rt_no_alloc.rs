//! Proof that the RT loop's cycle does not allocate: a counting global allocator watches
//! the loop thread through 10⁵ cycles of profile → IK → limits → sink → statistics.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use intersync::config::FirmwareConfig;
use intersync::kinematics::Pose;
use intersync::rt::clock::SimClock;
use intersync::rt::controller::{ControllerTiming, PlatformController};
use intersync::rt::periodic::{LoopCounters, LoopEnd, PeriodicLoop, StopSignal};
use intersync::rt::sink::MemorySink;
use intersync::rt::stats::CycleSample;
use ringbuf::HeapRb;
use ringbuf::traits::Split;

struct Counting;

thread_local! {
    /// Whether this thread's allocations are being counted, and how many there were.
    static WATCHED: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count_if_watched() {
    if WATCHED.try_with(Cell::get).unwrap_or(false) {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
    }
}

fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_if_watched();
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_if_watched();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

const CYCLES: u64 = 100_000;

#[test]
fn the_loop_does_not_allocate_in_100k_cycles() {
    let cfg = FirmwareConfig::embedded_default().unwrap();
    let timing = ControllerTiming {
        period_s: 1e-3,
        stop_ramp_s: 0.5,
        ik_fault_timeout_s: 0.05,
    };
    let motion = |t: f64| {
        let w = 2.0 * std::f64::consts::PI * 0.2 * t;
        Pose {
            x: 0.02 * w.sin(),
            y: 0.01 * w.cos(),
            z: 0.005 * w.sin(),
            yaw: 0.1 * w.sin(),
            ..Pose::ZERO
        }
    };
    let mut controller = PlatformController::new(cfg.platform, cfg.limits, timing, motion).unwrap();
    let (mut producer, _consumer) = HeapRb::<CycleSample>::new(1_000).split();
    let clock = SimClock::starting_at(0);
    let counters = LoopCounters::default();
    let stop = StopSignal::default();
    let mut sink = MemorySink::default();
    let mut periodic = PeriodicLoop {
        clock: &clock,
        sink: &mut sink,
        samples: &mut producer,
        counters: &counters,
        stop: &stop,
        period_ns: 1_000_000,
    };

    WATCHED.with(|w| w.set(true));
    let before = allocations();
    let end = periodic.run(&mut controller, Some(CYCLES * 1_000_000));
    let allocated = allocations() - before;
    WATCHED.with(|w| w.set(false));

    assert_eq!(end, LoopEnd::Completed);
    let c = counters.snapshot();
    assert!(c.cycles >= CYCLES, "{}", c.cycles);
    // The ring overflowed (nobody drained it): dropping samples must not allocate either.
    assert!(c.samples_dropped > 0);
    assert_eq!(allocated, 0, "allocations on the RT loop's thread");
}

#[test]
fn the_counter_sees_allocations() {
    WATCHED.with(|w| w.set(true));
    let before = allocations();
    let v: Vec<u64> = std::hint::black_box(vec![1, 2, 3]);
    let after = allocations();
    WATCHED.with(|w| w.set(false));
    assert_eq!(v.len(), 3);
    assert!(after > before);
}

#[test]
fn the_loop_on_the_monotonic_clock_does_not_allocate() {
    // A 10 µs period makes most deadlines overrun: the sleep and skip paths both run.
    let cfg = FirmwareConfig::embedded_default().unwrap();
    let timing = ControllerTiming {
        period_s: 1e-5,
        stop_ramp_s: 0.01,
        ik_fault_timeout_s: 0.05,
    };
    let mut controller = PlatformController::new(cfg.platform, cfg.limits, timing, |t: f64| Pose {
        z: 0.001 * t,
        ..Pose::ZERO
    })
    .unwrap();
    let (mut producer, _consumer) = HeapRb::<CycleSample>::new(1_000).split();
    let clock = intersync::rt::clock::MonotonicClock;
    let counters = LoopCounters::default();
    let stop = StopSignal::default();
    let mut sink = MemorySink::default();
    let mut periodic = PeriodicLoop {
        clock: &clock,
        sink: &mut sink,
        samples: &mut producer,
        counters: &counters,
        stop: &stop,
        period_ns: 10_000,
    };

    WATCHED.with(|w| w.set(true));
    let before = allocations();
    let end = periodic.run(&mut controller, Some(500_000_000));
    let allocated = allocations() - before;
    WATCHED.with(|w| w.set(false));

    assert_eq!(end, LoopEnd::Completed);
    assert!(counters.snapshot().cycles > 1_000);
    assert_eq!(allocated, 0, "allocations on the RT loop's thread");
}
