//! The sections of the configuration that are plain settings: real time, the source, the window,
//! the voter and table, the limiter and safety, IPC.

use std::path::PathBuf;

use super::hal::{Bus, SafeStateKind};
use super::spans::exactly;
use crate::hop::Hop;
use serde::{Deserialize, Serialize};

/// Real-time scheduling: the thread layout and priorities of DESIGN.md ("Real time on two
/// cores"). Every switch is on by default and best-effort: an option the system does not permit
/// is reported once at start and the daemon runs on without it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// Run the stages under SCHED_FIFO: hand at `priority + 3`, source `+ 2`, decision `+ 1`,
    /// inference and the engine's second thread (if any, on the other CPUs) at `priority` (the
    /// observer and the model loader stay at normal priority).
    pub sched_fifo: bool,
    /// The base SCHED_FIFO priority (1..=96).
    pub priority: i32,
    /// Lock all memory (mlockall) so the hot path never page-faults.
    pub mlockall: bool,
    /// Give the inference stage CPUs of its own (`cpus`, or the last CPU this process may use)
    /// and keep every other thread of the pipeline off them. Needs two CPUs or more.
    pub pin: bool,
    /// The inference stage's CPUs (empty: the last one this process may use).
    pub cpus: Vec<usize>,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        RealtimeConfig { sched_fifo: true, priority: 50, mlockall: true, pin: true, cpus: Vec::new() }
    }
}

/// Sample source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SourceConfig {
    /// `sim` (the simulated subject) or `i2c` (the paper's EMG board, `[source.i2c]`). Recorded
    /// sessions go through `daemon replay`.
    pub kind: SourceKind,
    /// Simulated subject.
    pub subject_seed: u64,
    /// Simulated session.
    pub session_seed: u64,
    /// Each simulated gesture is held for a uniform time in this range, seconds.
    #[serde(deserialize_with = "exactly")]
    pub hold_s: [f64; 2],
    /// Rest between simulated gestures, seconds.
    pub rest_s: f64,
    /// Pace the source in real time (false: as fast as the pipeline goes).
    pub realtime: bool,
    /// A recorded session, for `kind = "file"`.
    pub file: FileSourceConfig,
    /// The EMG board, for `kind = "i2c"`.
    pub i2c: I2cSourceConfig,
    /// An LSL stream, for `kind = "lsl"`.
    pub lsl: LslSourceConfig,
}

/// An EMG stream on the Lab Streaming Layer (any amplifier with an LSL app): found by any of
/// name, type and source id; its channel count, format and nominal rate must be the model's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LslSourceConfig {
    /// The stream's name.
    pub name: Option<String>,
    /// The stream's content type (e.g. "EMG").
    #[serde(rename = "type")]
    pub stream_type: Option<String>,
    /// The stream's source id (the device's serial number, typically).
    pub source_id: Option<String>,
    /// How long to look for the stream at start, seconds.
    pub resolve_timeout_s: f64,
    /// A sample stamped further than this from where the stream's clock puts it is a
    /// discontinuity (missing samples: the pipeline resets), ms.
    pub gap_ms: f64,
    /// The stream's rate measured from its timestamps may differ from its nominal rate by this
    /// fraction before it is reported.
    pub max_rate_error: f64,
    /// Samples times this are mV (1000 for a stream in volts, 0.001 for one in microvolts).
    pub scale: f32,
}

impl Default for LslSourceConfig {
    fn default() -> Self {
        LslSourceConfig { name: None, stream_type: None, source_id: None, resolve_timeout_s: 10.0, gap_ms: 20.0, max_rate_error: 0.01, scale: 1.0 }
    }
}

/// A stream the daemon offers on LSL.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LslOutlet {
    /// Each window's class and probabilities.
    Prediction,
    /// Each voter decision (class, majority).
    Vote,
    /// Each finger command (five fingers and the fault code).
    Command,
}

/// Lab Streaming Layer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct LslConfig {
    /// liblsl to load; unset: the environment variable `EMG_HAND_LIBLSL`, then `liblsl.so` and
    /// `liblsl.so.2` on the loader's search path.
    pub library: Option<PathBuf>,
    /// Outlets to offer: any of `prediction`, `vote`, `command`.
    pub outlets: Vec<LslOutlet>,
}

/// The paper's EMG board: one ADS112C04 per electrode (AIN0-AIN1, gain 1, 2000 SPS turbo).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct I2cSourceConfig {
    /// Linux bus device, or `sim` for converter models fed by the simulated subject.
    pub bus: Bus,
    /// 7-bit address of each electrode's converter, in channel order.
    #[serde(deserialize_with = "exactly")]
    pub addresses: [u8; 8],
    /// Gain of the instrumentation amplifier in front of the converters (660 in the paper).
    pub front_end_gain: f32,
}

impl Default for I2cSourceConfig {
    fn default() -> Self {
        I2cSourceConfig { bus: Bus::Device("/dev/i2c-1".into()), addresses: [0x40, 0x41, 0x42, 0x43, 0x44, 0x45, 0x46, 0x47], front_end_gain: 660.0 }
    }
}

impl Default for SourceConfig {
    fn default() -> Self {
        SourceConfig {
            kind: SourceKind::Sim,
            subject_seed: 1,
            session_seed: 7,
            hold_s: [3.0, 6.0],
            rest_s: 0.0,
            realtime: true,
            file: FileSourceConfig::default(),
            i2c: I2cSourceConfig::default(),
            lsl: LslSourceConfig::default(),
        }
    }
}

/// A recorded session played as the live source (`source.kind = "file"`, see
/// [`crate::file_source`]): an MCAP session recorded by the daemon, written by
/// `emg_hand.write_session` or made by `daemon import-csv`, paced in real time unless
/// `source.realtime = false`; its labels give the accuracy.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FileSourceConfig {
    /// The session file.
    pub path: PathBuf,
    /// At the end of the file, start again after a one-frame sequence gap (false: the end of
    /// the file ends the run, the hand in its safe state).
    #[serde(rename = "loop")]
    pub repeat: bool,
}

/// Windowing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WindowConfig {
    /// `"auto"` (the default: the smallest multiple of 10 ms that the engine holds on this CPU,
    /// chosen at start) or samples: 20 = 10 ms (100 decisions/s), 200 = the paper's 100 ms loop.
    pub hop: Hop,
}

impl Default for WindowConfig {
    fn default() -> Self {
        WindowConfig { hop: Hop::Auto }
    }
}

/// The voter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VoterConfig {
    /// FIFO size (odd).
    pub fifo: usize,
    /// Reject predictions whose top probability is below this (0 = off, as in the paper).
    pub reject_below: f32,
    /// The model's class, by name, pushed on rejection; without one a rejected window relaxes
    /// the hand (no class index stands in for rest).
    pub rest_class: Option<String>,
}

impl Default for VoterConfig {
    fn default() -> Self {
        VoterConfig { fifo: 5, reject_below: 0.0, rest_class: None }
    }
}

/// The look-up table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct TableConfig {
    /// A table file; empty for the built-in default (Table VI, "Hand Close" = all ones).
    pub path: Option<PathBuf>,
}

/// The limiter: hand-hal's own configuration (`[limiter]`: `max_rate`, `max_accel`).
pub use hand_hal::safety::LimiterConfig;

/// Safety.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// `relax` (all fingers to 0, through the limiter) or `hold`.
    pub safe_state: SafeStateKind,
    /// Safe state when no command arrived for this long; 0 = two hops plus 5 ms.
    pub watchdog_ms: f64,
    /// A channel whose standard deviation over a window is below this (uV) is flat.
    pub flat_uv: f32,
    /// A window with more than this fraction of samples at the rail on a channel is saturated.
    pub saturation_fraction: f32,
    /// The amplifier rail, mV.
    pub rail_mv: f32,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        SafetyConfig { safe_state: SafeStateKind::Relax, watchdog_ms: 0.0, flat_uv: 1.0, saturation_fraction: 0.02, rail_mv: 5.0 }
    }
}

/// IPC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IpcConfig {
    /// Services are named `emg_hand/<instance>/...`.
    pub instance: String,
    /// Accept control commands (model reload) on `emg_hand/<instance>/control`. Off by default:
    /// without it nothing another process publishes changes what the daemon does. No control
    /// command moves the hand.
    pub control: bool,
}

impl Default for IpcConfig {
    fn default() -> Self {
        IpcConfig { instance: "default".into(), control: false }
    }
}

/// Where EMG comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceKind {
    /// The simulated subject.
    Sim,
    /// A recorded session played in real time (`[source.file]`).
    File,
    /// The paper's EMG board over I2C (`[source.i2c]`).
    I2c,
    /// An LSL stream (`[source.lsl]`, liblsl from `[lsl]`).
    Lsl,
}

/// Which hand the daemon drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HandKind {
    /// The simulated hand.
    Sim,
    /// The paper's boards over I2C (`[hal]`).
    I2c,
}
