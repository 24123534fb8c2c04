//! Sessions in MCAP: a recorder that other MCAP tools (Foxglove, the `mcap` CLI, Python's
//! `mcap`) can read, and a reader that recovers what a killed recorder left behind.
//!
//! | topic | schema (JSON Schema, JSON messages) | one message per |
//! |---|---|---|
//! | `/emg/raw` | `emg_hand.RawChunk` | chunk of samples: `data` channels-last, `labels`, and per-channel `mean_abs` for plotting |
//! | `/cnn/prediction` | `emg_hand.Prediction` | window: class probabilities and arg-max |
//! | `/vote` | `emg_hand.Vote` | window: voted class, majority or fallback |
//! | `/fingers/command` | `emg_hand.Fingers` | command sent to the hand |
//! | `/fingers/position` | `emg_hand.Fingers` | positions read from the hand |
//! | `/events` | `emg_hand.Event` | label change, fault, config change, gap, trial start |
//!
//! From Python, read a finished file with `mcap.reader.make_reader`; a file from a killed
//! recorder with `NonSeekingReader(f).iter_messages(log_time_order=False)` (measured with
//! `mcap` 1.6: `make_reader` fails on it, and the default log-time ordering buffers every
//! message and loses them all at the torn end).
//!
//! Log times are the stream's monotonic nanoseconds. Session facts (configuration, model file
//! hash, software version) are MCAP metadata records. Chunks are closed at least once a second,
//! so a killed recorder loses at most about a second.
//!
//! The reader takes no byte on trust: chunk, data-section and summary CRCs, every record length
//! and every message are checked; what fails is reported by file offset in
//! [`Recovery::damaged`] and skipped, and reading goes on (see [`read_session`]).

mod error;
mod frame;
mod reader;
mod recorder;
mod replay;
mod schema;
mod session;

pub use error::McapIoError;
pub use reader::{read_session, read_session_with};
pub use recorder::{Compression, Recorder};
pub use replay::{ReplayError, ReplaySource, MAX_GAP_S};
pub use schema::{EventMsg, FingersMsg, PredictionMsg, RawChunkMsg, VoteMsg, CHANNELS, MAX_RAW_CHANNELS};
pub use session::{Damage, ReadLimits, Recovery, Session, SessionMessage};

#[cfg(test)]
mod tests;
