//! Sliding windows over a stream, handed out as contiguous channels-last slices.
//!
//! Every accepted frame is written twice into a buffer of `2 * window` frames (at `i` and
//! `i + window`), so the last `window` frames are always one contiguous slice: the consumer
//! reads them in place, and nothing is allocated or copied per window.

/// Windowing parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WindowConfig {
    /// Frames per window (after decimation). 200 in the paper (100 ms at 2 kHz).
    pub window: usize,
    /// Frames between window starts (after decimation). 20 for the paper's 10 ms slide, 200 for
    /// its 100 ms real-time slide.
    pub hop: usize,
    /// Keep one input frame in `decimate` ("by jumping", as the paper turns 4 kHz into 2 kHz).
    pub decimate: usize,
}

impl Default for WindowConfig {
    fn default() -> Self {
        WindowConfig { window: 200, hop: 20, decimate: 1 }
    }
}

/// Bad windowing parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum WindowError {
    /// A zero field.
    #[error("window field `{0}` must be >= 1, found 0")]
    Zero(&'static str),
    /// Zero channels.
    #[error("windowing needs >= 1 channel, found 0")]
    NoChannels,
    /// A frame of the wrong width.
    #[error("frame holds {found} values, expected {expected} channels")]
    FrameWidth {
        /// Values given.
        found: usize,
        /// Channels.
        expected: usize,
    },
}

/// One window, borrowed from the [`Windower`].
#[derive(Debug, Clone, Copy)]
pub struct Window<'a> {
    /// `window * channels` floats, channels-last, oldest frame first.
    pub data: &'a [f32],
    /// Input sequence number of the first frame in the window.
    pub first_seq: u64,
    /// Input sequence number of the last frame.
    pub last_seq: u64,
    /// Windows emitted since the last reset, starting at 0.
    pub index: u64,
}

/// The ring buffer.
#[derive(Debug, Clone)]
pub struct Windower {
    cfg: WindowConfig,
    channels: usize,
    buf: Vec<f32>,
    seqs: Vec<u64>,
    pos: usize,
    accepted: u64,
    phase: usize,
    emitted: u64,
}

impl Windower {
    /// Allocates the buffer once.
    pub fn new(cfg: WindowConfig, channels: usize) -> Result<Self, WindowError> {
        for (name, v) in [("window", cfg.window), ("hop", cfg.hop), ("decimate", cfg.decimate)] {
            if v == 0 {
                return Err(WindowError::Zero(name));
            }
        }
        if channels == 0 {
            return Err(WindowError::NoChannels);
        }
        Ok(Windower { cfg, channels, buf: vec![0.0; 2 * cfg.window * channels], seqs: vec![0; 2 * cfg.window], pos: 0, accepted: 0, phase: 0, emitted: 0 })
    }

    /// The configuration.
    pub fn config(&self) -> WindowConfig {
        self.cfg
    }

    /// Forgets everything (after a gap: windows never span missing frames).
    pub fn reset(&mut self) {
        self.pos = 0;
        self.accepted = 0;
        self.phase = 0;
        self.emitted = 0;
    }

    /// Pushes one frame with its input sequence number; returns a window when one is due.
    pub fn push(&mut self, seq: u64, frame: &[f32]) -> Result<Option<Window<'_>>, WindowError> {
        let c = self.channels;
        if frame.len() != c {
            return Err(WindowError::FrameWidth { found: frame.len(), expected: c });
        }
        let keep = self.phase == 0;
        self.phase = (self.phase + 1) % self.cfg.decimate;
        if !keep {
            return Ok(None);
        }
        let w = self.cfg.window;
        let p = self.pos;
        self.buf[p * c..(p + 1) * c].copy_from_slice(frame);
        self.buf[(p + w) * c..(p + w + 1) * c].copy_from_slice(frame);
        self.seqs[p] = seq;
        self.seqs[p + w] = seq;
        self.pos = if p + 1 == w { 0 } else { p + 1 };
        self.accepted += 1;
        let n = self.accepted;
        if n < w as u64 || !(n - w as u64).is_multiple_of(self.cfg.hop as u64) {
            return Ok(None);
        }
        // The last `w` frames end at physical position p + w (the second copy).
        let start = p + 1;
        let index = self.emitted;
        self.emitted += 1;
        Ok(Some(Window { data: &self.buf[start * c..(start + w) * c], first_seq: self.seqs[start], last_seq: self.seqs[start + w - 1], index }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_parameters_are_refused() {
        assert_eq!(Windower::new(WindowConfig { hop: 0, ..WindowConfig::default() }, 8).unwrap_err(), WindowError::Zero("hop"));
        assert!(Windower::new(WindowConfig::default(), 0).is_err());
        let mut w = Windower::new(WindowConfig::default(), 2).unwrap();
        assert!(w.push(0, &[1.0]).is_err());
    }
}
