//! The session's own worker threads.
//!
//! faer's multi-threaded products allocate on every call (hundreds of allocations per Table I
//! window, measured by `tests/alloc.rs`), so a session with `threads > 1` splits each
//! convolution's output channels itself and runs every part as a single-threaded product.
//! `threads - 1` workers live as long as the session; dispatching a job allocates nothing:
//! an atomic generation counter, a short spin, then a futex-backed `Condvar`.

use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long an idle worker (or the waiting caller) spins before it sleeps.
const SPIN: Duration = Duration::from_micros(200);

type Job = *const (dyn Fn(usize) + Sync);

thread_local! {
    /// Set on a session's worker threads; `const`, no destructor: reading it never allocates.
    static WORKER: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Whether the calling thread is one of a session's worker threads. Reading it never
/// allocates, so a counting allocator can count only the engine's threads (`tests/alloc.rs`)
/// and not the test harness's, which allocates when it reports a slow test.
pub fn on_worker_thread() -> bool {
    WORKER.with(|w| w.get())
}

struct Shared {
    generation: AtomicU64,
    remaining: AtomicUsize,
    panicked: AtomicBool,
    shutdown: AtomicBool,
    /// Time the caller slept waiting for the workers to finish their parts (after its spin,
    /// until the last one finished), ns, summed over every job.
    asleep_ns: AtomicU64,
    /// Written by the caller only while no worker runs (before `generation` moves on).
    job: UnsafeCell<Option<Job>>,
    lock: Mutex<Sleep>,
    wake: Condvar,
    done: Condvar,
}

/// The caller's sleep in a job, under the lock: when it went to sleep, and when the last worker
/// finished (not when the caller ran again: that wait for the core is the scheduler's to count).
#[derive(Default)]
struct Sleep {
    since: Option<Instant>,
    done: Option<Instant>,
}

// SAFETY: `job` is written only by `Pool::run` while every worker is idle (remaining == 0) and
// read by workers only after they observe the new generation (release/acquire on `generation`).
unsafe impl Sync for Shared {}
unsafe impl Send for Shared {}

pub(crate) struct Pool {
    shared: Arc<Shared>,
    workers: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for Pool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pool").field("threads", &(self.workers.len() + 1)).finish()
    }
}

impl Pool {
    /// A pool running jobs on `threads` threads: the caller plus `threads - 1` workers.
    pub fn new(threads: usize) -> Pool {
        let shared = Arc::new(Shared {
            generation: AtomicU64::new(0),
            remaining: AtomicUsize::new(0),
            panicked: AtomicBool::new(false),
            shutdown: AtomicBool::new(false),
            asleep_ns: AtomicU64::new(0),
            job: UnsafeCell::new(None),
            lock: Mutex::new(Sleep::default()),
            wake: Condvar::new(),
            done: Condvar::new(),
        });
        let workers = (1..threads.max(1))
            .filter_map(|index| {
                let shared = Arc::clone(&shared);
                std::thread::Builder::new().name(format!("emg-cnn-{index}")).spawn(move || worker(&shared, index)).ok()
            })
            .collect();
        Pool { shared, workers }
    }

    /// Threads that take part in a job (the caller included).
    pub fn threads(&self) -> usize {
        self.workers.len() + 1
    }

    /// The time the caller has slept so far waiting for the workers to finish their parts of
    /// a job (after a short spin, until the last one finished), summed over every job.
    pub fn asleep(&self) -> Duration {
        Duration::from_nanos(self.shared.asleep_ns.load(Ordering::Relaxed))
    }

    /// Runs `f(0)` on the caller and `f(1) .. f(threads - 1)` on the workers; returns when all
    /// are done. A panic in a worker is re-raised here, after every part has finished.
    pub fn run(&self, f: &(dyn Fn(usize) + Sync)) {
        let n = self.workers.len();
        if n == 0 {
            f(0);
            return;
        }
        // SAFETY: the lifetime is erased only for the duration of this call: we do not return
        // (nor unwind, see `WaitGuard`) before every worker has finished with `f`.
        let job: Job = unsafe { std::mem::transmute::<&(dyn Fn(usize) + Sync), Job>(f) };
        // SAFETY: all workers are idle here (the previous run waited for remaining == 0).
        unsafe { *self.shared.job.get() = Some(job) };
        self.shared.remaining.store(n, Ordering::Release);
        {
            let _g = self.shared.lock.lock().unwrap_or_else(|e| e.into_inner());
            self.shared.generation.fetch_add(1, Ordering::AcqRel);
        }
        self.shared.wake.notify_all();
        let guard = WaitGuard(&self.shared);
        f(0);
        drop(guard);
        if self.shared.panicked.swap(false, Ordering::AcqRel) {
            std::panic::resume_unwind(Box::new("emg-cnn worker thread panicked"));
        }
    }
}

/// Waits for the workers, also when the caller's own part unwinds.
struct WaitGuard<'a>(&'a Shared);

impl Drop for WaitGuard<'_> {
    fn drop(&mut self) {
        let s = self.0;
        let t0 = Instant::now();
        let mut spins = 0u32;
        while s.remaining.load(Ordering::Acquire) != 0 {
            std::hint::spin_loop();
            spins += 1;
            if spins.is_multiple_of(64) && t0.elapsed() > SPIN {
                let mut g = s.lock.lock().unwrap_or_else(|e| e.into_inner());
                g.since = Some(Instant::now());
                while s.remaining.load(Ordering::Acquire) != 0 {
                    g = s.done.wait(g).unwrap_or_else(|e| e.into_inner());
                }
                // No `done`: the last worker finished before the caller went to sleep.
                if let (Some(since), Some(done)) = (g.since.take(), g.done.take()) {
                    let ns = u64::try_from(done.saturating_duration_since(since).as_nanos()).unwrap_or(u64::MAX);
                    s.asleep_ns.fetch_add(ns, Ordering::Relaxed);
                }
                break;
            }
        }
        // SAFETY: every worker has finished with the job.
        unsafe { *s.job.get() = None };
    }
}

fn worker(s: &Shared, index: usize) {
    WORKER.with(|w| w.set(true));
    let mut seen = 0u64;
    loop {
        let t0 = Instant::now();
        let mut spins = 0u32;
        while s.generation.load(Ordering::Acquire) == seen && !s.shutdown.load(Ordering::Acquire) {
            std::hint::spin_loop();
            spins += 1;
            if spins.is_multiple_of(64) && t0.elapsed() > SPIN {
                let mut g = s.lock.lock().unwrap_or_else(|e| e.into_inner());
                while s.generation.load(Ordering::Acquire) == seen && !s.shutdown.load(Ordering::Acquire) {
                    g = s.wake.wait(g).unwrap_or_else(|e| e.into_inner());
                }
                break;
            }
        }
        if s.shutdown.load(Ordering::Acquire) {
            return;
        }
        seen = s.generation.load(Ordering::Acquire);
        // SAFETY: the caller wrote the job before publishing this generation and keeps it alive
        // until `remaining` reaches zero.
        if let Some(job) = unsafe { *s.job.get() } {
            let job = unsafe { &*job };
            if std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| job(index))).is_err() {
                s.panicked.store(true, Ordering::Release);
            }
        }
        if s.remaining.fetch_sub(1, Ordering::AcqRel) == 1 {
            let mut g = s.lock.lock().unwrap_or_else(|e| e.into_inner());
            if g.since.is_some() {
                g.done = Some(Instant::now());
            }
            s.done.notify_all();
        }
    }
}

impl Drop for Pool {
    fn drop(&mut self) {
        {
            let _g = self.shared.lock.lock().unwrap_or_else(|e| e.into_inner());
            self.shared.shutdown.store(true, Ordering::Release);
        }
        self.shared.wake.notify_all();
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_part_runs_once_per_job() {
        let pool = Pool::new(3);
        assert_eq!(pool.threads(), 3);
        let hits: Vec<AtomicUsize> = (0..3).map(|_| AtomicUsize::new(0)).collect();
        for _ in 0..1000 {
            pool.run(&|i| {
                hits[i].fetch_add(1, Ordering::Relaxed);
            });
        }
        for h in &hits {
            assert_eq!(h.load(Ordering::Relaxed), 1000);
        }
    }

    /// A worker slower than the caller's spin puts the caller to sleep, and that time is
    /// counted, never more than the job took; a caller that never waits for a worker counts
    /// none. A few tries each: a loaded machine may take the caller's core during its spin (it
    /// then sleeps less) or the worker's between its part and its count (the caller then
    /// waits for it).
    #[test]
    fn the_callers_sleep_waiting_for_a_worker_is_counted() {
        let pool = Pool::new(2);
        pool.run(&|_| {});
        let counted = (0..5).any(|_| {
            let (before, t) = (pool.asleep(), Instant::now());
            pool.run(&|i| {
                if i == 1 {
                    std::thread::sleep(Duration::from_millis(20));
                }
            });
            let (wall, asleep) = (t.elapsed(), pool.asleep() - before);
            assert!(asleep <= wall, "asleep {asleep:?} of {wall:?}");
            asleep >= Duration::from_millis(15)
        });
        assert!(counted, "a 20 ms part on the worker never counted 15 ms asleep in 5 tries");
        let none = (0..5).any(|_| {
            let before = pool.asleep();
            let done = AtomicBool::new(false);
            pool.run(&|i| {
                if i == 1 {
                    done.store(true, Ordering::Release);
                } else {
                    // The caller is the slow one: its part ends after the worker's.
                    let t = Instant::now();
                    while !done.load(Ordering::Acquire) && t.elapsed() < Duration::from_secs(5) {
                        std::thread::yield_now();
                    }
                }
            });
            pool.asleep() == before
        });
        assert!(none, "a caller slower than its worker counted a sleep in each of 5 tries");
    }

    #[test]
    fn jobs_after_a_sleep_still_run() {
        let pool = Pool::new(2);
        let hits = AtomicUsize::new(0);
        for _ in 0..3 {
            std::thread::sleep(Duration::from_millis(2)); // workers go to sleep on the condvar
            pool.run(&|_| {
                hits.fetch_add(1, Ordering::Relaxed);
            });
        }
        assert_eq!(hits.load(Ordering::Relaxed), 6);
    }

    /// Part `i` of a job runs on the caller for 0, on a worker otherwise: only workers are marked.
    #[test]
    fn workers_and_only_workers_are_marked() {
        let pool = Pool::new(3);
        let marked: [AtomicUsize; 3] = Default::default();
        pool.run(&|i| {
            marked[i].store(usize::from(on_worker_thread()) + 1, Ordering::Relaxed);
        });
        let seen: Vec<usize> = marked.iter().map(|m| m.load(Ordering::Relaxed)).collect();
        assert_eq!(seen, [1, 2, 2], "1: not a worker, 2: a worker");
        assert!(!on_worker_thread());
    }

    #[test]
    fn worker_panic_reaches_the_caller() {
        let pool = Pool::new(2);
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            pool.run(&|i| {
                if i == 1 {
                    panic!("boom");
                }
            })
        }));
        assert!(r.is_err());
        // And the pool keeps working.
        let hits = AtomicUsize::new(0);
        pool.run(&|_| {
            hits.fetch_add(1, Ordering::Relaxed);
        });
        assert_eq!(hits.load(Ordering::Relaxed), 2);
    }
}
