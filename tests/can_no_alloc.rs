//! The RT loop's CAN path — `CanSink::write` (CSP encode, SYNC + six RPDOs + master
//! heartbeat, candump tap, non-blocking queueing into the sim bus) — does not allocate:
//! a counting global allocator watches only the writing thread (per-thread counters, so
//! the monitor and candump threads, and tests running in parallel, do not count) for
//! 10⁵ cycles, then 10³ more with the fault flag raised (the quick-stop branch).

use intersync::can::link::CanLink;
use intersync::can::master::FaultKind;
use intersync::can::{Backend, CanConfig};
use intersync::rt::sink::SetpointSink;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::Duration;

struct Counting;

thread_local! {
    static WATCHED: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count_if_watched() {
    if WATCHED.try_with(Cell::get).unwrap_or(false) {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
    }
}

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_if_watched();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count_if_watched();
        unsafe { System.alloc_zeroed(layout) }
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
/// Cycles written back to back before a pause lets the monitor drain the 1024-frame
/// sim ring (8 frames a cycle at most).
const BURST: u64 = 100;

fn watched<T>(f: impl FnOnce() -> T) -> (T, u64) {
    let before = ALLOCATIONS.with(Cell::get);
    WATCHED.with(|w| w.set(true));
    let r = f();
    WATCHED.with(|w| w.set(false));
    (r, ALLOCATIONS.with(Cell::get) - before)
}

#[test]
fn can_sink_write_on_the_sim_bus_does_not_allocate() {
    // the counter itself must see allocations on this thread
    let (v, n) = watched(|| vec![1u8; 3]);
    assert_eq!((v.len(), n), (3, 1), "the counting allocator works");

    let dir = std::env::temp_dir().join(format!("intersync-can-noalloc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = CanConfig {
        backend: Backend::Sim,
        candump_log: Some(dir.join("can.log")),
        ..Default::default()
    };
    let (mut sink, link) = CanLink::start(&cfg, 1_000_000, |_| {}).expect("sim link starts");
    let mut failed = 0u64;
    let ((), allocs) = watched(|| {
        for k in 0..CYCLES {
            let s = 1e-3 * (k as f64 * 1e-3).sin();
            let sp = [s, -s, 0.5 * s, 0.0, 2e-4, -s];
            if sink.write(k * 1_000_000, &sp).is_err() {
                // the monitor thread (not RT here) fell behind on a busy machine: let it
                // drain, and keep the normal path under test rather than quick stop
                failed += 1;
                std::thread::sleep(Duration::from_millis(1));
                link.fault.clear();
            }
            if k % BURST == BURST - 1 {
                std::thread::sleep(Duration::from_millis(2));
            }
        }
    });
    assert_eq!(allocs, 0, "allocations in {CYCLES} CanSink::write cycles");
    assert!(
        failed < CYCLES / 10,
        "{failed} of {CYCLES} cycles could not queue their frames"
    );

    link.fault.clear();
    assert!(link.fault.raise(FaultKind::Emcy));
    let (quick_stop_failed, allocs) = watched(|| {
        (0..1_000u64)
            .filter(|k| sink.write((CYCLES + k) * 1_000_000, &[0.0; 6]).is_err())
            .count()
    });
    assert_eq!(allocs, 0, "allocations in the quick-stop branch");
    assert!(quick_stop_failed < 1_000, "quick-stop frames were queued");

    drop(sink);
    let report = link.finish();
    assert!(
        report.stats.tx_frames >= 7 * (CYCLES - failed),
        "{} frames sent",
        report.stats.tx_frames
    );
    let (lines, dropped) = report.candump.expect("candump was on");
    assert!(lines > 0);
    eprintln!(
        "{CYCLES} cycles: {} frames sent, {failed} cycles with a full queue; candump {lines} lines, {dropped} dropped",
        report.stats.tx_frames
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
