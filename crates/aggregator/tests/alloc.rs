//! The voter allocates nothing per push, proved with a counting global allocator that counts on
//! this test's thread only (libtest's own threads allocate while a test starts).

use std::hint::black_box;

use aggregator::{FifoSize, FingerTable, Rejection, Voter};
use test_support::alloc::{count_allocations, CountingAlloc};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc::new();

#[test]
fn push_and_lookup_allocate_nothing() {
    let mut v = Voter::new(FifoSize::new(7).unwrap(), 15).unwrap().with_rejection(Rejection::to_class(0.6, 0).unwrap()).unwrap();
    let table = FingerTable::default();
    let probs: Vec<f32> = (0..15).map(|i| if i == 4 { 0.9 } else { 0.1 / 14.0 }).collect();
    let (sink, allocs) = count_allocations(|| {
        let mut sink = 0.0f32;
        for i in 0..10_000usize {
            let o = v.push(i % 15).unwrap();
            let o2 = v.push_probabilities(&probs).unwrap();
            sink += table.command(o.class).unwrap().values()[0] + table.command(o2.class).unwrap().values()[1];
            let _ = v.push(99).unwrap_err();
        }
        sink
    });
    assert_eq!(allocs, 0, "allocations during 30,000 pushes");
    assert!(sink > 0.0);
    // The counter works: a Vec allocates.
    assert_eq!(count_allocations(|| drop(black_box(vec![1u8; 64]))).1, 1);
}
