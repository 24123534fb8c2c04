//! A counting global allocator that counts only where asked.
//!
//! Install it in a test binary (an integration test, `tests/*.rs`, is a binary of its own),
//! then measure:
//!
//! ```
//! use test_support::alloc::{count_allocations, CountingAlloc};
//!
//! #[global_allocator]
//! static GLOBAL: CountingAlloc = CountingAlloc::new();
//!
//! fn main() {
//!     let mut v = Vec::with_capacity(16);
//!     let ((), n) = count_allocations(|| v.push(1));
//!     assert_eq!(n, 0);
//!     let (_, n) = count_allocations(|| std::hint::black_box(vec![0u8; 64]));
//!     assert_eq!(n, 1);
//! }
//! ```
//!
//! What counts: every `alloc`, `alloc_zeroed` and `realloc` (not `dealloc`).
//!
//! - [`count_allocations`] (or [`start_counting`] / [`stop_counting`]) counts on the calling
//!   thread only, in a thread-local counter: other threads (the test harness's, other tests')
//!   never add to it. Work that the measured code hands to threads of its own is not counted.
//! - [`count_allocations_on_threads`] counts on every thread that the allocator's thread filter
//!   ([`CountingAlloc::with_thread_filter`]) accepts, for code whose steady state runs on threads
//!   it spawns itself and marks. Without a filter it counts every thread, the harness's too.
//!
//! The per-thread state is a `const`-initialised `thread_local!` of `Cell`s with no destructor:
//! reading it never allocates, never runs lazy initialisation and works during thread exit, so
//! the allocator cannot recurse into itself.
//!
//! Each counting call panics if [`CountingAlloc`] is not the global allocator, so a test that
//! forgot `#[global_allocator]` fails instead of passing on a count of 0.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

thread_local! {
    /// Whether this thread counts (the `count_allocations` family).
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    /// Allocations counted on this thread since it started.
    static COUNT: Cell<usize> = const { Cell::new(0) };
}

/// Set by the first allocation through [`CountingAlloc`].
static INSTALLED: AtomicBool = AtomicBool::new(false);
/// Whether [`count_allocations_on_threads`] is measuring.
static GLOBAL_ON: AtomicBool = AtomicBool::new(false);
/// Allocations counted by [`count_allocations_on_threads`].
static GLOBAL_COUNT: AtomicUsize = AtomicUsize::new(0);
/// Serialises [`count_allocations_on_threads`] calls (tests of one binary run in parallel).
static GLOBAL_BUSY: AtomicBool = AtomicBool::new(false);

/// The counting allocator: [`System`] underneath. Install it with
/// `#[global_allocator] static GLOBAL: CountingAlloc = CountingAlloc::new();`.
#[derive(Debug)]
pub struct CountingAlloc {
    filter: Option<fn() -> bool>,
}

impl CountingAlloc {
    /// Counts on opted-in threads; [`count_allocations_on_threads`] counts every thread.
    pub const fn new() -> CountingAlloc {
        CountingAlloc { filter: None }
    }

    /// Like [`CountingAlloc::new`], but [`count_allocations_on_threads`] counts only on threads
    /// where `filter` returns true. The filter runs inside the allocator: it must not allocate,
    /// panic or block (read a `const`-initialised thread-local `Cell`, for example).
    ///
    /// ```
    /// use std::cell::Cell;
    /// use test_support::alloc::{count_allocations_on_threads, CountingAlloc};
    ///
    /// thread_local! {
    ///     static WORKER: Cell<bool> = const { Cell::new(false) };
    /// }
    /// fn on_worker() -> bool {
    ///     WORKER.try_with(Cell::get).unwrap_or(false)
    /// }
    ///
    /// #[global_allocator]
    /// static GLOBAL: CountingAlloc = CountingAlloc::with_thread_filter(on_worker);
    ///
    /// fn main() {
    ///     let ((), n) = count_allocations_on_threads(|| {
    ///         drop(std::hint::black_box(vec![0u8; 64])); // not a worker: not counted
    ///         let worker = std::thread::spawn(|| {
    ///             WORKER.with(|w| w.set(true));
    ///             drop(std::hint::black_box(vec![0u8; 64]));
    ///         });
    ///         worker.join().unwrap();
    ///     });
    ///     assert_eq!(n, 1);
    /// }
    /// ```
    pub const fn with_thread_filter(filter: fn() -> bool) -> CountingAlloc {
        CountingAlloc { filter: Some(filter) }
    }

    #[inline]
    fn note(&self) {
        if !INSTALLED.load(Ordering::Relaxed) {
            INSTALLED.store(true, Ordering::Relaxed);
        }
        // `try_with`: no panic even if the thread's locals were torn down (they have no
        // destructor, so this does not happen, but the allocator must not unwind).
        if COUNTING.try_with(Cell::get).unwrap_or(false) {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        }
        if GLOBAL_ON.load(Ordering::Relaxed) && self.filter.is_none_or(|f| f()) {
            GLOBAL_COUNT.fetch_add(1, Ordering::Relaxed);
        }
    }
}

impl Default for CountingAlloc {
    fn default() -> CountingAlloc {
        CountingAlloc::new()
    }
}

// SAFETY: every method forwards to `System` with the caller's arguments; the bookkeeping only
// touches atomics and non-allocating thread-locals.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        self.note();
        // SAFETY: the caller upholds `GlobalAlloc::alloc`'s contract.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        self.note();
        // SAFETY: as for `alloc`.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        self.note();
        // SAFETY: `ptr` came from this allocator, i.e. from `System`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from this allocator, i.e. from `System`.
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Panics unless [`CountingAlloc`] is the global allocator.
fn assert_installed() {
    // Any allocation through it sets the flag (a test binary has allocated long before a test
    // runs). Only if none did yet, make one: a check must not add to an enclosing count.
    if !INSTALLED.load(Ordering::Relaxed) {
        drop(std::hint::black_box(Box::new(0u64)));
    }
    assert!(
        INSTALLED.load(Ordering::Relaxed),
        "test_support::alloc::CountingAlloc is not the #[global_allocator] of this binary: `#[global_allocator] static GLOBAL: CountingAlloc = CountingAlloc::new();`"
    );
}

/// Allocations counted on the calling thread so far (since it started), while it counted.
fn thread_count() -> usize {
    COUNT.with(Cell::get)
}

/// Restores the calling thread's counting flag, also when the measured code panics.
struct Restore(bool);

impl Drop for Restore {
    fn drop(&mut self) {
        COUNTING.with(|c| c.set(self.0));
    }
}

/// Runs `f` and returns its result with the number of allocations made on the calling thread
/// while it ran. Allocations on other threads are not counted. Calls nest: an inner call's
/// allocations count in the outer one too.
pub fn count_allocations<R>(f: impl FnOnce() -> R) -> (R, usize) {
    assert_installed();
    let restore = Restore(COUNTING.with(|c| c.replace(true)));
    let before = thread_count();
    let r = f();
    let n = thread_count() - before;
    drop(restore);
    (r, n)
}

/// A measurement begun by [`start_counting`].
#[derive(Debug)]
#[must_use = "stop_counting(token) ends the measurement and returns the count"]
pub struct Counting {
    before: usize,
    was_counting: bool,
    // Not Send: the count is the starting thread's.
    _thread: std::marker::PhantomData<*const ()>,
}

/// Starts counting allocations on the calling thread; [`stop_counting`] returns how many.
pub fn start_counting() -> Counting {
    assert_installed();
    let was_counting = COUNTING.with(|c| c.replace(true));
    Counting { before: thread_count(), was_counting, _thread: std::marker::PhantomData }
}

/// Stops the measurement `c` and returns the allocations on this thread since it started.
pub fn stop_counting(c: Counting) -> usize {
    let n = thread_count() - c.before;
    COUNTING.with(|f| f.set(c.was_counting));
    n
}

/// Runs `f` and returns its result with the number of allocations made, while it ran, on every
/// thread the allocator's filter accepts ([`CountingAlloc::with_thread_filter`]; without one:
/// every thread, the test harness's included, so prefer [`count_allocations`] where the measured
/// work runs on the calling thread). Calls from parallel tests run one after another.
pub fn count_allocations_on_threads<R>(f: impl FnOnce() -> R) -> (R, usize) {
    assert_installed();
    while GLOBAL_BUSY.compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed).is_err() {
        std::thread::yield_now();
    }
    struct Done;
    impl Drop for Done {
        fn drop(&mut self) {
            GLOBAL_ON.store(false, Ordering::SeqCst);
            GLOBAL_BUSY.store(false, Ordering::Release);
        }
    }
    let done = Done;
    GLOBAL_COUNT.store(0, Ordering::SeqCst);
    GLOBAL_ON.store(true, Ordering::SeqCst);
    let r = f();
    GLOBAL_ON.store(false, Ordering::SeqCst);
    let n = GLOBAL_COUNT.load(Ordering::SeqCst);
    drop(done);
    (r, n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::hint::black_box;

    #[global_allocator]
    static GLOBAL: CountingAlloc = CountingAlloc::new();

    #[test]
    fn counts_this_thread_exactly() {
        let ((), n) = count_allocations(|| ());
        assert_eq!(n, 0);
        let (_, n) = count_allocations(|| black_box(vec![1u8; 64]));
        assert_eq!(n, 1);
        let (v, n) = count_allocations(|| {
            let mut v = black_box(Vec::<u64>::with_capacity(1));
            v.extend(0..1000);
            v
        });
        assert!(n >= 2, "an allocation and at least one realloc: {n}");
        assert_eq!(v.len(), 1000);
        let ((), n) = count_allocations(|| drop(black_box(Box::new([0u8; 4096])).to_vec()));
        assert_eq!(n, 2);
    }

    #[test]
    fn other_threads_are_not_counted() {
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let noisy = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    drop(black_box(vec![0u8; 32]));
                }
            })
        };
        for _ in 0..100 {
            let ((), n) = count_allocations(std::hint::spin_loop);
            assert_eq!(n, 0);
        }
        // The same work on a spawned thread: not this thread's count.
        let (_, n) = count_allocations(|| std::thread::scope(|s| s.spawn(|| drop(black_box(vec![0u8; 1 << 20]))).join()));
        assert!(n >= 1, "spawning allocates on this thread ({n})");
        stop.store(true, Ordering::Relaxed);
        noisy.join().unwrap_or_default();
    }

    #[test]
    fn nests_and_restores() {
        let t = start_counting();
        let (_, inner) = count_allocations(|| black_box(Box::new(1u32)));
        let _b = black_box(Box::new(2u32));
        let outer = stop_counting(t);
        assert_eq!((inner, outer), (1, 2));
        assert!(!COUNTING.with(Cell::get));
        // A panic inside still turns counting off.
        let r = std::panic::catch_unwind(|| count_allocations(|| std::panic::resume_unwind(Box::new("measured code panics"))));
        assert!(r.is_err());
        assert!(!COUNTING.with(Cell::get));
    }

    #[test]
    fn counts_all_threads_when_asked() {
        let (_, n) = count_allocations_on_threads(|| std::thread::scope(|s| s.spawn(|| black_box(vec![0u8; 64]).len()).join()));
        assert!(n >= 2, "the spawn and the vector on the spawned thread: {n}");
    }
}
