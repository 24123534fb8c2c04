//! The daemon's live EMG sources: the simulator (`source.kind = "sim"`), or the paper's EMG
//! board over I2C (`source.kind = "i2c"`): one ADS112C04 per electrode, read in channel order
//! each sample, paced by the converters themselves (2000 SPS, DRDY polled).
//!
//! `source.i2c.bus = "sim"` reads the simulated subject through register models of the eight
//! converters with the real drivers (the simulator's electrode voltages, times the front-end
//! gain, are the converters' inputs), paced in real time: the daemon's I2C acquisition path,
//! testable without hardware.

use std::convert::Infallible;

use emg_io::pacing::Paced;
use emg_io::sim::{Schedule, SimConfig, Simulator};
use emg_io::{Chunk, Label, Source, StreamInfo};
use hand_hal::boards::EmgBoard;
use hand_hal::linux::{open_bus, I2cdev};
use hand_hal::sim::{SimAdc, SimBus};

use crate::config::{Bus, Config, SourceKind};
use crate::hal::HalError;

/// Why a live source gave no samples.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// This read failed (a bus error); the next may succeed. The frames it cost are a gap.
    #[error("{0}")]
    Transient(HalError),
    /// The source cannot go on.
    #[error("{0}")]
    Fatal(String),
}

impl Source for LiveSource {
    type Error = ReadError;
    fn info(&self) -> &StreamInfo {
        LiveSource::info(self)
    }
    fn read(&mut self, frames: &mut [f32], labels: &mut [Label]) -> Result<Option<Chunk>, ReadError> {
        LiveSource::read(self, frames, labels).map_err(ReadError::Transient)
    }
}

/// Electrodes on the paper's EMG board.
pub const BOARD_CHANNELS: usize = 8;
/// The board's frame rate: every converter runs at 2000 samples/s (turbo mode,
/// `Config::emg_2000sps`).
pub const BOARD_SAMPLE_RATE_HZ: f64 = 2000.0;

/// The eight converters on one bus, read frame by frame.
#[allow(missing_debug_implementations)] // I2cdev is not Debug; LiveSource's Debug names it
pub struct I2cEmg<I2C> {
    i2c: I2C,
    bus: String,
    board: EmgBoard<BOARD_CHANNELS>,
    info: StreamInfo,
    seq: u64,
}

impl<I2C: embedded_hal::i2c::I2c> I2cEmg<I2C> {
    fn start(mut i2c: I2C, bus: String, board: EmgBoard<BOARD_CHANNELS>) -> Result<Self, HalError> {
        board.start(&mut i2c, &bus).map_err(|e| HalError(e.to_string()))?;
        let info = StreamInfo { channels: BOARD_CHANNELS, sample_rate_hz: BOARD_SAMPLE_RATE_HZ, units: "mV".into() };
        Ok(I2cEmg { i2c, bus, board, info, seq: 0 })
    }

    /// One frame into `out` (mV at the electrodes).
    fn frame(&mut self, out: &mut [f32; BOARD_CHANNELS]) -> Result<(), HalError> {
        self.board.read_frame(&mut self.i2c, &self.bus, out).map_err(|e| HalError(e.to_string()))
    }

}

/// The simulated subject behind the converter models.
#[allow(missing_debug_implementations)]
pub struct BusModel {
    sim: Simulator,
    gain: f32,
    addresses: [u8; BOARD_CHANNELS],
    buf: Vec<f32>,
    labels: Vec<Label>,
}

/// A live source for the source stage.
pub enum LiveSource {
    /// The simulator, paced or not.
    Sim(Box<dyn Source<Error = Infallible> + Send>),
    /// The EMG board on a Linux bus.
    I2c(I2cEmg<I2cdev>),
    /// The EMG board's drivers on converter models fed by the simulator, paced.
    I2cSim(Box<(I2cEmg<SimBus>, BusModel, std::time::Instant)>),
}

impl std::fmt::Debug for LiveSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.describe())
    }
}

fn simulator(cfg: &Config) -> Result<Simulator, HalError> {
    let sim_cfg = SimConfig {
        subject_seed: cfg.source.subject_seed,
        session_seed: cfg.source.session_seed,
        schedule: Schedule::Random { hold_s: (cfg.source.hold_s[0], cfg.source.hold_s[1]), rest_s: cfg.source.rest_s, count: None },
        ..SimConfig::default()
    };
    Simulator::new(sim_cfg).map_err(|e| HalError(format!("simulator: {e}")))
}

impl LiveSource {
    /// Opens the configured source; for I2C, opens the bus and resets, configures (with
    /// read-back) and starts every converter. Errors name the bus and the device.
    pub fn open(cfg: &Config) -> Result<LiveSource, HalError> {
        match cfg.source.kind {
            SourceKind::Sim => {
                let sim = simulator(cfg)?;
                Ok(LiveSource::Sim(if cfg.source.realtime { Box::new(Paced::new(sim)) } else { Box::new(sim) }))
            }
            SourceKind::I2c => {
                let board = cfg.source.i2c.board().map_err(|e| HalError(e.to_string()))?;
                if let Bus::Device(path) = &cfg.source.i2c.bus {
                    let bus = path.display().to_string();
                    let i2c = open_bus(&bus).map_err(|e| HalError(e.to_string()))?;
                    Ok(LiveSource::I2c(I2cEmg::start(i2c, bus, board)?))
                } else {
                    let mut model = SimBus::default();
                    for a in cfg.source.i2c.addresses {
                        model.adcs.insert(a, SimAdc::default());
                    }
                    let emg = I2cEmg::start(model, "sim".into(), board)?;
                    let sim = simulator(cfg)?;
                    let m = BusModel { sim, gain: cfg.source.i2c.front_end_gain, addresses: cfg.source.i2c.addresses, buf: vec![0.0; BOARD_CHANNELS], labels: vec![None] };
                    Ok(LiveSource::I2cSim(Box::new((emg, m, std::time::Instant::now()))))
                }
            }
        }
    }

    /// Makes the next bus transaction fail (only the simulated bus; for fault-injection tests).
    /// Returns whether it could.
    pub fn inject_bus_error(&mut self) -> bool {
        match self {
            LiveSource::I2cSim(b) => {
                b.0.i2c.fail_next = Some(embedded_hal::i2c::ErrorKind::Bus);
                true
            }
            _ => false,
        }
    }

    /// A short name for logs.
    pub fn describe(&self) -> &'static str {
        match self {
            LiveSource::Sim(_) => "simulated subject",
            LiveSource::I2c(_) => "EMG board over I2C (8 x ADS112C04)",
            LiveSource::I2cSim(_) => "EMG board drivers on a simulated bus, fed by the simulated subject",
        }
    }

    /// The stream.
    pub fn info(&self) -> &StreamInfo {
        match self {
            LiveSource::Sim(s) => s.info(),
            LiveSource::I2c(e) => &e.info,
            LiveSource::I2cSim(b) => &b.0.info,
        }
    }

    /// Up to `frames.len() / channels` frames. A bus error is returned once; the frames it cost
    /// are skipped in the sequence (a gap the inference stage sees and resets on).
    pub fn read(&mut self, frames: &mut [f32], labels: &mut [Label]) -> Result<Option<Chunk>, HalError> {
        match self {
            LiveSource::Sim(s) => Ok(s.read(frames, labels).unwrap_or_else(|e| match e {})),
            // A real subject: the gesture performed is not known.
            LiveSource::I2c(e) => read_board(e, frames, labels, |_, l| *l = None),
            LiveSource::I2cSim(b) => {
                let (emg, model, start) = &mut **b;
                let chunk = read_board(emg, frames, labels, |bus, l| model.feed(bus, l))?;
                if let Some(c) = &chunk {
                    // The converter models are always ready: pace like the real ones.
                    let due = std::time::Duration::from_nanos(c.timestamp_ns) + std::time::Duration::from_secs_f64(c.frames as f64 / emg.info.sample_rate_hz);
                    if let Some(wait) = due.checked_sub(start.elapsed()) {
                        std::thread::sleep(wait);
                    }
                }
                Ok(chunk)
            }
        }
    }
}

fn read_board<I2C: embedded_hal::i2c::I2c>(e: &mut I2cEmg<I2C>, frames: &mut [f32], labels: &mut [Label], mut feed: impl FnMut(&mut I2C, &mut Label)) -> Result<Option<Chunk>, HalError> {
    let n = (frames.len() / BOARD_CHANNELS).min(labels.len());
    let first = e.seq;
    let mut out = [0.0f32; BOARD_CHANNELS];
    for i in 0..n {
        feed(&mut e.i2c, &mut labels[i]);
        if let Err(err) = e.frame(&mut out) {
            // The chunk is lost: its frames become a gap in the sequence.
            e.seq = first + n as u64;
            return Err(err);
        }
        frames[i * BOARD_CHANNELS..(i + 1) * BOARD_CHANNELS].copy_from_slice(&out);
        e.seq += 1;
    }
    let ns = (first as f64 * 1e9 / e.info.sample_rate_hz) as u64;
    Ok(Some(Chunk { frames: n, first_seq: first, timestamp_ns: ns }))
}

impl BusModel {
    /// Sets the converters' inputs to the next simulated frame and gives its label.
    fn feed(&mut self, bus: &mut SimBus, label: &mut Label) {
        let _ = self.sim.read(&mut self.buf, &mut self.labels).unwrap_or_else(|e| match e {});
        *label = self.labels[0];
        for (a, v) in self.addresses.iter().zip(&self.buf) {
            if let Some(adc) = bus.adcs.get_mut(a) {
                adc.input_mv = v * self.gain;
            }
        }
    }
}
