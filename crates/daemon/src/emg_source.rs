//! The daemon's live EMG sources, opened from `[source]`: the simulator (`source.kind = "sim"`),
//! or the paper's EMG board over I2C (`source.kind = "i2c"`, [`emg_io::i2c`]); with
//! `source.i2c.bus = "sim"` the board's drivers read the simulated subject through register
//! models of the eight converters, paced in real time; or an LSL stream (`source.kind = "lsl"`,
//! [`emg_io::lsl`], liblsl loaded at run time). All of them are [`Source`]s; this module only
//! chooses one from the configuration.

use std::sync::Arc;

use emg_io::i2c::{I2cEmg, SimulatedBoard};
use emg_io::lsl::{ClockMap, Lsl, LslError, LslQuery, LslSource, LslSourceConfig, LslStats};
use emg_io::pacing::Paced;
use emg_io::sim::{Schedule, SimConfig, Simulator};
use emg_io::{Chunk, Label, Source, StreamInfo};
use hand_hal::linux::open_bus;

use crate::config::{Bus, Config, SourceKind};
use crate::model::ModelDesc;

/// A read that failed but may succeed next time.
#[derive(Debug, thiserror::Error)]
pub enum TransientError {
    /// A bus error on the EMG board.
    #[error("{0}")]
    Board(#[from] emg_io::i2c::BoardReadError),
    /// An LSL stream lost (being reconnected) or off its nominal rate.
    #[error("{0}")]
    Lsl(LslError),
}

/// Why a live source gave no samples.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// This read failed (a bus error, a lost LSL stream); the next may succeed. The frames it
    /// cost are a gap.
    #[error("{0}")]
    Transient(TransientError),
    /// The source cannot go on.
    #[error("{0}")]
    Fatal(String),
}

impl From<std::convert::Infallible> for ReadError {
    fn from(e: std::convert::Infallible) -> ReadError {
        match e {}
    }
}

impl From<emg_io::i2c::BoardReadError> for ReadError {
    fn from(e: emg_io::i2c::BoardReadError) -> ReadError {
        ReadError::Transient(TransientError::Board(e))
    }
}

impl From<LslError> for ReadError {
    fn from(e: LslError) -> ReadError {
        if e.is_transient() {
            ReadError::Transient(TransientError::Lsl(e))
        } else {
            ReadError::Fatal(e.to_string())
        }
    }
}

/// A source the daemon reads: its errors say whether the next read may succeed.
pub trait LiveRead: Source<Error = ReadError> + Send {
    /// Makes the next bus transaction fail (only the simulated EMG bus: fault injection);
    /// false where there is no bus to fail.
    fn fail_next_transaction(&mut self) -> bool {
        false
    }
}

/// A library source with its errors as [`ReadError`]s.
struct Mapped<T>(T);

impl<T: Source> Source for Mapped<T>
where
    ReadError: From<T::Error>,
{
    type Error = ReadError;

    fn info(&self) -> &StreamInfo {
        self.0.info()
    }

    fn read(&mut self, frames: &mut [f32], labels: &mut [Label]) -> Result<Option<Chunk>, ReadError> {
        self.0.read(frames, labels).map_err(ReadError::from)
    }
}

impl<T: Source + Send> LiveRead for Mapped<T> where ReadError: From<T::Error> {}

/// The EMG board's drivers on a simulated bus, paced like the real converters; its bus can be
/// made to fail.
struct SimBusBoard(Mapped<Paced<SimulatedBoard>>);

impl Source for SimBusBoard {
    type Error = ReadError;

    fn info(&self) -> &StreamInfo {
        self.0.info()
    }

    fn read(&mut self, frames: &mut [f32], labels: &mut [Label]) -> Result<Option<Chunk>, ReadError> {
        self.0.read(frames, labels)
    }
}

impl LiveRead for SimBusBoard {
    fn fail_next_transaction(&mut self) -> bool {
        self.0 .0.inner_mut().fail_next_transaction();
        true
    }
}

/// The configured source, behind [`Source`], with what the daemon says of it.
pub struct LiveSource {
    source: Box<dyn LiveRead>,
    describe: &'static str,
    lsl: Option<(Arc<ClockMap>, Arc<LslStats>)>,
}

impl LiveSource {
    fn new(source: impl LiveRead + 'static, describe: &'static str) -> LiveSource {
        LiveSource { source: Box::new(source), describe, lsl: None }
    }

    /// The simulated subject `sim`, paced in real time where `realtime`.
    pub fn simulated(sim: Simulator, realtime: bool) -> LiveSource {
        let name = "simulated subject";
        if realtime {
            LiveSource::new(Mapped(Paced::new(sim)), name)
        } else {
            LiveSource::new(Mapped(sim), name)
        }
    }
}

/// Loads liblsl as `[lsl]` and the environment (`EMG_HAND_LIBLSL`) say.
pub fn load_lsl(cfg: &Config) -> Result<Lsl, LslError> {
    Lsl::load(cfg.lsl.library.as_deref(), std::env::var_os(emg_io::lsl::LIBLSL_ENV))
}

impl std::fmt::Debug for LiveSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.describe())
    }
}

fn simulator(cfg: &Config) -> anyhow::Result<Simulator> {
    let sim_cfg = SimConfig {
        subject_seed: cfg.source.subject_seed,
        session_seed: cfg.source.session_seed,
        schedule: Schedule::Random { hold_s: (cfg.source.hold_s[0], cfg.source.hold_s[1]), rest_s: cfg.source.rest_s, count: None },
        ..SimConfig::default()
    };
    Simulator::new(sim_cfg).map_err(|e| anyhow::anyhow!("simulator: {e}"))
}

impl LiveSource {
    /// Opens the configured source; for I2C, opens the bus and resets, configures (with
    /// read-back) and starts every converter. Errors name the field, the bus and the device.
    pub fn open(cfg: &Config) -> anyhow::Result<LiveSource> {
        Self::open_for_model(cfg, None)
    }

    /// As [`LiveSource::open`]; an LSL stream is checked against `model` (channels, rate) as it
    /// is resolved, so that a mismatch names the stream and both figures (without a model, the
    /// shipped one's 8 channels at 2 kHz), and a recorded session against the model's channels,
    /// rate, units and class names ([`ModelDesc::check_session`]).
    pub fn open_for_model(cfg: &Config, model: Option<&ModelDesc>) -> anyhow::Result<LiveSource> {
        Ok(match cfg.source.kind {
            SourceKind::Lsl => {
                let (channels, sample_rate_hz) = model.map(|m| (m.channels, m.sample_rate_hz)).unwrap_or((emg_cnn::ModelSpec::table1().input.channels, emg_cnn::ModelSpec::table1().sample_rate_hz));
                let l = &cfg.source.lsl;
                let lsl_cfg = LslSourceConfig {
                    query: LslQuery { name: l.name.clone(), stream_type: l.stream_type.clone(), source_id: l.source_id.clone(), hostname: None },
                    resolve_timeout: std::time::Duration::from_secs_f64(l.resolve_timeout_s),
                    channels,
                    sample_rate_hz,
                    gap_s: l.gap_ms / 1000.0,
                    max_rate_error: l.max_rate_error,
                    scale: l.scale,
                };
                let lsl = LslSource::open(load_lsl(cfg)?, lsl_cfg)?;
                let clock = (lsl.clock(), lsl.stats());
                LiveSource { lsl: Some(clock), ..LiveSource::new(Mapped(lsl), "LSL stream") }
            }
            SourceKind::Sim => LiveSource::simulated(simulator(cfg)?, cfg.source.realtime),
            SourceKind::I2c => {
                let board = cfg.source.i2c.board()?;
                match &cfg.source.i2c.bus {
                    Bus::Device(path) => {
                        let bus = path.display().to_string();
                        let i2c = open_bus(&bus)?;
                        LiveSource::new(Mapped(I2cEmg::start(i2c, bus, board)?), "EMG board over I2C (8 x ADS112C04)")
                    }
                    Bus::Sim => LiveSource::new(SimBusBoard(Mapped(Paced::new(SimulatedBoard::new(board, simulator(cfg)?)?))), "EMG board drivers on a simulated bus, fed by the simulated subject"),
                }
            }
            SourceKind::File => {
                let f = crate::file_source::FileSource::open(&cfg.source.file.path, cfg.source.file.repeat)?;
                if let Some(m) = model {
                    m.check_session(f.desc(), &cfg.source.file.path.display().to_string(), &cfg.model.path)?;
                }
                let name = "recorded session (source.file.path)";
                if cfg.source.realtime {
                    LiveSource::new(Mapped(Paced::new(f)), name)
                } else {
                    LiveSource::new(Mapped(f), name)
                }
            }
        })
    }

    /// A short name for logs.
    pub fn describe(&self) -> &'static str {
        self.describe
    }

    /// For an LSL source: the LSL time of its samples and its counters (for the outlets and the
    /// closing report).
    pub fn lsl(&self) -> Option<(Arc<ClockMap>, Arc<LslStats>)> {
        self.lsl.clone()
    }
}

impl Source for LiveSource {
    type Error = ReadError;

    fn info(&self) -> &StreamInfo {
        self.source.info()
    }

    fn read(&mut self, frames: &mut [f32], labels: &mut [Label]) -> Result<Option<Chunk>, ReadError> {
        self.source.read(frames, labels)
    }
}

impl LiveRead for LiveSource {
    fn fail_next_transaction(&mut self) -> bool {
        self.source.fail_next_transaction()
    }
}
