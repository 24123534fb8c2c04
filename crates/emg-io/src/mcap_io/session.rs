//! A session as read: its messages, metadata and what the reader recovered, and the bounds of a read.

use std::collections::BTreeMap;

use super::schema::{EventMsg, FingersMsg, PredictionMsg, RawChunkMsg, VoteMsg};

/// A decoded message with its log time.
#[derive(Debug, Clone, PartialEq)]
pub enum SessionMessage {
    /// `/emg/raw`.
    Raw(RawChunkMsg),
    /// `/cnn/prediction`.
    Prediction(PredictionMsg),
    /// `/vote`.
    Vote(VoteMsg),
    /// `/fingers/command`.
    Command(FingersMsg),
    /// `/fingers/position`.
    Position(FingersMsg),
    /// `/events`.
    Event(EventMsg),
}

impl SessionMessage {
    /// Bytes this message holds in memory, its heap and its place in [`Session::messages`]
    /// included: what [`ReadLimits`] counts.
    pub fn memory_bytes(&self) -> u64 {
        let heap = match self {
            SessionMessage::Raw(r) => 4 * r.data.capacity() + 2 * r.labels.capacity() + 4 * r.mean_abs.capacity(),
            SessionMessage::Prediction(p) => 4 * p.probabilities.capacity(),
            SessionMessage::Event(e) => e.kind.capacity() + e.detail.capacity(),
            SessionMessage::Vote(_) | SessionMessage::Command(_) | SessionMessage::Position(_) => 0,
        };
        (std::mem::size_of::<(u64, SessionMessage)>() + heap) as u64
    }
}

/// What reading a session may hold in memory at once: the file's bytes, the messages decoded
/// so far, and the chunk being decompressed. A compressed chunk may claim 64 MiB from a few
/// KiB, so a file of a few MiB can decode to gigabytes; past the bound the read is refused,
/// naming where, instead of ending the process in an allocation failure or the OOM killer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReadLimits {
    /// Bytes a read may hold at once.
    pub max_bytes: u64,
    /// Where the bound comes from, for the refusal.
    pub basis: String,
}

impl ReadLimits {
    /// Half of the memory the kernel can give without swapping when the read starts
    /// ([`crate::memory::available_bytes`]): the other half is left to the process that reads
    /// (a daemon driving a hand) and to the machine. No bound where the OS does not say.
    pub fn from_available_memory() -> Self {
        match crate::memory::available_bytes() {
            Some(free) => ReadLimits { max_bytes: free / 2, basis: format!("half of the {} this machine had available", crate::memory::mb(free)) },
            None => ReadLimits { max_bytes: u64::MAX, basis: "the available memory is unknown here".into() },
        }
    }
}

/// A part of a session file that failed a check and was skipped.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Damage {
    /// File offset of the record concerned: for anything inside a chunk (its records, its
    /// messages) the chunk's, otherwise the record's own (or where unreadable bytes begin).
    pub offset: u64,
    /// What failed, and what was skipped.
    pub reason: String,
}

impl std::fmt::Display for Damage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "offset {}: {}", self.offset, self.reason)
    }
}

/// How much of the file could be read, and what failed its checks.
///
/// A killed recorder leaves a torn last record: that is truncation, not damage (`finished` and
/// `complete` are false, `damaged` stays empty). Whatever else fails a check is listed in
/// `damaged`, and a file with any damage is never `complete`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recovery {
    /// File size.
    pub file_bytes: u64,
    /// Bytes up to the end of the last complete record.
    pub readable_bytes: u64,
    /// The recorder finished (footer and closing magic) and nothing is damaged: every record,
    /// chunk CRC, section CRC and message passed its checks.
    pub complete: bool,
    /// The file ends with its footer and closing magic, damaged or not.
    pub finished: bool,
    /// Chunks, records and messages that failed a check and were skipped, in the order found.
    pub damaged: Vec<Damage>,
}

impl Recovery {
    /// Bytes after the last complete record (lost).
    pub fn lost_bytes(&self) -> u64 {
        self.file_bytes.saturating_sub(self.readable_bytes)
    }
}

/// A session read back.
#[derive(Debug, Clone)]
pub struct Session {
    /// Messages in file order.
    pub messages: Vec<(u64, SessionMessage)>,
    /// Metadata records by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// What was recovered.
    pub recovery: Recovery,
}

impl Session {
    /// Raw chunks only.
    pub fn raw(&self) -> impl Iterator<Item = &RawChunkMsg> {
        self.messages.iter().filter_map(|(_, m)| if let SessionMessage::Raw(r) = m { Some(r) } else { None })
    }
}
