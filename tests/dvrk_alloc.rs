//! The release thread's calls into the client allocate nothing: a counting global allocator
//! around many sends, completion polls and state reads against the simulated arm.

use intersync::dvrk::{self, DvrkConfig, LatencyConfig, SimArmConfig};
use intersync::rt::clock::{Clock, MonotonicClock};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: defers to the system allocator; only counts (thread-locally) on the way.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCATIONS.with(|a| a.set(a.get() + 1));
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn now() -> u64 {
    MonotonicClock.now_ns()
}

#[test]
fn the_send_path_does_not_allocate() {
    let cfg = DvrkConfig {
        listen: "127.0.0.1:0".into(),
        streamer: "127.0.0.1:0".into(),
        sim: SimArmConfig {
            latency: LatencyConfig::Fixed { latency_s: 0.0 },
            ..SimArmConfig::default()
        },
        ..DvrkConfig::default()
    };
    let mut link = dvrk::start(&cfg, now).unwrap();
    let start = link.client.wait_ready(2_000_000_000, now).unwrap();
    let mut goal = start.pose;
    let mut sent = 0;
    COUNTING.with(|c| c.set(true));
    for k in 0..2_000 {
        goal.translation[0] = start.pose.translation[0] + 1e-6 * f64::from(k % 10);
        let t = now();
        let r = if k % 2 == 0 {
            link.client.servo_cp(&goal, t)
        } else {
            link.client.move_cp(&goal, t)
        };
        sent += u64::from(r.is_ok());
        let _ = link.client.jaw_move_jp(0.1, t);
        while link.client.try_completion().is_some() {}
        let _ = link.client.state();
        let _ = link.client.health(t);
    }
    COUNTING.with(|c| c.set(false));
    assert_eq!(ALLOCATIONS.with(Cell::get), 0);
    assert!(sent > 1_000, "{sent} commands sent");
}
