//! The stream model: what a source delivers and how continuity is checked.

/// A per-sample ground-truth label: the gesture class being performed, or `None` (rest, or
/// unknown for real recordings).
pub type Label = Option<u8>;

/// Static description of a stream.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamInfo {
    /// Electrodes per frame.
    pub channels: usize,
    /// Frames per second.
    pub sample_rate_hz: f64,
    /// Unit of the samples ("mV").
    pub units: String,
}

impl StreamInfo {
    /// Nanoseconds between frames.
    pub fn frame_period_ns(&self) -> f64 {
        1e9 / self.sample_rate_hz
    }
}

/// What one [`Source::read`] delivered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Chunk {
    /// Frames written (each `channels` floats, channels-last).
    pub frames: usize,
    /// Sequence number of the first frame (frame index since the stream began).
    pub first_seq: u64,
    /// Monotonic timestamp of the first frame, ns since the stream began.
    pub timestamp_ns: u64,
}

/// A source of EMG frames: the one trait at this boundary. The caller owns the buffers.
pub trait Source {
    /// What can go wrong.
    type Error: std::error::Error + Send + Sync + 'static;

    /// The stream's shape and rate.
    fn info(&self) -> &StreamInfo;

    /// Fills up to `frames.len() / channels` frames (channels-last) and as many `labels`,
    /// returning what was written, or `None` once the stream has ended. `labels` must be at
    /// least as long as the number of frames `frames` can hold.
    fn read(&mut self, frames: &mut [f32], labels: &mut [Label]) -> Result<Option<Chunk>, Self::Error>;
}

/// Continuity of a chunk relative to the previous one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Continuity {
    /// The first chunk, or one that follows the previous directly.
    Contiguous,
    /// Frames are missing: `missing` frames starting at `expected_seq`.
    Gap {
        /// Sequence number that was expected.
        expected_seq: u64,
        /// Frames missing.
        missing: u64,
    },
    /// The sequence went backwards or repeated (a replayed or reordered chunk).
    Backwards {
        /// Sequence number that was expected.
        expected_seq: u64,
        /// Sequence number found.
        found_seq: u64,
    },
    /// The timestamp is not monotonic, or disagrees with the sequence number by more than one
    /// frame period from the rate.
    ClockJump {
        /// Expected timestamp, ns.
        expected_ns: u64,
        /// Found timestamp, ns.
        found_ns: u64,
    },
}

/// Detects gaps and drops across chunks; it reports, never bridges.
#[derive(Debug, Clone)]
pub struct SequenceCheck {
    period_ns: f64,
    next: Option<(u64, u64)>,
    /// Gaps seen so far.
    pub gaps: u64,
    /// Frames missing in all gaps.
    pub missing_frames: u64,
}

impl SequenceCheck {
    /// A checker for a stream of this rate.
    pub fn new(info: &StreamInfo) -> Self {
        SequenceCheck { period_ns: info.frame_period_ns(), next: None, gaps: 0, missing_frames: 0 }
    }

    /// Where the next chunk should start, once a chunk was seen.
    pub fn expected_seq(&self) -> Option<u64> {
        self.next.map(|(seq, _)| seq)
    }

    /// Checks `chunk` and remembers where the next should start.
    pub fn check(&mut self, chunk: &Chunk) -> Continuity {
        let result = match self.next {
            None => Continuity::Contiguous,
            Some((seq, ts)) => {
                if chunk.first_seq > seq {
                    let missing = chunk.first_seq - seq;
                    self.gaps += 1;
                    self.missing_frames += missing;
                    Continuity::Gap { expected_seq: seq, missing }
                } else if chunk.first_seq < seq {
                    Continuity::Backwards { expected_seq: seq, found_seq: chunk.first_seq }
                } else if (chunk.timestamp_ns as f64 - ts as f64).abs() > self.period_ns {
                    Continuity::ClockJump { expected_ns: ts, found_ns: chunk.timestamp_ns }
                } else {
                    Continuity::Contiguous
                }
            }
        };
        // Saturating: a source at the top of u64 is refused as the past from there on, not a panic.
        let end_seq = chunk.first_seq.saturating_add(chunk.frames as u64);
        let end_ts = chunk.timestamp_ns.saturating_add((chunk.frames as f64 * self.period_ns).round() as u64);
        self.next = Some((end_seq, end_ts));
        result
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_and_reversals_are_reported() {
        let info = StreamInfo { channels: 8, sample_rate_hz: 2000.0, units: "mV".into() };
        let mut c = SequenceCheck::new(&info);
        let ch = |first_seq: u64, frames: usize| Chunk { frames, first_seq, timestamp_ns: first_seq * 500_000 };
        assert_eq!(c.check(&ch(0, 20)), Continuity::Contiguous);
        assert_eq!(c.check(&ch(20, 20)), Continuity::Contiguous);
        assert_eq!(c.check(&ch(60, 20)), Continuity::Gap { expected_seq: 40, missing: 20 });
        assert_eq!(c.check(&ch(70, 20)), Continuity::Backwards { expected_seq: 80, found_seq: 70 });
        assert_eq!((c.gaps, c.missing_frames), (1, 20));
        let mut c = SequenceCheck::new(&info);
        c.check(&ch(0, 20));
        let jumped = Chunk { frames: 20, first_seq: 20, timestamp_ns: 90_000_000 };
        assert!(matches!(c.check(&jumped), Continuity::ClockJump { expected_ns: 10_000_000, .. }));
    }
}
