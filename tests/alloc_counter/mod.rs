//! A counting global allocator for the no-allocation tests. It counts the allocations a
//! thread makes while that thread is watched, so tests running in parallel in the same
//! binary do not disturb each other. Each test binary that declares `mod alloc_counter;`
//! installs its own.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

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

// SAFETY: forwards every call to the system allocator; only counts on the way.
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

/// Starts counting this thread's allocations.
pub fn watch() {
    WATCHED.with(|w| w.set(true));
}

/// Stops counting this thread's allocations.
pub fn unwatch() {
    WATCHED.with(|w| w.set(false));
}

/// Allocations counted on this thread so far.
pub fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

/// Runs `f` watched and returns its result with the allocations it made on this thread.
pub fn allocations_during<T>(f: impl FnOnce() -> T) -> (T, u64) {
    let before = allocations();
    watch();
    let r = f();
    unwatch();
    (r, allocations() - before)
}

#[test]
fn the_counter_sees_allocations() {
    let (v, n) = allocations_during(|| std::hint::black_box(vec![1u64, 2, 3]));
    assert_eq!(v.len(), 3);
    assert!(n > 0);
}
