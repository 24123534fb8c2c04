//! The seeded generator of the fuzz tests (the workspace's one, `splitmix`), so every failing
//! case can be replayed from its seed.

pub use splitmix::SplitMix64 as Rng;
