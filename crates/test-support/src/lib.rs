//! Test-only helpers for the workspace's test binaries. Not published; no dependencies.
//!
//! [`alloc`]: a counting global allocator that counts only on threads that opted in, so the
//! test harness's own threads (libtest's main thread allocates while it starts a test) cannot
//! make an "allocates nothing" test flaky.
//!
//! [`rng`]: the seeded SplitMix64 generator of the fuzz tests.

pub mod alloc;
pub mod rng;
