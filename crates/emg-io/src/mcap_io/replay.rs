//! A session's raw EMG replayed as a source.

use super::schema::{check_raw, RawChunkMsg};
use super::session::{Session, SessionMessage};
use crate::stream::{Chunk, Label, Source, StreamInfo};

/// The longest gap between two raw chunks that a replayed session may have, seconds.
pub const MAX_GAP_S: f64 = 86_400.0;

/// Replays a session's raw EMG as a [`Source`] (as fast as possible; wrap it in
/// [`crate::pacing::Paced`] for the original pacing).
#[derive(Debug, Clone)]
pub struct ReplaySource {
    info: StreamInfo,
    chunks: Vec<RawChunkMsg>,
    next: usize,
    offset: usize,
}

/// A session with nothing to replay.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplayError {
    /// No raw chunks.
    #[error("the session has no /emg/raw messages")]
    NoRaw,
    /// Chunks that disagree about the stream's shape.
    #[error("raw chunk {seq}: {reason}")]
    Inconsistent {
        /// First sequence number of the chunk.
        seq: u64,
        /// What disagrees.
        reason: String,
    },
}

impl ReplaySource {
    /// The raw chunks of `session` (copied), checked for a consistent shape.
    pub fn new(session: &Session) -> Result<Self, ReplayError> {
        Self::from_chunks(session.raw().cloned().collect())
    }

    /// The raw chunks of `session`, moved out of it rather than copied (a long session is
    /// not held twice), checked for a consistent shape.
    pub fn from_session(session: Session) -> Result<Self, ReplayError> {
        let raw = session.messages.into_iter().filter_map(|(_, m)| if let SessionMessage::Raw(r) = m { Some(r) } else { None });
        Self::from_chunks(raw.collect())
    }

    fn from_chunks(chunks: Vec<RawChunkMsg>) -> Result<Self, ReplayError> {
        let first = chunks.first().ok_or(ReplayError::NoRaw)?;
        let (c, fs) = (first.channels, first.sample_rate_hz);
        let mut end: Option<u64> = None;
        for ch in &chunks {
            let bad = |reason: String| Err(ReplayError::Inconsistent { seq: ch.seq, reason });
            // A session built by hand has not been through read_session's checks.
            if let Err(reason) = check_raw(ch) {
                return bad(reason);
            }
            if ch.channels != c || ch.sample_rate_hz != fs {
                return bad(format!("{} channels at {} Hz, the first chunk has {c} at {fs}", ch.channels, ch.sample_rate_hz));
            }
            // A gap longer than a day is not a pause in a recording but a broken or crafted
            // sequence number; played, it would be reported as frames the observer lost.
            if let Some(e) = end.filter(|e| ch.seq > *e) {
                let gap_s = (ch.seq - e) as f64 / fs;
                if gap_s > MAX_GAP_S {
                    return bad(format!("{} frames ({:.1} days at {fs} Hz) missing after sample {e}: longer than any pause a recording has (at most a day)", ch.seq - e, gap_s / 86_400.0));
                }
            }
            end = Some(ch.seq + u64::from(ch.frames));
        }
        let info = StreamInfo { channels: c as usize, sample_rate_hz: fs, units: "mV".into() };
        Ok(ReplaySource { info, chunks, next: 0, offset: 0 })
    }

    /// Back to the first chunk, copying nothing (a looped replay, in a real-time stage).
    pub fn rewind(&mut self) {
        self.next = 0;
        self.offset = 0;
    }
}

impl Source for ReplaySource {
    type Error = std::convert::Infallible;

    fn info(&self) -> &StreamInfo {
        &self.info
    }

    /// Returns recorded frames in order, never merging across recorded chunks, so recorded gaps
    /// stay visible to [`crate::SequenceCheck`].
    fn read(&mut self, frames: &mut [f32], labels: &mut [Label]) -> Result<Option<Chunk>, Self::Error> {
        let c = self.info.channels;
        // Recorded chunks without frames are skipped, not taken for the end of the stream.
        while self.chunks.get(self.next).is_some_and(|ch| ch.frames == 0) {
            self.next += 1;
        }
        let Some(ch) = self.chunks.get(self.next) else { return Ok(None) };
        let left = ch.frames as usize - self.offset;
        let n = left.min(frames.len() / c).min(labels.len());
        if n == 0 {
            return Ok(None);
        }
        frames[..n * c].copy_from_slice(&ch.data[self.offset * c..(self.offset + n) * c]);
        for (l, &v) in labels[..n].iter_mut().zip(&ch.labels[self.offset..]) {
            *l = u8::try_from(v).ok();
        }
        let first_seq = ch.seq + self.offset as u64;
        let timestamp_ns = ch.timestamp_ns.saturating_add((self.offset as f64 * self.info.frame_period_ns()).round() as u64);
        self.offset += n;
        if self.offset == ch.frames as usize {
            self.next += 1;
            self.offset = 0;
        }
        Ok(Some(Chunk { frames: n, first_seq, timestamp_ns }))
    }
}
