//! What recording or reading a session can fail with, naming the file.

/// Errors recording or reading a session; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum McapIoError {
    /// File system.
    #[error("{file}: {source}")]
    Io {
        /// Path.
        file: String,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// The MCAP library refused.
    #[error("{file}: MCAP: {reason}")]
    Mcap {
        /// Path.
        file: String,
        /// What it said.
        reason: String,
    },
    /// Not an MCAP file at all.
    #[error("{file}: not an MCAP file (it does not start with the MCAP magic bytes)")]
    NotMcap {
        /// Path.
        file: String,
    },
    /// A known topic with an unexpected schema or encoding.
    #[error("{file}: channel {topic} has schema {found:?}, expected {expected:?} with JSON encoding")]
    Schema {
        /// Path.
        file: String,
        /// Topic.
        topic: String,
        /// Schema found.
        found: String,
        /// Schema expected.
        expected: String,
    },
    /// Reading the file would hold more memory than a read may take (see [`ReadLimits`]).
    #[error("{file}: reading it would hold at least {} in memory ({what}), more than the {} a read may take ({basis}); nothing of it was returned", crate::memory::mb(*needed), crate::memory::mb(*allowed))]
    TooLarge {
        /// Path.
        file: String,
        /// Bytes it would hold at least.
        needed: u64,
        /// Bytes a read may hold.
        allowed: u64,
        /// Where it went over: the file itself, or the chunk or message at an offset.
        what: String,
        /// Where the bound comes from.
        basis: String,
    },
    /// A message that does not decode.
    #[error("{file}: message {sequence} on {topic}: {reason}")]
    Message {
        /// Path.
        file: String,
        /// Topic.
        topic: String,
        /// MCAP sequence number.
        sequence: u32,
        /// Decoder message.
        reason: String,
    },
}
