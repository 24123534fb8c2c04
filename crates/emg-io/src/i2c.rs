//! The paper's EMG board as a [`Source`] (feature `i2c`): one ADS112C04 per electrode on one
//! I2C bus, read in channel order each frame, paced by the converters themselves (2000 SPS,
//! DRDY polled). [`SimulatedBoard`] is the same drivers on register models of the converters
//! whose inputs a simulated subject drives (wrap it in [`crate::pacing::Paced`] for real time):
//! the acquisition path without hardware.
//!
//! This module is why emg-io may depend on hand-hal (behind the feature): the drivers and
//! boards stay in the bottom crate, which knows nothing of streams.

use embedded_hal::i2c::I2c;
use hand_hal::boards::{BoardError, EmgBoard};
use hand_hal::sim::{SimAdc, SimBus};

use crate::sim::Simulator;
use crate::stream::{Chunk, Label, Source, StreamInfo};

/// Electrodes on the paper's EMG board.
pub const BOARD_CHANNELS: usize = 8;

/// The board's frame rate: every converter runs at 2000 samples/s (turbo mode,
/// `ads112c04::Config::emg_2000sps`).
pub const BOARD_SAMPLE_RATE_HZ: f64 = 2000.0;

/// A read that failed on the bus; the frames of the chunk it was reading are skipped in the
/// sequence (a gap the consumer sees), so nothing is glued together.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BoardReadError(#[from] pub BoardError);

/// The eight converters on one bus, read frame by frame.
pub struct I2cEmg<I2C> {
    i2c: I2C,
    bus: String,
    board: EmgBoard<BOARD_CHANNELS>,
    info: StreamInfo,
    seq: u64,
}

impl<I2C> std::fmt::Debug for I2cEmg<I2C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("I2cEmg").field("bus", &self.bus).field("seq", &self.seq).finish()
    }
}

impl<I2C: I2c> I2cEmg<I2C> {
    /// Resets, configures (with read-back) and starts every converter on `i2c` (named `bus` in
    /// errors).
    pub fn start(mut i2c: I2C, bus: impl Into<String>, board: EmgBoard<BOARD_CHANNELS>) -> Result<Self, BoardError> {
        let bus = bus.into();
        board.start(&mut i2c, &bus)?;
        let info = StreamInfo { channels: BOARD_CHANNELS, sample_rate_hz: BOARD_SAMPLE_RATE_HZ, units: "mV".into() };
        Ok(I2cEmg { i2c, bus, board, info, seq: 0 })
    }

    /// The bus (to drive a simulated one).
    pub fn bus_mut(&mut self) -> &mut I2C {
        &mut self.i2c
    }

    /// Up to `frames.len() / 8` frames; `feed` runs before each frame (a simulated subject
    /// sets the converters' inputs there) and gives its label.
    fn read_with(&mut self, frames: &mut [f32], labels: &mut [Label], mut feed: impl FnMut(&mut I2C, &mut Label)) -> Result<Chunk, BoardReadError> {
        let n = (frames.len() / BOARD_CHANNELS).min(labels.len());
        let first = self.seq;
        let mut out = [0.0f32; BOARD_CHANNELS];
        for i in 0..n {
            feed(&mut self.i2c, &mut labels[i]);
            if let Err(err) = self.board.read_frame(&mut self.i2c, &self.bus, &mut out) {
                self.seq = first + n as u64; // the chunk is lost: a gap in the sequence
                return Err(err.into());
            }
            frames[i * BOARD_CHANNELS..(i + 1) * BOARD_CHANNELS].copy_from_slice(&out);
            self.seq += 1;
        }
        let ns = (first as f64 * 1e9 / self.info.sample_rate_hz) as u64;
        Ok(Chunk { frames: n, first_seq: first, timestamp_ns: ns })
    }
}

impl<I2C: I2c> Source for I2cEmg<I2C> {
    type Error = BoardReadError;

    fn info(&self) -> &StreamInfo {
        &self.info
    }

    /// A real subject: the gesture performed is not known (labels `None`).
    fn read(&mut self, frames: &mut [f32], labels: &mut [Label]) -> Result<Option<Chunk>, BoardReadError> {
        self.read_with(frames, labels, |_, l| *l = None).map(Some)
    }
}

/// The board's drivers on converter models whose inputs a simulated subject drives (its
/// electrode voltages times the front-end gain). The models are always ready: it delivers as
/// fast as it is read.
#[derive(Debug)]
pub struct SimulatedBoard {
    emg: I2cEmg<SimBus>,
    subject: Simulator,
    gain: f32,
    addresses: [u8; BOARD_CHANNELS],
    frame: Vec<f32>,
    label: Vec<Label>,
}

impl SimulatedBoard {
    /// `board` on a simulated bus with a converter at each of its addresses, driven by
    /// `subject` (which must have 8 channels).
    pub fn new(board: EmgBoard<BOARD_CHANNELS>, subject: Simulator) -> Result<Self, BoardError> {
        let (addresses, gain) = (board.addresses(), board.front_end_gain());
        let mut bus = SimBus::default();
        for a in addresses {
            bus.adcs.insert(a, SimAdc::default());
        }
        let emg = I2cEmg::start(bus, "sim", board)?;
        let c = subject.info().channels;
        Ok(SimulatedBoard { emg, subject, gain, addresses, frame: vec![0.0; c], label: vec![None] })
    }

    /// Makes the next bus transaction fail (for fault-injection tests).
    pub fn fail_next_transaction(&mut self) {
        self.emg.bus_mut().fail_next = Some(embedded_hal::i2c::ErrorKind::Bus);
    }
}

impl Source for SimulatedBoard {
    type Error = BoardReadError;

    fn info(&self) -> &StreamInfo {
        &self.emg.info
    }

    fn read(&mut self, frames: &mut [f32], labels: &mut [Label]) -> Result<Option<Chunk>, BoardReadError> {
        let (subject, frame, label, gain, addresses) = (&mut self.subject, &mut self.frame, &mut self.label, self.gain, self.addresses);
        let chunk = self.emg.read_with(frames, labels, |bus, l| {
            let _ = subject.read(frame, label).unwrap_or_else(|e| match e {});
            *l = label[0];
            for (a, v) in addresses.iter().zip(frame.iter()) {
                if let Some(adc) = bus.adcs.get_mut(a) {
                    adc.input_mv = v * gain;
                }
            }
        })?;
        Ok(Some(chunk))
    }
}
