//! The stages allocate nothing of their own in the steady state: a counting global allocator
//! counts on stage threads past their start-up, from 2 s into a run for 4 s, and the count must
//! not exceed the iceoryx2 samples loaned meanwhile (iceoryx2 0.10 allocates once per loan;
//! see `stages::LOANS`), give or take one per stage thread at the window's edges.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

use emg_daemon::config::Config;
use emg_daemon::monitor::View;
use emg_daemon::stages::LOANS;
use emg_daemon::{on_stage_thread, run_pipeline, RunOptions};
use iceoryx2::prelude::*;

struct Counting;
static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) && on_stage_thread() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) && on_stage_thread() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn stages_allocate_nothing_per_window() {
    let mut c = Config::default();
    c.ipc.instance = format!("alloc_{}", std::process::id());
    c.window.hop = 200;
    c.model.threads = 1;
    let t = std::thread::spawn(|| {
        std::thread::sleep(Duration::from_secs(2));
        let l0 = LOANS.load(Ordering::SeqCst);
        COUNTING.store(true, Ordering::SeqCst);
        std::thread::sleep(Duration::from_secs(4));
        COUNTING.store(false, Ordering::SeqCst);
        LOANS.load(Ordering::SeqCst) - l0
    });
    let opts = RunOptions { duration: Some(Duration::from_secs(7)), record: None, view: View::Silent, fault: None };
    let r = run_pipeline::<local::Service>(&c, &opts).unwrap();
    let loans = t.join().unwrap();
    assert!(r.predictions > 30, "the pipeline ran: {} windows", r.predictions);
    let allocs = ALLOCS.load(Ordering::SeqCst) as u64;
    assert!(loans > 500, "{loans} samples sent in 4 s");
    assert!(allocs <= loans + 8, "{allocs} allocations on stage threads for {loans} iceoryx2 loans in 4 s of steady state");
}
