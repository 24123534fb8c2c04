//! The voter allocates nothing per push, proved with a counting global allocator.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use aggregator::{FifoSize, FingerTable, Rejection, Voter};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::SeqCst);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn push_and_lookup_allocate_nothing() {
    let mut v = Voter::new(FifoSize::new(7).unwrap(), 15).unwrap().with_rejection(Rejection::new(0.6, 0).unwrap()).unwrap();
    let table = FingerTable::default();
    let probs: Vec<f32> = (0..15).map(|i| if i == 4 { 0.9 } else { 0.1 / 14.0 }).collect();
    let before = ALLOCS.load(Ordering::SeqCst);
    let mut sink = 0.0f32;
    for i in 0..10_000usize {
        let o = v.push(i % 15).unwrap();
        let o2 = v.push_probabilities(&probs).unwrap();
        sink += table.command(o.class).unwrap().values()[0] + table.command(o2.class).unwrap().values()[1];
        let _ = v.push(99).unwrap_err();
    }
    let after = ALLOCS.load(Ordering::SeqCst);
    assert_eq!(after - before, 0, "allocations during 30,000 pushes");
    assert!(sink > 0.0);
}
