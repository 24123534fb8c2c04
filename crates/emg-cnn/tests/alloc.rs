//! "No heap allocation per call once a Session exists", proved with a counting global
//! allocator. Its own test binary, so nothing else runs under the counter.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;

use emg_cnn::{Model, ModelSpec, Session, SessionConfig};

struct Counting;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::SeqCst) {
            ALLOCS.fetch_add(1, Ordering::SeqCst);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::SeqCst) {
            ALLOCS.fetch_add(1, Ordering::SeqCst);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations_during(f: impl FnOnce()) -> usize {
    ALLOCS.store(0, Ordering::SeqCst);
    COUNTING.store(true, Ordering::SeqCst);
    f();
    COUNTING.store(false, Ordering::SeqCst);
    ALLOCS.load(Ordering::SeqCst)
}

// One test function: the counter is global, so the cases run one after another.
#[test]
fn steady_state_runs_allocate_nothing() {
    let model = Arc::new(Model::random(ModelSpec::table1(), 5).unwrap());
    let n = model.window_len();
    for (threads, batch) in [(1usize, 1usize), (1, 4), (2, 1), (2, 4)] {
        let mut session = Session::new(Arc::clone(&model), SessionConfig { threads, max_batch: 4 });
        let input = vec![0.25f32; n * batch];
        let mut out = vec![0.0f32; 15 * batch];
        // A smaller batch than max_batch, then the full one, warm every path once.
        session.run(&input, batch, &mut out).unwrap();
        let count = allocations_during(|| {
            for _ in 0..10 {
                session.run(&input, batch, &mut out).unwrap();
            }
        });
        assert_eq!(count, 0, "{threads} thread(s), batch {batch}: {count} allocations in 10 steady-state calls");
        assert!((out[..15].iter().sum::<f32>() - 1.0).abs() < 1e-4);
    }
    // The counter works: a Vec allocates.
    assert!(allocations_during(|| drop(std::hint::black_box(vec![1u8; 64]))) > 0);
}
