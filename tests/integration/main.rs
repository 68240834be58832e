//! coworker's integration tests, one test binary (one link of the crate and
//! its dependencies instead of one per file; the tests of every module run
//! in parallel). Each module is one area: the CLI at the process boundary,
//! goldens of the versioned files, recordings, learning, planning, the
//! closed loop, independent-tool references.

mod audit;
mod citr;
mod cli;
mod common;
mod degenerate;
mod formats;
mod fuzz_regressions;
mod gmr_reference;
mod golden;
mod interop;
mod learn;
mod learning_trials;
mod plan;
mod planner_reference;
mod predictor;
mod recordings;
mod scale;
mod simulate;
mod trackers;
mod untrusted;

/// Counts the heap allocations of each thread, for the tests that check a
/// read path allocates nothing per message (`recordings::the_read_paths_allocate_nothing_per_message`).
/// The only unsafe code of the project: a global allocator has to be an
/// `unsafe impl`; this one forwards to the system allocator and counts.
#[allow(unsafe_code)]
pub mod alloc_count {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    thread_local! {
        static COUNT: Cell<u64> = const { Cell::new(0) };
    }

    struct Counting;

    fn bump() {
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
    }

    // SAFETY: every call is forwarded to the system allocator unchanged.
    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, l: Layout) -> *mut u8 {
            bump();
            unsafe { System.alloc(l) }
        }
        unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
            bump();
            unsafe { System.alloc_zeroed(l) }
        }
        unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
            bump();
            unsafe { System.realloc(p, l, n) }
        }
        unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
            unsafe { System.dealloc(p, l) }
        }
    }

    #[global_allocator]
    static GLOBAL: Counting = Counting;

    /// Allocations (and reallocations) made on this thread so far.
    pub fn this_thread() -> u64 {
        COUNT.with(Cell::get)
    }
}
