//! Fault injection, for tests and demonstrations: a [`Source`] wrapper that damages what the
//! real source delivers, so the real-time source loop holds no test code.

use emg_io::{Chunk, Label, Source, StreamInfo};

use crate::emg_source::{LiveRead, ReadError};
use crate::payload::FaultKind;

/// A fault injected into the source over a span of stream time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InjectedFault {
    /// What: a signal fault (flat line, saturation, NaN) on `channel`, a source stall (chunks
    /// read and thrown away), a source error (bus errors; needs the simulated EMG bus), or a
    /// stage stall (the inference stage freezes once for the span).
    pub kind: FaultKind,
    /// Channel.
    pub channel: usize,
    /// From, seconds of stream time.
    pub from_s: f64,
    /// To.
    pub to_s: f64,
}

/// An engine made slower for a span of the run, as a host that other programs take over makes
/// it: each window costs `extra` more from `from_s` to `to_s` seconds after the engine's first
/// window (the automatic hop is tested against it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlowEngine {
    /// Added to every window in the span.
    pub extra: std::time::Duration,
    /// From, seconds after the first window.
    pub from_s: f64,
    /// To.
    pub to_s: f64,
    /// The engine's start-up timing taken as this (the hop `"auto"` starts from), so that a
    /// test of the governor does not start at its bound on a loaded host.
    pub start_median: Option<std::time::Duration>,
}

/// An engine with a [`SlowEngine`] span.
#[derive(Debug)]
pub struct Slowed {
    inner: Box<dyn crate::model::WindowClassifier>,
    slow: SlowEngine,
    first: Option<std::time::Instant>,
}

impl Slowed {
    /// Wraps `inner`.
    pub fn new(inner: Box<dyn crate::model::WindowClassifier>, slow: SlowEngine) -> Slowed {
        Slowed { inner, slow, first: None }
    }
}

impl crate::model::WindowClassifier for Slowed {
    fn classify(&mut self, window: &[f32], probabilities: &mut [f32]) -> bool {
        let t = self.first.get_or_insert_with(std::time::Instant::now).elapsed().as_secs_f64();
        if t >= self.slow.from_s && t < self.slow.to_s {
            std::thread::sleep(self.slow.extra);
        }
        self.inner.classify(window, probabilities)
    }

    fn engine(&self) -> String {
        self.inner.engine()
    }

    fn asleep_for_workers(&self) -> std::time::Duration {
        self.inner.asleep_for_workers()
    }
}

/// `inner` with `fault` applied while the stream time is inside its span.
#[derive(Debug)]
pub struct Faulty<S> {
    inner: S,
    fault: InjectedFault,
    /// Stream time reached, s (it runs on through a bus outage, as a real converter's does).
    stream_s: f64,
}

impl<S> Faulty<S> {
    /// Wraps `inner`.
    pub fn new(inner: S, fault: InjectedFault) -> Self {
        Faulty { inner, fault, stream_s: 0.0 }
    }

    fn active(&self, t: f64) -> bool {
        t >= self.fault.from_s && t < self.fault.to_s
    }
}

impl<S: LiveRead> Source for Faulty<S> {
    type Error = ReadError;

    fn info(&self) -> &StreamInfo {
        self.inner.info()
    }

    fn read(&mut self, frames: &mut [f32], labels: &mut [Label]) -> Result<Option<Chunk>, ReadError> {
        let rate = self.inner.info().sample_rate_hz;
        let channels = self.inner.info().channels;
        if self.fault.kind == FaultKind::SourceError && self.active(self.stream_s) {
            if !self.inner.fail_next_transaction() {
                return Err(ReadError::Fatal(format!("fault injection: {:?} needs the simulated EMG bus (source.i2c.bus = \"sim\")", self.fault.kind)));
            }
            self.stream_s += (frames.len() / channels.max(1)) as f64 / rate;
        }
        let Some(c) = self.inner.read(frames, labels)? else { return Ok(None) };
        self.stream_s = (c.first_seq + c.frames as u64) as f64 / rate;
        if !self.active(c.first_seq as f64 / rate) {
            return Ok(Some(c));
        }
        let ch = self.fault.channel.min(channels.saturating_sub(1));
        let samples = &mut frames[..c.frames * channels];
        match self.fault.kind {
            // Read and thrown away: the stream's sequence runs on, so the gap is seen.
            FaultKind::SourceStall => return Ok(Some(Chunk { frames: 0, ..c })),
            FaultKind::FlatLine => samples.iter_mut().skip(ch).step_by(channels).for_each(|v| *v = 0.0),
            FaultKind::Saturation => samples.iter_mut().skip(ch).step_by(channels).for_each(|v| *v = 5.0),
            FaultKind::NotANumber => samples[ch] = f32::NAN,
            _ => {}
        }
        Ok(Some(c))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::WindowClassifier;
    use std::time::Duration;

    /// An engine that has slept 7 ms for its other threads.
    #[derive(Debug)]
    struct Pooled;

    impl WindowClassifier for Pooled {
        fn classify(&mut self, _: &[f32], _: &mut [f32]) -> bool {
            true
        }
        fn engine(&self) -> String {
            "pooled".into()
        }
        fn asleep_for_workers(&self) -> Duration {
            Duration::from_millis(7)
        }
    }

    #[test]
    fn a_slowed_engine_passes_on_the_inner_engines_sleep_for_its_threads() {
        let slowed = Slowed::new(Box::new(Pooled), SlowEngine { extra: Duration::from_millis(1), from_s: 0.0, to_s: 1.0, start_median: None });
        // Its own sleep (the fault) is not the engine's threads': only the inner figure.
        assert_eq!(slowed.asleep_for_workers(), Duration::from_millis(7));
        assert_eq!(slowed.engine(), "pooled");
    }
}
