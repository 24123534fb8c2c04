//! Test-only helpers for the workspace's test binaries. Not published.
//!
//! [`alloc`]: a counting global allocator that counts only on threads that opted in, so the
//! test harness's own threads (libtest's main thread allocates while it starts a test) cannot
//! make an "allocates nothing" test flaky.
//!
//! [`rng`]: the seeded generator of the fuzz tests (the workspace's one, `splitmix`).

pub mod alloc;
pub mod rng;
