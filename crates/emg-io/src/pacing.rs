//! Real-time pacing: deliver a source's chunks no faster than their timestamps.

use std::time::{Duration, Instant};

use crate::stream::{Chunk, Label, Source, StreamInfo};

/// Wraps a source so that each chunk is returned once the wall clock has reached its last
/// frame's time (the moment a real acquisition board would have it).
#[derive(Debug)]
pub struct Paced<S> {
    inner: S,
    start: Option<Instant>,
}

impl<S: Source> Paced<S> {
    /// Paces `inner` from the first read.
    pub fn new(inner: S) -> Self {
        Paced { inner, start: None }
    }

    /// The wrapped source.
    pub fn into_inner(self) -> S {
        self.inner
    }

    /// The wrapped source, in place (e.g. to inject a bus error into a simulated board).
    pub fn inner_mut(&mut self) -> &mut S {
        &mut self.inner
    }
}

impl<S: Source> Source for Paced<S> {
    type Error = S::Error;

    fn info(&self) -> &StreamInfo {
        self.inner.info()
    }

    fn read(&mut self, frames: &mut [f32], labels: &mut [Label]) -> Result<Option<Chunk>, Self::Error> {
        let start = *self.start.get_or_insert_with(Instant::now);
        let chunk = self.inner.read(frames, labels)?;
        if let Some(c) = &chunk {
            let due = Duration::from_nanos(c.timestamp_ns) + Duration::from_secs_f64(c.frames as f64 / self.inner.info().sample_rate_hz);
            if let Some(wait) = due.checked_sub(start.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        Ok(chunk)
    }
}
