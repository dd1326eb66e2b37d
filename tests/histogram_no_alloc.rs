//! Checks that the streaming latency histogram has fixed memory whatever the run length: once
//! built, recording a million samples and reading its percentiles never touches the heap (a
//! counting global allocator, as `tests/dense_no_alloc.rs`; a binary of its own, since the
//! global allocator is per binary).

use benthic::runtime::histogram::LatencyHistogram;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);
static BYTES: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    // Only this test's thread is counted: the harness allocates on its own threads.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
            BYTES.fetch_add(layout.size(), Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
            BYTES.fetch_add(new_size.saturating_sub(layout.size()), Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn recording_a_million_samples_allocates_nothing() {
    let mut h = LatencyHistogram::new();
    COUNTING.with(|c| c.set(true));
    // 0 to 50 s in a scrambled order: every bin, both end bins included.
    for i in 0..1_000_000u64 {
        h.record(Duration::from_nanos(i * 7919 % 50_000_000_000));
    }
    let p = h.percentiles();
    let p999 = h.quantile_us(0.999);
    COUNTING.with(|c| c.set(false));
    let (n, bytes) = (
        ALLOCATIONS.load(Ordering::Relaxed),
        BYTES.load(Ordering::Relaxed),
    );
    assert_eq!(
        (n, bytes),
        (0, 0),
        "{n} allocations ({bytes} bytes) while recording"
    );
    assert_eq!(h.count(), 1_000_000);
    assert_eq!(p.n, 1_000_000);
    assert!(p.p50_us > 0.0 && p.p50_us <= p.p99_us && p.p99_us <= p999);
    assert!(p999 <= p.max_us);
}
