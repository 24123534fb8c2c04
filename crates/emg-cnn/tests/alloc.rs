//! "No heap allocation per call once a Session exists", proved with a counting global
//! allocator. Its own test binary, so nothing else runs under the counter.
//!
//! The caller's part of a run is counted on the calling thread only, exactly (libtest's own
//! threads allocate while a test starts and must not count). With more than one thread the
//! steady state is also counted on the session's worker threads and the calling thread
//! together (`emg_cnn::on_worker_thread`), not on every thread: libtest's main thread allocates
//! when it reports a test running for over 60 s, which a busy CI machine reached (2 allocations
//! counted, none of them the engine's).

use std::cell::Cell;
use std::hint::black_box;
use std::sync::Arc;

use emg_cnn::{Kernel, Model, ModelSpec, Precision, Session, SessionConfig};
use test_support::alloc::{count_allocations, count_allocations_on_threads, CountingAlloc};

thread_local! {
    /// Set on the thread that runs the session while it is measured.
    static MEASURING: Cell<bool> = const { Cell::new(false) };
}

/// The engine's threads: its workers, and the caller while it is measured.
fn engine_thread() -> bool {
    emg_cnn::on_worker_thread() || MEASURING.with(|m| m.get())
}

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc::with_thread_filter(engine_thread);

// One test function: the all-threads count would see a second test's allocations.
#[test]
fn steady_state_runs_allocate_nothing() {
    let model = Arc::new(Model::random(ModelSpec::table1(), 5).unwrap());
    let n = model.window_len();
    // Every path this machine runs: each kernel at each precision it computes (f32; bf16 on
    // AMX, AVX512_BF16, or emulated on faer / AVX-512; int8 on AVX512_VNNI).
    let mut paths = Vec::new();
    for kernel in Kernel::available() {
        for precision in [Precision::F32, Precision::Bf16, Precision::Int8] {
            if kernel.computes(precision) {
                paths.push((kernel, precision));
            }
        }
    }
    for (kernel, precision) in paths {
        for (threads, batch) in [(1usize, 1usize), (1, 4), (2, 1), (2, 4)] {
            let cfg = SessionConfig { threads, max_batch: 4, kernel, precision };
            let mut session = Session::try_new(Arc::clone(&model), cfg).unwrap();
            let threads_txt = format!("{kernel} {precision:?} {threads}");
            let threads_label = &threads_txt;
            let input = vec![0.25f32; n * batch];
            let mut out = vec![0.0f32; 15 * batch];
            // A smaller batch than max_batch, then the full one, warm every path once.
            session.run(&input, batch, &mut out).unwrap();
            let ((), here) = count_allocations(|| {
                for _ in 0..10 {
                    session.run(&input, batch, &mut out).unwrap();
                }
            });
            assert_eq!(here, 0, "{threads_label} thread(s), batch {batch}: {here} allocations on the calling thread in 10 steady-state calls");
            if threads > 1 {
                MEASURING.with(|m| m.set(true));
                let ((), everywhere) = count_allocations_on_threads(|| {
                    for _ in 0..10 {
                        session.run(&input, batch, &mut out).unwrap();
                    }
                });
                MEASURING.with(|m| m.set(false));
                assert_eq!(everywhere, 0, "{threads_label} threads, batch {batch}: {everywhere} allocations on the engine's threads in 10 steady-state calls");
            }
            assert!((out[..15].iter().sum::<f32>() - 1.0).abs() < 1e-4);
        }
    }
    // The counters work: a Vec allocates (the workers' mark: pool.rs's unit tests).
    assert_eq!(count_allocations(|| drop(black_box(vec![1u8; 64]))).1, 1);
    MEASURING.with(|m| m.set(true));
    assert_eq!(count_allocations_on_threads(|| drop(black_box(vec![1u8; 64]))).1, 1);
    MEASURING.with(|m| m.set(false));
    assert_eq!(count_allocations_on_threads(|| drop(black_box(vec![1u8; 64]))).1, 0, "a thread that is not the engine's is not counted");
}
