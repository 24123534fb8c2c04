//! The stages allocate nothing of their own in the steady state: a counting global allocator
//! counts on stage threads past their start-up, from 2 s after the stages run for 4 s, and the count must
//! not exceed the iceoryx2 samples loaned meanwhile (iceoryx2 0.10 allocates once per loan;
//! see `stages::LOANS`), give or take one per stage thread at the window's edges.

use std::sync::atomic::Ordering;
use std::time::Duration;

use emg_daemon::config::Config;
use emg_daemon::monitor::View;
use emg_daemon::stage::LOANS;
use emg_daemon::{on_stage_thread, run_pipeline, RunOptions};
use iceoryx2::prelude::*;
use test_support::alloc::{count_allocations_on_threads, CountingAlloc};

/// Counts only on stage threads past their start-up (`on_stage_thread` reads a const
/// thread-local and never allocates).
#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc::with_thread_filter(on_stage_thread);

#[test]
fn stages_allocate_nothing_per_window() {
    let mut c = Config::default();
    c.ipc.instance = format!("alloc_{}", std::process::id());
    c.window.hop = emg_daemon::config::Hop::Samples(200);
    c.model.threads = 1.into();
    let t = std::thread::spawn(|| {
        // From when the stages run (the source stage, the last to start, has sent its first
        // chunk) plus 2 s for the observer's ports to connect, not from a fixed time: on a slow
        // machine the start (model, engine timing, ports) takes seconds, and its allocations
        // are not the steady state's.
        let (t0, before) = (std::time::Instant::now(), LOANS.load(Ordering::SeqCst));
        while LOANS.load(Ordering::SeqCst) == before && t0.elapsed() < Duration::from_secs(60) {
            std::thread::sleep(Duration::from_millis(10));
        }
        std::thread::sleep(Duration::from_secs(2));
        count_allocations_on_threads(|| {
            let l0 = LOANS.load(Ordering::SeqCst);
            std::thread::sleep(Duration::from_secs(4));
            LOANS.load(Ordering::SeqCst) - l0
        })
    });
    let opts = RunOptions { duration: Some(Duration::from_secs(10)), record: None, overwrite: false, view: View::Silent, fault: None, slow_engine: None };
    let r = run_pipeline::<local::Service>(&c, &opts).unwrap();
    let (loans, allocs) = t.join().unwrap();
    assert!(r.predictions > 30, "the pipeline ran: {} windows", r.predictions);
    let allocs = allocs as u64;
    assert!(loans > 500, "{loans} samples sent in 4 s");
    assert!(allocs <= loans + 8, "{allocs} allocations on stage threads for {loans} iceoryx2 loans in 4 s of steady state");
}
