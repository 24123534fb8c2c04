//! The daemon's TOML configuration. Defaults are [`Config::default`]; `daemon config generate`
//! prints them. Unknown fields and bad values are refused naming the file, line and field.

use std::path::{Path, PathBuf};

use serde::de::{DeserializeOwned, DeserializeSeed, Error as _, IgnoredAny, MapAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize};

/// Everything the daemon needs.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Where samples come from.
    pub source: SourceConfig,
    /// Windowing.
    pub window: WindowConfig,
    /// The CNN.
    pub model: ModelConfig,
    /// The voter.
    pub voter: VoterConfig,
    /// The class -> fingers table.
    pub table: TableConfig,
    /// The command limiter.
    pub limiter: LimiterConfig,
    /// Safe state and fault detection.
    pub safety: SafetyConfig,
    /// The hand.
    pub hal: HalConfig,
    /// iceoryx2 services.
    pub ipc: IpcConfig,
    /// Real-time options for the inference, decision and hand stages.
    pub realtime: RealtimeConfig,
    /// Lab Streaming Layer: the library and the outlets (`source.kind = "lsl"` reads from it).
    pub lsl: LslConfig,
}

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
    /// Hop in samples: 20 = 10 ms (100 decisions/s), 200 = the paper's 100 ms real-time loop.
    pub hop: usize,
}

impl Default for WindowConfig {
    fn default() -> Self {
        WindowConfig { hop: 20 }
    }
}

/// The CNN.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// Weights file.
    pub path: PathBuf,
    /// Engine threads: `auto` (the default: one on AMX, two elsewhere, see [`Threads`] and
    /// DESIGN.md "Real time on two cores") or a count (1 = no pool).
    pub threads: Threads,
    /// `auto` (bf16 where the CPU has AVX-512: AMX, AVX512_BF16, or bf16 weights on AVX-512F; else f32), `f32`, `bf16` or `int8` (AVX512_VNNI; see DESIGN.md).
    pub precision: Precision,
    /// `auto`, `faer`, `avx2`, `avx512`, `avx512bf16`, `amx` or `avx512vnni`; the environment variable `EMG_CNN_KERNEL` steers
    /// `auto` (to compare paths without editing the configuration).
    pub kernel: Kernel,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig { path: default_model_path(), threads: Threads::Auto, precision: Precision(emg_cnn::Precision::Auto), kernel: Kernel(emg_cnn::Kernel::Auto) }
    }
}

impl ModelConfig {
    /// The engine session the daemon runs: one window at a time, `threads = "auto"` resolved
    /// for the kernel this CPU runs and the CPUs the calling thread may use.
    pub fn session_config(&self) -> emg_cnn::SessionConfig {
        let one = emg_cnn::SessionConfig { threads: 1, max_batch: 1, precision: self.precision.0, kernel: self.kernel.0 };
        // A configuration that cannot run keeps one thread; the session refuses it, naming why.
        let kernel = one.resolve().map_or(emg_cnn::Kernel::Auto, |(k, _)| k);
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        emg_cnn::SessionConfig { threads: self.threads.resolve(kernel, cpus), ..one }
    }

    /// Fixes `threads = "auto"` to its count here, from a thread not yet pinned (a pinned
    /// thread sees only its own CPUs): the pipeline does this before it lays its threads out.
    pub fn fix_threads(&mut self) {
        self.threads = Threads::Count(self.session_config().threads);
    }
}

/// How many threads run the engine, as written in the configuration: `"auto"` or a count.
///
/// `Auto` is one thread where the kernel is AMX (a Table I window in 2-6 ms on one core: the
/// engine keeps a core to itself and nothing shares it) and two elsewhere, where one core needs
/// about 9-11 ms a window on AVX-512F, more than the 10 ms hop: the second thread runs on the
/// other core at the lowest real-time priority, below the source, decision and hand stages
/// (DESIGN.md "Real time on two cores"). One thread where the process may use one CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Threads {
    /// Chosen from the kernel and the CPUs (the default).
    Auto,
    /// This many (1..=64).
    Count(usize),
}

impl Threads {
    /// The thread count for a session on `kernel` (resolved, not `Auto`) with `cpus` usable CPUs.
    pub fn resolve(self, kernel: emg_cnn::Kernel, cpus: usize) -> usize {
        match self {
            Threads::Count(n) => n,
            Threads::Auto if kernel == emg_cnn::Kernel::AmxBf16 => 1,
            Threads::Auto => cpus.clamp(1, 2),
        }
    }
}

impl From<usize> for Threads {
    fn from(n: usize) -> Threads {
        Threads::Count(n)
    }
}

impl std::str::FromStr for Threads {
    type Err = String;
    fn from_str(s: &str) -> Result<Threads, String> {
        if s.eq_ignore_ascii_case("auto") {
            return Ok(Threads::Auto);
        }
        s.parse().map(Threads::Count).map_err(|_| format!("expected a thread count or \"auto\", found {s:?}"))
    }
}

impl Serialize for Threads {
    fn serialize<Z: serde::Serializer>(&self, z: Z) -> Result<Z::Ok, Z::Error> {
        match self {
            Threads::Auto => z.serialize_str("auto"),
            Threads::Count(n) => z.serialize_u64(*n as u64),
        }
    }
}

impl<'de> Deserialize<'de> for Threads {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Threads, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = Threads;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a thread count or \"auto\"")
            }
            fn visit_u64<E: serde::de::Error>(self, n: u64) -> Result<Threads, E> {
                usize::try_from(n).map(Threads::Count).map_err(|_| E::invalid_value(serde::de::Unexpected::Unsigned(n), &self))
            }
            fn visit_i64<E: serde::de::Error>(self, n: i64) -> Result<Threads, E> {
                usize::try_from(n).map(Threads::Count).map_err(|_| E::invalid_value(serde::de::Unexpected::Signed(n), &self))
            }
            fn visit_str<E: serde::de::Error>(self, s: &str) -> Result<Threads, E> {
                if s.eq_ignore_ascii_case("auto") {
                    Ok(Threads::Auto)
                } else {
                    Err(E::invalid_value(serde::de::Unexpected::Str(s), &self))
                }
            }
        }
        d.deserialize_any(V)
    }
}

/// The engine's precision, as written in the configuration (`auto`, `f32`, `bf16`, `int8`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Precision(pub emg_cnn::Precision);

impl TryFrom<String> for Precision {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse().map(Precision)
    }
}

impl From<Precision> for String {
    fn from(p: Precision) -> String {
        match p.0 {
            emg_cnn::Precision::F32 => "f32",
            emg_cnn::Precision::Bf16 => "bf16",
            emg_cnn::Precision::Auto => "auto",
            emg_cnn::Precision::Int8 => "int8",
        }
        .into()
    }
}

/// The engine's kernel, as written in the configuration (`auto`, `faer`, `avx2`, `avx512`, `avx512bf16`, `amx`, `avx512vnni`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Kernel(pub emg_cnn::Kernel);

impl TryFrom<String> for Kernel {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse().map(Kernel)
    }
}

impl From<Kernel> for String {
    fn from(k: Kernel) -> String {
        k.0.to_string()
    }
}

/// The shipped model, found relative to the workspace (for `cargo run`) or the current directory.
pub fn default_model_path() -> PathBuf {
    let in_repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/table1-sim.safetensors");
    if in_repo.exists() {
        in_repo
    } else {
        PathBuf::from("models/table1-sim.safetensors")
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

/// The limiter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimiterConfig {
    /// Strokes per second.
    pub max_rate: f32,
    /// Strokes per second squared.
    pub max_accel: f32,
}

impl Default for LimiterConfig {
    /// hand-hal's defaults.
    fn default() -> Self {
        let d = hand_hal::safety::LimiterConfig::default();
        LimiterConfig { max_rate: d.max_rate, max_accel: d.max_accel }
    }
}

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

/// The hand.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HalConfig {
    /// `sim` (the simulated hand) or `i2c` (the paper's boards, see `crate::hal`).
    pub kind: HandKind,
    /// For `i2c`: the Linux bus device, e.g. `/dev/i2c-1`, or `sim` for the simulated bus.
    pub bus: Bus,
    /// The actuator DAC (LTC2605).
    pub dac: DacConfig,
    /// The flex-sensor ADCs (ADS112C04, single-ended AIN0, gain 1).
    pub flex: FlexConfig,
    /// Control period of the hand stage, ms: the limiter and watchdog run, the actuators are
    /// written and the positions read this often (and at every new command). Five DAC writes
    /// and five ADC reads take about 1.7 ms on a 400 kHz bus.
    pub period_ms: f64,
}

impl Default for HalConfig {
    fn default() -> Self {
        HalConfig { kind: HandKind::Sim, bus: Bus::Device("/dev/i2c-1".into()), dac: DacConfig::default(), flex: FlexConfig::default(), period_ms: 5.0 }
    }
}

/// The actuator DAC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DacConfig {
    /// 7-bit I2C address (0x10: CA2..CA0 to GND).
    pub address: u8,
    /// DAC channel (A..H) of each finger: thumb, index, middle, ring, little.
    #[serde(deserialize_with = "exactly")]
    pub channels: [DacChannel; 5],
    /// DAC reference, volts.
    pub vref_volts: f32,
    /// Actuator input for a full stroke, volts (<= the reference).
    pub full_scale_volts: f32,
}

impl Default for DacConfig {
    fn default() -> Self {
        DacConfig { address: 0x10, channels: [DacChannel::A, DacChannel::B, DacChannel::C, DacChannel::D, DacChannel::E], vref_volts: 4.0, full_scale_volts: 4.0 }
    }
}

/// The flex sensors. The default calibration is a placeholder: measure each finger relaxed and
/// fully flexed on your hand.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FlexConfig {
    /// 7-bit address of each finger's ADC (thumb..little).
    #[serde(deserialize_with = "exactly")]
    pub addresses: [u8; 5],
    /// Reading with the finger relaxed, mV.
    #[serde(deserialize_with = "exactly")]
    pub relaxed_mv: [f32; 5],
    /// Reading with the finger fully flexed, mV.
    #[serde(deserialize_with = "exactly")]
    pub contracted_mv: [f32; 5],
    /// Readings up to this fraction of the stroke outside the calibration count as the end
    /// position; further out they are a sensor fault (0..=0.5).
    pub tolerance: f32,
}

impl Default for FlexConfig {
    fn default() -> Self {
        FlexConfig { addresses: [0x48, 0x49, 0x4A, 0x4B, 0x4C], relaxed_mv: [200.0; 5], contracted_mv: [1800.0; 5], tolerance: 0.05 }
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

/// An I2C bus: a Linux device, or `sim` for register models of the chips on a simulated bus.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Bus {
    /// The simulated bus (`"sim"`).
    Sim,
    /// A Linux I2C device, e.g. `/dev/i2c-1`.
    Device(PathBuf),
}

impl TryFrom<String> for Bus {
    type Error = String;
    fn try_from(s: String) -> Result<Bus, String> {
        match s.as_str() {
            "" => Err("must name the I2C device (e.g. \"/dev/i2c-1\") or \"sim\"".into()),
            "sim" => Ok(Bus::Sim),
            _ => Ok(Bus::Device(PathBuf::from(s))),
        }
    }
}

impl From<Bus> for String {
    fn from(b: Bus) -> String {
        b.to_string()
    }
}

impl std::fmt::Display for Bus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Bus::Sim => f.write_str("sim"),
            Bus::Device(p) => write!(f, "{}", p.display()),
        }
    }
}

/// What `daemon safe-state` reads of a configuration ([`Config::for_safe_state`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SafeStateCall {
    /// The hand.
    pub hal: HalConfig,
    /// Its safe state.
    pub safe_state: SafeStateKind,
    /// The daemon's instance (a live daemon there is driving the hand).
    pub instance: String,
}

/// What the hand does in its safe state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SafeStateKind {
    /// Every finger to 0 (fully relaxed), through the limiter.
    Relax,
    /// Keep the last output.
    Hold,
}

impl SafeStateKind {
    /// The supervisor's safe state.
    pub fn hal(self) -> hand_hal::safety::SafeState {
        match self {
            SafeStateKind::Relax => hand_hal::safety::SafeState::Relax,
            SafeStateKind::Hold => hand_hal::safety::SafeState::Hold,
        }
    }
}

impl std::fmt::Display for SafeStateKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            SafeStateKind::Relax => "relax",
            SafeStateKind::Hold => "hold",
        })
    }
}

/// An LTC2605 output channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub enum DacChannel {
    A,
    B,
    C,
    D,
    E,
    F,
    G,
    H,
}

impl DacChannel {
    /// The driver's channel.
    pub fn hal(self) -> hand_hal::drivers::ltc2605::Channel {
        use hand_hal::drivers::ltc2605::Channel;
        [Channel::A, Channel::B, Channel::C, Channel::D, Channel::E, Channel::F, Channel::G, Channel::H][self.index()]
    }
    /// 0 for A .. 7 for H.
    pub fn index(self) -> usize {
        self as usize
    }
}

/// A board setting that does not make a working board, with the field it is in.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BoardConfigError {
    /// The configuration field, e.g. `hal.dac.channels`.
    pub field: &'static str,
    /// What is wrong.
    pub reason: String,
}

impl std::fmt::Display for BoardConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "field `{}`: {}", self.field, self.reason)
    }
}

impl std::error::Error for BoardConfigError {}

impl HalConfig {
    /// The actuator and position boards `[hal]` describes, checked.
    pub fn boards(&self) -> Result<(hand_hal::boards::ActuatorBoard, hand_hal::boards::PositionBoard), BoardConfigError> {
        use hand_hal::boards::{ActuatorBoard, AdcChannel, FlexCalibration, PositionBoard};
        use hand_hal::drivers::ads112c04::{Config as AdcConfig, Gain, Mux};
        use hand_hal::drivers::ltc2605::VoltageRange;
        let bad = |field, e: &dyn std::fmt::Display| BoardConfigError { field, reason: e.to_string() };
        let map = self.dac.channels.map(DacChannel::hal);
        let range = VoltageRange::new(self.dac.vref_volts, self.dac.full_scale_volts).map_err(|e| bad("hal.dac", &e))?;
        let actuators = ActuatorBoard::new(self.dac.address, map, range).map_err(|e| bad("hal.dac.channels", &e))?;
        let ch = |address| AdcChannel { address, config: AdcConfig::emg_2000sps(Mux::Ain0Avss, Gain::G1) };
        let mut cal = [FlexCalibration { relaxed_mv: 0.0, contracted_mv: 0.0 }; 5];
        for (i, c) in cal.iter_mut().enumerate() {
            *c = FlexCalibration { relaxed_mv: self.flex.relaxed_mv[i], contracted_mv: self.flex.contracted_mv[i] };
        }
        let positions = PositionBoard::new(self.flex.addresses.map(ch), cal, self.flex.tolerance).map_err(|e| bad("hal.flex", &e))?;
        Ok((actuators, positions))
    }
}

impl I2cSourceConfig {
    /// The paper's EMG board as `[source.i2c]` describes it, checked.
    pub fn board(&self) -> Result<hand_hal::boards::EmgBoard<8>, BoardConfigError> {
        use hand_hal::boards::{AdcChannel, EmgBoard};
        use hand_hal::drivers::ads112c04::{Config as AdcConfig, Gain, Mux};
        let ch = |address| AdcChannel { address, config: AdcConfig::emg_2000sps(Mux::Ain0Ain1, Gain::G1) };
        EmgBoard::new(self.addresses.map(ch), self.front_end_gain).map_err(|e| BoardConfigError { field: "source.i2c", reason: e.to_string() })
    }
}

/// `address = 16` -> `address = 0x10`; `0.019999999552965164` (an f32 widened) -> `0.02`.
fn tidy_line(line: &str) -> String {
    let Some((key, value)) = line.split_once(" = ") else { return line.to_string() };
    if value.contains('"') {
        return line.to_string();
    }
    let hex = matches!(key.trim(), "address" | "addresses");
    let fix = |tok: &str| -> String {
        if hex {
            if let Ok(v) = tok.parse::<u8>() {
                return format!("0x{v:02x}");
            }
        }
        if tok.contains('.') {
            if let Ok(v) = tok.parse::<f64>() {
                let f = v as f32;
                if f64::from(f) == v {
                    return format!("{f:?}");
                }
            }
        }
        tok.to_string()
    };
    let mut out = String::new();
    let mut tok = String::new();
    for ch in value.chars() {
        if ch.is_ascii_alphanumeric() || matches!(ch, '.' | '-' | '+' | '_') {
            tok.push(ch);
        } else {
            out.push_str(&fix(&tok));
            tok.clear();
            out.push(ch);
        }
    }
    out.push_str(&fix(&tok));
    format!("{key} = {out}")
}

/// The largest `voter.fifo`. The voter keeps one slot per entry and its decision lags by half
/// the FIFO: 1001 entries at a 10 ms hop lag 5 s, no longer a control loop. (The aggregator sets
/// no upper limit; an unchecked `usize::MAX / 2` made the decision stage panic allocating it.)
pub const MAX_FIFO: usize = 1001;

/// The longest simulated hold or rest, seconds.
pub const MAX_SIM_SECONDS: f64 = 3600.0;

/// A fixed-size array from a TOML array of exactly `N` values. serde's own `[T; N]` takes the
/// first `N` values and ignores the rest, so `hold_s = [3.0, 6.0, "junk"]` would load.
fn exactly<'de, D, T, const N: usize>(d: D) -> Result<[T; N], D::Error>
where
    D: Deserializer<'de>,
    T: DeserializeOwned,
{
    let values = Vec::<toml::Value>::deserialize(d)?;
    if values.len() != N {
        return Err(D::Error::custom(format!("expected {N} values, found {}", values.len())));
    }
    let parsed = values.into_iter().enumerate().map(|(i, v)| T::deserialize(v).map_err(|e| D::Error::custom(format!("value {i}: {}", e.message())))).collect::<Result<Vec<T>, D::Error>>()?;
    parsed.try_into().map_err(|_| D::Error::custom(format!("expected {N} values")))
}

/// 1-based line of byte `at`.
fn line_of(text: &str, at: usize) -> usize {
    text.as_bytes()[..at.min(text.len())].iter().filter(|b| **b == b'\n').count() + 1
}

/// The dotted name of the field whose value holds byte `at` of `text` (a parse error that points
/// at a value: a wrong type, a wrong length, an integer out of its type's range); `None` when
/// `at` is not inside a value (a syntax error, an unknown key).
fn field_at(text: &str, at: usize) -> Option<String> {
    let shape: toml::Table = toml::from_str(text).ok()?;
    let mut found = None;
    FieldFinder { shape: &shape, prefix: String::new(), at, found: &mut found }.deserialize(toml::Deserializer::new(text)).ok()?;
    found
}

/// Walks a document: tables (as `shape`, the same document untyped, says) are entered, every
/// other value is read with its span.
struct FieldFinder<'a> {
    shape: &'a toml::Table,
    prefix: String,
    at: usize,
    found: &'a mut Option<String>,
}

impl<'de> DeserializeSeed<'de> for FieldFinder<'_> {
    type Value = ();
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de> Visitor<'de> for FieldFinder<'_> {
    type Value = ();
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("a table")
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let FieldFinder { shape, prefix, at, found } = self;
        while let Some(key) = map.next_key::<String>()? {
            let path = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
            match shape.get(&key) {
                Some(toml::Value::Table(inner)) => map.next_value_seed(FieldFinder { shape: inner, prefix: path, at, found: &mut *found })?,
                _ => {
                    let v: toml::Spanned<IgnoredAny> = map.next_value()?;
                    if v.span().contains(&at) {
                        *found = Some(path);
                    }
                }
            }
        }
        Ok(())
    }
}

/// The first 7-bit address outside 0x08..=0x77, or the first repeated one, naming both indices.
fn check_addresses(addrs: &[u8]) -> Result<(), String> {
    for (i, a) in addrs.iter().enumerate() {
        if !(0x08..=0x77).contains(a) {
            return Err(format!("value {i}: 0x{a:02x} is not a 7-bit device address (0x08..=0x77)"));
        }
        if let Some(j) = addrs[..i].iter().position(|b| b == a) {
            return Err(format!("values {j} and {i} are both address 0x{a:02x}"));
        }
    }
    Ok(())
}

/// A configuration that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// Unreadable.
    #[error("{file}: {reason}")]
    Io {
        /// Path.
        file: String,
        /// OS error.
        reason: String,
    },
    /// TOML syntax, an unknown field, or a wrong type.
    #[error("{file}:{line}: {reason}")]
    Parse {
        /// Path.
        file: String,
        /// 1-based line.
        line: usize,
        /// Parser message.
        reason: String,
    },
    /// A value out of range.
    #[error("{file}: field `{field}`: {reason}")]
    Value {
        /// Path (or `<command line>`).
        file: String,
        /// Dotted field name.
        field: &'static str,
        /// Why.
        reason: String,
    },
}

impl Config {
    /// How many times its tight-loop time the engine is taken to need per window in the
    /// running daemon, for the automatic watchdog ([`Config::watchdog_for`]; measured p99 1.5-2.2x
    /// on an AVX2 EPYC, 3x on an AMX Xeon).
    pub const ENGINE_GAP_FACTOR: f64 = 3.0;

    /// The longest automatic watchdog that a slow engine may ask for, ms. The start-up
    /// measurement is taken on whatever else the machine is doing then (a build, a test
    /// suite): a busy start must not leave a stalled pipeline driving the hand for a second.
    /// A CPU that needs more than this between commands flaps the hand, and the live view
    /// says that it cannot keep up.
    pub const AUTO_WATCHDOG_MAX_MS: f64 = 250.0;
    /// Smallest `safety.flat_uv`, uV: about the paper's ADC step at the electrode.
    pub const MIN_FLAT_UV: f32 = 0.1;
    /// Largest `safety.flat_uv`, uV: below a resting arm's noise (a few to tens of uV RMS).
    pub const MAX_FLAT_UV: f32 = 50.0;
    /// The range of `safety.rail_mv`, mV at the electrode: above surface EMG's own peaks
    /// (a few mV), within what an EMG front end can swing.
    pub const RAIL_MV: (f32, f32) = (0.5, 100.0);

    /// The checks that need the stream's rate (the model's): a set `safety.watchdog_ms` of
    /// less than two hops trips between two healthy commands and flaps the hand.
    pub fn validate_for_rate(&self, sample_rate_hz: f64, file: &str) -> Result<(), ConfigError> {
        let two_hops_ms = 2.0 * self.window.hop as f64 * 1000.0 / sample_rate_hz;
        let w = self.safety.watchdog_ms;
        if w > 0.0 && w < two_hops_ms {
            return Err(ConfigError::Value {
                file: file.into(),
                field: "safety.watchdog_ms",
                reason: format!(
                    "must be 0 (automatic) or in [{two_hops_ms}, 1000] ms, found {w}: a command comes once a hop ({} samples at {sample_rate_hz} samples/s), and a watchdog shorter than two hops trips between healthy commands",
                    self.window.hop
                ),
            });
        }
        Ok(())
    }

    /// The watchdog timeout in force. On a configuration that [`Config::validate`] refused, an
    /// unusable `safety.watchdog_ms` falls back to the automatic timeout rather than panicking.
    /// `sample_rate_hz` is the stream's (and the model's): the automatic timeout is two hops
    /// plus 5 ms.
    pub fn watchdog(&self, sample_rate_hz: f64) -> std::time::Duration {
        self.watchdog_for(sample_rate_hz, std::time::Duration::ZERO)
    }

    /// The watchdog timeout in force on a CPU where the engine takes `engine` per window (its
    /// median in a tight loop, measured at start-up). Where the engine keeps up, the automatic
    /// timeout is two hops plus 5 ms. Where it does not, a command reaches the hand only every
    /// few hops (the stage classifies the newest window and drops the rest), and two hops
    /// would trip the watchdog between two healthy commands: the hand would flap between its
    /// safe state and the gesture. The automatic timeout then counts two of the commands'
    /// real gaps, taken as three times the tight-loop time (the running daemon's engine is
    /// slower: other threads evict the weights between windows; DESIGN.md), plus 5 ms, at
    /// most [`Config::AUTO_WATCHDOG_MAX_MS`] (or two hops + 5 ms where that is longer). A set
    /// `safety.watchdog_ms` always wins.
    pub fn watchdog_for(&self, sample_rate_hz: f64, engine: std::time::Duration) -> std::time::Duration {
        let hop_ms = self.window.hop as f64 * 1000.0 / sample_rate_hz;
        let cadence_ms = hop_ms.max(Self::ENGINE_GAP_FACTOR * engine.as_secs_f64() * 1000.0);
        // At cadence == hop this is two hops + 5 ms: the keeping-up case needs no branch.
        let auto = (2.0 * cadence_ms + 5.0).min(Self::AUTO_WATCHDOG_MAX_MS).max(2.0 * hop_ms + 5.0);
        let ms = if self.safety.watchdog_ms > 0.0 { self.safety.watchdog_ms } else { auto };
        std::time::Duration::try_from_secs_f64(ms / 1000.0).or_else(|_| std::time::Duration::try_from_secs_f64(auto / 1000.0)).unwrap_or(std::time::Duration::from_secs(1))
    }

    /// The time between two windows: a window's command is late when it reaches the hand after
    /// this much from its last sample's arrival (the next window is due).
    pub fn hop(&self, sample_rate_hz: f64) -> std::time::Duration {
        std::time::Duration::try_from_secs_f64(self.window.hop as f64 / sample_rate_hz).unwrap_or(std::time::Duration::from_secs(1))
    }

    /// Reads and validates a file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let file = path.display().to_string();
        let text = aggregator::text_file::read_settings(path).map_err(|reason| ConfigError::Io { file: file.clone(), reason })?;
        Self::parse(&text, &file)
    }

    /// Parses and validates TOML text; `file` names it in errors. An error in a value names its
    /// field: `d.toml:2: field `window.hop`: invalid type: ...`.
    pub fn parse(text: &str, file: &str) -> Result<Config, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(|e| {
            let span = e.span();
            let line = span.as_ref().map_or(1, |s| line_of(text, s.start));
            let reason = match span.and_then(|s| field_at(text, s.start)) {
                Some(field) => format!("field `{field}`: {}", e.message()),
                None => e.message().to_string(),
            };
            ConfigError::Parse { file: file.into(), line, reason }
        })?;
        cfg.validate(file)?;
        Ok(cfg)
    }

    /// Only what `daemon safe-state` needs, read from a configuration file's text: `[hal]`, the
    /// safe state and the instance, each at its default where the file leaves it out. Nothing
    /// else in the file is checked: after a daemon died, a field that an upgrade or an edit made
    /// invalid elsewhere must not keep the hand where it was left. A safe state that does not
    /// parse is taken as `relax` (the second value says so).
    pub fn for_safe_state(text: &str, file: &str) -> Result<(SafeStateCall, Option<String>), ConfigError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| ConfigError::Parse { file: file.into(), line: e.span().map_or(1, |s| line_of(text, s.start)), reason: e.message().to_string() })?;
        let bad = |field: &'static str, e: toml::de::Error| ConfigError::Value { file: file.into(), field, reason: e.message().to_string() };
        let hal = match table.get("hal") {
            Some(v) => HalConfig::deserialize(v.clone()).map_err(|e| bad("hal", e))?,
            None => HalConfig::default(),
        };
        let ipc = table.get("ipc").and_then(|v| v.get("instance")).cloned();
        let instance = match ipc {
            Some(v) => String::deserialize(v).map_err(|e| bad("ipc.instance", e))?,
            None => IpcConfig::default().instance,
        };
        let (safe_state, note) = match table.get("safety").and_then(|v| v.get("safe_state")) {
            None => (SafeStateKind::Relax, None),
            Some(v) => match SafeStateKind::deserialize(v.clone()) {
                Ok(k) => (k, None),
                Err(e) => (SafeStateKind::Relax, Some(format!("{file}: field `safety.safe_state`: {}; taken as \"relax\"", e.message()))),
            },
        };
        Ok((SafeStateCall { hal, safe_state, instance }, note))
    }

    /// The defaults as TOML (I2C addresses in hex, single-precision values as written).
    pub fn generate() -> String {
        let body = toml::to_string(&Config::default()).unwrap_or_default();
        let body: Vec<String> = body.lines().map(tidy_line).collect();
        format!("# emg-hand daemon configuration (the defaults). `daemon --config FILE` reads it.\n\n{}\n", body.join("\n"))
    }

    /// Every floating-point field, each with its name and whether it is single precision.
    fn floats(&self) -> Vec<(&'static str, Option<usize>, f64, bool)> {
        let (s, h) = (&self.source, &self.hal);
        let mut v = vec![
            ("source.hold_s", Some(0), s.hold_s[0], false),
            ("source.hold_s", Some(1), s.hold_s[1], false),
            ("source.rest_s", None, s.rest_s, false),
            ("source.i2c.front_end_gain", None, f64::from(s.i2c.front_end_gain), true),
            ("source.lsl.resolve_timeout_s", None, s.lsl.resolve_timeout_s, false),
            ("source.lsl.gap_ms", None, s.lsl.gap_ms, false),
            ("source.lsl.max_rate_error", None, s.lsl.max_rate_error, false),
            ("source.lsl.scale", None, f64::from(s.lsl.scale), true),
            ("voter.reject_below", None, f64::from(self.voter.reject_below), true),
            ("limiter.max_rate", None, f64::from(self.limiter.max_rate), true),
            ("limiter.max_accel", None, f64::from(self.limiter.max_accel), true),
            ("safety.watchdog_ms", None, self.safety.watchdog_ms, false),
            ("safety.flat_uv", None, f64::from(self.safety.flat_uv), true),
            ("safety.saturation_fraction", None, f64::from(self.safety.saturation_fraction), true),
            ("safety.rail_mv", None, f64::from(self.safety.rail_mv), true),
            ("hal.period_ms", None, h.period_ms, false),
            ("hal.dac.vref_volts", None, f64::from(h.dac.vref_volts), true),
            ("hal.dac.full_scale_volts", None, f64::from(h.dac.full_scale_volts), true),
            ("hal.flex.tolerance", None, f64::from(h.flex.tolerance), true),
        ];
        v.extend(h.flex.relaxed_mv.iter().enumerate().map(|(i, x)| ("hal.flex.relaxed_mv", Some(i), f64::from(*x), true)));
        v.extend(h.flex.contracted_mv.iter().enumerate().map(|(i, x)| ("hal.flex.contracted_mv", Some(i), f64::from(*x), true)));
        v
    }

    /// `[source.lsl]` and `[lsl]`, whether or not the source is LSL (the outlets work with any).
    fn check_lsl(&self) -> Result<(), (&'static str, String)> {
        let l = &self.source.lsl;
        for (field, v) in [("source.lsl.name", &l.name), ("source.lsl.type", &l.stream_type), ("source.lsl.source_id", &l.source_id)] {
            if let Some(v) = v {
                if v.is_empty() {
                    return Err((field, "must not be empty (leave it out to match any)".into()));
                }
                if let Some(ch) = v.chars().find(|c| c.is_control() || *c == '\'' || *c == '"') {
                    return Err((field, format!("{v:?}: {ch:?} cannot be part of an LSL query")));
                }
            }
        }
        if !(l.resolve_timeout_s > 0.0 && l.resolve_timeout_s <= 600.0) {
            return Err(("source.lsl.resolve_timeout_s", format!("must be in (0, 600] s, found {}", l.resolve_timeout_s)));
        }
        if !(l.gap_ms >= 1.0 && l.gap_ms <= 1000.0) {
            return Err(("source.lsl.gap_ms", format!("must be in [1, 1000] ms, found {}", l.gap_ms)));
        }
        if !(l.max_rate_error > 0.0 && l.max_rate_error <= 0.5) {
            return Err(("source.lsl.max_rate_error", format!("must be in (0, 0.5], found {}", l.max_rate_error)));
        }
        if l.scale == 0.0 {
            return Err(("source.lsl.scale", "must not be 0".into()));
        }
        if self.lsl.library.as_ref().is_some_and(|p| p.as_os_str().is_empty()) {
            return Err(("lsl.library", "must name a liblsl file (leave it out to search the usual places)".into()));
        }
        for (i, o) in self.lsl.outlets.iter().enumerate() {
            if let Some(j) = self.lsl.outlets[..i].iter().position(|p| p == o) {
                return Err(("lsl.outlets", format!("values {j} and {i} are both {:?}", format!("{o:?}").to_lowercase())));
            }
        }
        Ok(())
    }

    /// Checks every value.
    pub fn validate(&self, file: &str) -> Result<(), ConfigError> {
        let bad = |field, reason: String| Err(ConfigError::Value { file: file.into(), field, reason });
        // Infinity and NaN pass many range checks (and `1e39` in a single-precision field is
        // infinity): refuse them first, in every field, used or not. Below, every float is finite.
        for (field, index, x, single) in self.floats() {
            if !x.is_finite() {
                let at = index.map_or(String::new(), |i| format!("value {i}: "));
                let hint = if single && !x.is_nan() { " (single precision: |x| < 3.4e38)" } else { "" };
                return bad(field, format!("{at}must be a finite number, found {x}{hint}"));
            }
        }
        // Addresses are checked whether or not their board is in use.
        if let Err(reason) = check_addresses(&self.source.i2c.addresses) {
            return bad("source.i2c.addresses", reason);
        }
        if let Err(reason) = check_addresses(&self.hal.flex.addresses) {
            return bad("hal.flex.addresses", reason);
        }
        if let Err(reason) = check_addresses(&[self.hal.dac.address]) {
            return bad("hal.dac.address", reason.replacen("value 0: ", "", 1));
        }
        if let Some(i) = self.hal.flex.addresses.iter().position(|a| *a == self.hal.dac.address) {
            return bad("hal.flex.addresses", format!("value {i}: address 0x{:02x} is hal.dac.address too", self.hal.dac.address));
        }
        match self.source.kind {
            SourceKind::File => {
                if self.source.file.path.as_os_str().is_empty() {
                    return bad("source.file.path", "must name the session to play (an MCAP file)".into());
                }
            }
            SourceKind::Sim => {}
            SourceKind::Lsl => {
                let l = &self.source.lsl;
                if l.name.is_none() && l.stream_type.is_none() && l.source_id.is_none() {
                    return bad("source.lsl", "needs at least one of name, type and source_id to find the stream".into());
                }
            }
            SourceKind::I2c => {
                let s = &self.source.i2c;
                if s.front_end_gain <= 0.0 {
                    return bad("source.i2c.front_end_gain", format!("must be positive, found {}", s.front_end_gain));
                }
                // On a shared bus the hand's chips count too.
                if self.hal.kind == HandKind::I2c && self.hal.bus == s.bus {
                    let hand = std::iter::once(("hal.dac.address".to_string(), self.hal.dac.address))
                        .chain(self.hal.flex.addresses.iter().enumerate().map(|(j, a)| (format!("hal.flex.addresses value {j}"), *a)));
                    for (name, b) in hand {
                        if let Some(i) = s.addresses.iter().position(|a| *a == b) {
                            return bad("source.i2c.addresses", format!("value {i}: address 0x{b:02x} is {name} too, on the same bus {}", s.bus));
                        }
                    }
                }
            }
        }
        if let Err((field, reason)) = self.check_lsl() {
            return bad(field, reason);
        }
        let [lo, hi] = self.source.hold_s;
        if !(lo > 0.0 && hi >= lo && hi <= MAX_SIM_SECONDS) {
            return bad("source.hold_s", format!("needs 0 < min <= max <= {MAX_SIM_SECONDS} s, found [{lo}, {hi}]"));
        }
        if !(self.source.rest_s >= 0.0 && self.source.rest_s <= MAX_SIM_SECONDS) {
            return bad("source.rest_s", format!("must be in [0, {MAX_SIM_SECONDS}] s, found {}", self.source.rest_s));
        }
        if self.window.hop == 0 || self.window.hop > 2000 {
            return bad("window.hop", format!("must be in 1..=2000 samples, found {}", self.window.hop));
        }
        if let Threads::Count(n @ (0 | 65..)) = self.model.threads {
            return bad("model.threads", format!("must be in 1..=64 or \"auto\", found {n}"));
        }
        if aggregator::FifoSize::new(self.voter.fifo).is_err() {
            return bad("voter.fifo", format!("must be an odd number >= 1, found {}", self.voter.fifo));
        }
        if self.voter.fifo > MAX_FIFO {
            return bad("voter.fifo", format!("must be at most {MAX_FIFO}, found {}", self.voter.fifo));
        }
        if !(0.0..=1.0).contains(&self.voter.reject_below) {
            return bad("voter.reject_below", format!("must be in [0, 1], found {}", self.voter.reject_below));
        }
        if self.limiter.max_rate <= 0.0 {
            return bad("limiter.max_rate", format!("must be positive, found {}", self.limiter.max_rate));
        }
        if self.limiter.max_accel <= 0.0 {
            return bad("limiter.max_accel", format!("must be positive, found {}", self.limiter.max_accel));
        }
        if !(self.safety.watchdog_ms >= 0.0 && self.safety.watchdog_ms <= 1000.0) {
            return bad("safety.watchdog_ms", format!("must be in [0, 1000] (0 = automatic), found {}", self.safety.watchdog_ms));
        }
        // The signal checks: a value at which a check can never fire turns it off without a word,
        // so the ends of these ranges are refused (an electrode off the skin, or a saturated
        // amplifier, would then drive the hand).
        if !(self.safety.saturation_fraction > 0.0 && self.safety.saturation_fraction <= 0.5) {
            return bad(
                "safety.saturation_fraction",
                format!(
                    "must be in (0, 0.5], found {} (a window is saturated when more than this fraction of a channel is at the rail: half a window at the rail is saturation by any measure, and near 1 none ever is)",
                    self.safety.saturation_fraction
                ),
            );
        }
        let (lo, hi) = Self::RAIL_MV;
        if !(self.safety.rail_mv >= lo && self.safety.rail_mv <= hi) {
            return bad(
                "safety.rail_mv",
                format!(
                    "must be in [{lo}, {hi}] mV at the electrode, found {}: below, surface EMG itself reads as saturated; above, no front end reaches it and saturation is never seen",
                    self.safety.rail_mv
                ),
            );
        }
        // The paper's ADC step at the electrode is 0.09 uV (16 bits over 4.096 V, gain 660):
        // below that only a digitally constant channel is flat; above the resting noise floor
        // a relaxed arm reads as disconnected.
        if !(self.safety.flat_uv >= Self::MIN_FLAT_UV && self.safety.flat_uv <= Self::MAX_FLAT_UV) {
            return bad(
                "safety.flat_uv",
                format!(
                    "must be in [{}, {}] uV, found {}: a channel is flat when its standard deviation over a window is below this; below the ADC's step none ever is, above the resting noise floor every relaxed window is",
                    Self::MIN_FLAT_UV,
                    Self::MAX_FLAT_UV,
                    self.safety.flat_uv
                ),
            );
        }
        if !(self.hal.period_ms >= 1.0 && self.hal.period_ms <= 100.0) {
            return bad("hal.period_ms", format!("must be in [1, 100] ms, found {}", self.hal.period_ms));
        }
        // The limiter limits only below one full stroke per control period, and its acceleration
        // limit only below full speed from rest in one period; at or above, each passes anything.
        let per_s = 1000.0 / self.hal.period_ms;
        if f64::from(self.limiter.max_rate) >= per_s {
            return bad(
                "limiter.max_rate",
                format!(
                    "must be below {per_s} strokes/s (1000 / hal.period_ms), found {}: at that rate a finger moves a full stroke in one control period and the limiter limits nothing",
                    self.limiter.max_rate
                ),
            );
        }
        let max_accel = f64::from(self.limiter.max_rate) * per_s;
        if f64::from(self.limiter.max_accel) >= max_accel {
            return bad(
                "limiter.max_accel",
                format!(
                    "must be below {max_accel} strokes/s^2 (limiter.max_rate * 1000 / hal.period_ms), found {}: at that acceleration a finger reaches full speed from rest in one control period and the limit limits nothing",
                    self.limiter.max_accel
                ),
            );
        }
        if self.hal.kind == HandKind::I2c {
            if let Err(e) = self.hal.boards() {
                return bad(e.field, e.reason);
            }
        }
        if self.ipc.instance.is_empty() || !self.ipc.instance.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
            return bad("ipc.instance", format!("must be non-empty letters, digits, '_' or '-', found {:?}", self.ipc.instance));
        }
        if !(1..=96).contains(&self.realtime.priority) {
            return bad("realtime.priority", format!("must be in 1..=96 (the hand stage runs 3 above it), found {}", self.realtime.priority));
        }
        if let Some((i, c)) = self.realtime.cpus.iter().enumerate().find(|(_, c)| **c >= 1024) {
            return bad("realtime.cpus", format!("value {i}: CPU {c} is out of range (0..1024)"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_defaults_parse_back() {
        let text = Config::generate();
        assert_eq!(Config::parse(&text, "gen.toml").unwrap(), Config::default());
        assert!(text.contains("address = 0x10\n") && text.contains("addresses = [0x48, 0x49, 0x4a, 0x4b, 0x4c]"), "{text}");
        assert!(text.contains("saturation_fraction = 0.02\n"), "{text}");
    }

    #[test]
    fn errors_name_file_line_and_field() {
        let e = Config::parse("[window]\nhop = 20\nlength = 5\n", "d.toml").unwrap_err().to_string();
        assert!(e.starts_with("d.toml:3: unknown field `length`"), "{e}");
        let e = Config::parse("[voter]\nfifo = 4\n", "d.toml").unwrap_err().to_string();
        assert_eq!(e, "d.toml: field `voter.fifo`: must be an odd number >= 1, found 4");
        let e = Config::parse("[safety]\nsafe_state = \"drop\"\n", "d.toml").unwrap_err().to_string();
        assert!(e.contains("field `safety.safe_state`"), "{e}");
        let e = Config::parse("[window]\nhop = \"fast\"\n", "d.toml").unwrap_err().to_string();
        assert_eq!(e, "d.toml:2: field `window.hop`: invalid type: string \"fast\", expected usize");
    }

    #[test]
    fn i2c_hand_settings_are_checked() {
        let ok = Config::parse("[hal]\nkind = \"i2c\"\nbus = \"/dev/i2c-3\"\n[hal.dac]\naddress = 0x12\nchannels = [\"H\", \"G\", \"F\", \"E\", \"D\"]\n", "h.toml").unwrap();
        assert_eq!((ok.hal.bus.to_string(), ok.hal.dac.address, ok.hal.dac.channels[0]), ("/dev/i2c-3".to_string(), 0x12, DacChannel::H));
        let err = |t: &str| Config::parse(&format!("[hal]\nkind = \"i2c\"\n{t}"), "h.toml").unwrap_err().to_string();
        assert_eq!(
            err("[hal.dac]\nchannels = [\"A\", \"B\", \"C\", \"D\", \"Q\"]\n"),
            "h.toml:4: field `hal.dac.channels`: value 4: unknown variant `Q`, expected one of `A`, `B`, `C`, `D`, `E`, `F`, `G`, `H`"
        );
        assert!(err("[hal.dac]\nchannels = [\"A\", \"B\", \"C\", \"D\", \"A\"]\n").contains("field `hal.dac.channels`"));
        assert_eq!(err("[hal.flex]\naddresses = [0x48, 0x49, 0x4A, 0x4B, 0x10]\n"), "h.toml: field `hal.flex.addresses`: value 4: address 0x10 is hal.dac.address too");
        assert_eq!(err("[hal.dac]\naddress = 0x7f\n"), "h.toml: field `hal.dac.address`: 0x7f is not a 7-bit device address (0x08..=0x77)");
        assert!(err("[hal.dac]\nfull_scale_volts = 5.0\n").contains("field `hal.dac`: DAC range: full scale 5 V"));
        assert!(err("[hal.flex]\nrelaxed_mv = [200.0, 200.0, 1800.0, 200.0, 200.0]\n").contains("field `hal.flex`: board configuration: finger 2 flex calibration"));
        assert!(err("[hal.dac]\naddress = 300\n").starts_with("h.toml:4:"), "u8 range is a parse error with its line");
        let e = Config::parse("[source]\nkind = \"i2c\"\n[source.i2c]\naddresses = [0x40, 0x41, 0x42, 0x43, 0x44, 0x45, 0x46, 0x41]\n", "s.toml").unwrap_err().to_string();
        assert_eq!(e, "s.toml: field `source.i2c.addresses`: values 1 and 7 are both address 0x41");
        let e = Config::parse("[source]\nkind = \"i2c\"\n[source.i2c]\naddresses = [0x40, 0x41, 0x42, 0x43, 0x44, 0x45, 0x46, 0x10]\n[hal]\nkind = \"i2c\"\n", "s.toml").unwrap_err().to_string();
        assert_eq!(e, "s.toml: field `source.i2c.addresses`: value 7: address 0x10 is hal.dac.address too, on the same bus /dev/i2c-1", "the DAC on the same bus");
        let e = Config::parse("[hal]\nkind = \"can\"\n", "h.toml").unwrap_err().to_string();
        assert_eq!(e, "h.toml:2: field `hal.kind`: unknown variant `can`, expected `sim` or `i2c`");
    }

    fn err(text: &str) -> String {
        Config::parse(text, "c.toml").unwrap_err().to_string()
    }

    #[test]
    fn arrays_of_the_wrong_length_are_refused() {
        // serde's [T; N] took the first N values and dropped the rest.
        assert_eq!(err("[source]\nhold_s = [3.0, 6.0, 7.0, \"junk\", {a = 1}]\n"), "c.toml:2: field `source.hold_s`: expected 2 values, found 5");
        assert_eq!(err("[source]\nhold_s = [3.0]\n"), "c.toml:2: field `source.hold_s`: expected 2 values, found 1");
        assert_eq!(err("[source]\nhold_s = []\n"), "c.toml:2: field `source.hold_s`: expected 2 values, found 0");
        let ten = "[source.i2c]\naddresses = [0x40, 0x41, 0x42, 0x43, 0x44, 0x45, 0x46, 0x47, 0x40, 0x41]\n";
        assert_eq!(err(ten), "c.toml:2: field `source.i2c.addresses`: expected 8 values, found 10");
        assert_eq!(err(&format!("[source]\nkind = \"i2c\"\n{ten}")), "c.toml:4: field `source.i2c.addresses`: expected 8 values, found 10");
        assert_eq!(err("[hal.dac]\nchannels = [\"A\", \"B\", \"C\", \"D\", \"E\", \"F\"]\n"), "c.toml:2: field `hal.dac.channels`: expected 5 values, found 6");
        assert_eq!(err("[hal.flex]\naddresses = [0x48, 0x49, 0x4A, 0x4B]\n"), "c.toml:2: field `hal.flex.addresses`: expected 5 values, found 4");
        assert_eq!(err("[hal.flex]\nrelaxed_mv = [200.0, 200.0, 200.0, 200.0, 200.0, 200.0]\n"), "c.toml:2: field `hal.flex.relaxed_mv`: expected 5 values, found 6");
        assert_eq!(err("[hal.flex]\ncontracted_mv = [1800.0]\n"), "c.toml:2: field `hal.flex.contracted_mv`: expected 5 values, found 1");
        // A multi-line array: the line where it starts.
        assert_eq!(err("[source]\nhold_s = [\n  3.0,\n  6.0,\n  7.0,\n]\n"), "c.toml:2: field `source.hold_s`: expected 2 values, found 3");
        // The right length with a bad value names the value.
        assert_eq!(err("[source]\nhold_s = [3.0, \"x\"]\n"), "c.toml:2: field `source.hold_s`: value 1: invalid type: string \"x\", expected f64");
        assert_eq!(err("[hal.flex]\naddresses = [0x48, 0x49, 0x4A, 0x4B, 300]\n"), "c.toml:2: field `hal.flex.addresses`: value 4: invalid value: integer `300`, expected u8");
        assert_eq!(err("[source]\nhold_s = 3.0\n"), "c.toml:2: field `source.hold_s`: invalid type: floating point `3.0`, expected a sequence");
        // The right length still loads, integers as floats too.
        let ok = Config::parse("[source]\nhold_s = [1, 2.5]\n[hal.flex]\nrelaxed_mv = [100.0, 110.0, 120.0, 130.0, 140.0]\n", "c.toml").unwrap();
        assert_eq!((ok.source.hold_s, ok.hal.flex.relaxed_mv[4]), ([1.0, 2.5], 140.0));
    }

    #[test]
    fn non_finite_numbers_are_refused() {
        assert_eq!(err("[safety]\nrail_mv = 1e39\n"), "c.toml: field `safety.rail_mv`: must be a finite number, found inf (single precision: |x| < 3.4e38)");
        assert_eq!(err("[safety]\nrail_mv = -1e39\n"), "c.toml: field `safety.rail_mv`: must be a finite number, found -inf (single precision: |x| < 3.4e38)");
        assert_eq!(err("[source]\nhold_s = [3.0, inf]\n"), "c.toml: field `source.hold_s`: value 1: must be a finite number, found inf");
        assert_eq!(err("[hal.flex]\ncontracted_mv = [1800.0, 1800.0, nan, 1800.0, 1800.0]\n"), "c.toml: field `hal.flex.contracted_mv`: value 2: must be a finite number, found NaN");
        // Every floating-point field, whether its board is in use or not.
        // (table, key, single precision): 1e39 overflows an f32 (an f64 that overflows, 1e309,
        // is a TOML syntax error already).
        let fields = [
            ("source", "rest_s", false),
            ("source.i2c", "front_end_gain", true),
            ("voter", "reject_below", true),
            ("limiter", "max_rate", true),
            ("limiter", "max_accel", true),
            ("safety", "watchdog_ms", false),
            ("safety", "flat_uv", true),
            ("safety", "saturation_fraction", true),
            ("safety", "rail_mv", true),
            ("hal", "period_ms", false),
            ("hal.dac", "vref_volts", true),
            ("hal.dac", "full_scale_volts", true),
            ("hal.flex", "tolerance", true),
        ];
        for (table, key, single) in fields {
            if !single {
                assert_eq!(err(&format!("[{table}]\n{key} = 1e309\n")), "c.toml:2: invalid floating-point number");
            }
            for v in ["inf", "-inf", "nan", "+nan", "-nan", if single { "1e39" } else { "-inf" }] {
                let e = err(&format!("[{table}]\n{key} = {v}\n"));
                assert!(e.starts_with(&format!("c.toml: field `{table}.{key}`: must be a finite number, found ")), "{table}.{key} = {v}: {e}");
            }
        }
        for key in ["relaxed_mv", "contracted_mv"] {
            let e = err(&format!("[hal.flex]\n{key} = [200.0, 200.0, 200.0, 200.0, 1e39]\n"));
            assert!(e.starts_with(&format!("c.toml: field `hal.flex.{key}`: value 4: must be a finite number, found inf")), "{e}");
        }
        assert!(err("[source]\nhold_s = [nan, 6.0]\n").starts_with("c.toml: field `source.hold_s`: value 0: must be a finite"));
        // The largest single-precision value is still a number (refused as a rail, not as NaN).
        assert!(err("[safety]\nrail_mv = 3.4e38\n").starts_with("c.toml: field `safety.rail_mv`: must be in [0.5, 100] mV"));
    }

    #[test]
    fn duplicate_addresses_name_both_indices() {
        for kind in ["sim", "i2c"] {
            let e = err(&format!("[source]\nkind = \"{kind}\"\n[source.i2c]\naddresses = [0x40, 0x41, 0x42, 0x43, 0x44, 0x42, 0x46, 0x47]\n"));
            assert_eq!(e, "c.toml: field `source.i2c.addresses`: values 2 and 5 are both address 0x42");
            let e = err(&format!("[hal]\nkind = \"{kind}\"\n[hal.flex]\naddresses = [0x48, 0x49, 0x4A, 0x49, 0x4C]\n"));
            assert_eq!(e, "c.toml: field `hal.flex.addresses`: values 1 and 3 are both address 0x49");
        }
        assert_eq!(
            err("[source.i2c]\naddresses = [0x40, 0x41, 0x42, 0x43, 0x44, 0x45, 0x46, 0x78]\n"),
            "c.toml: field `source.i2c.addresses`: value 7: 0x78 is not a 7-bit device address (0x08..=0x77)"
        );
        // The EMG board and the hand on one bus.
        let e = err("[source]\nkind = \"i2c\"\n[source.i2c]\naddresses = [0x48, 0x41, 0x42, 0x43, 0x44, 0x45, 0x46, 0x47]\n[hal]\nkind = \"i2c\"\n");
        assert_eq!(e, "c.toml: field `source.i2c.addresses`: value 0: address 0x48 is hal.flex.addresses value 0 too, on the same bus /dev/i2c-1");
        // On separate buses the same addresses are fine.
        let ok = "[source]\nkind = \"i2c\"\n[source.i2c]\nbus = \"/dev/i2c-2\"\naddresses = [0x48, 0x41, 0x42, 0x43, 0x44, 0x45, 0x46, 0x47]\n[hal]\nkind = \"i2c\"\n";
        assert!(Config::parse(ok, "c.toml").is_ok());
    }

    #[test]
    fn engine_threads_are_a_count_or_auto() {
        let threads = |t: &str| Config::parse(&format!("[model]\nthreads = {t}\n"), "c.toml").map(|c| c.model.threads);
        assert_eq!(Config::default().model.threads, Threads::Auto);
        assert_eq!(threads("\"auto\"").unwrap(), Threads::Auto);
        assert_eq!(threads("2").unwrap(), Threads::Count(2));
        assert_eq!(err("[model]\nthreads = \"two\"\n"), "c.toml:2: field `model.threads`: invalid value: string \"two\", expected a thread count or \"auto\"");
        assert_eq!(err("[model]\nthreads = -1\n"), "c.toml:2: field `model.threads`: invalid value: integer `-1`, expected a thread count or \"auto\"");
        assert_eq!(err("[model]\nthreads = 0\n"), "c.toml: field `model.threads`: must be in 1..=64 or \"auto\", found 0");
        // Written back as read (the recording's metadata holds the configuration).
        for t in [Threads::Auto, Threads::Count(3)] {
            let mut c = Config::default();
            c.model.threads = t;
            assert_eq!(Config::parse(&toml::to_string(&c).unwrap(), "c.toml").unwrap().model.threads, t);
        }
        // One thread on AMX, two elsewhere, never more than the CPUs; a count is kept.
        assert_eq!(Threads::Auto.resolve(emg_cnn::Kernel::AmxBf16, 2), 1);
        assert_eq!(Threads::Auto.resolve(emg_cnn::Kernel::Avx512F32, 2), 2);
        assert_eq!(Threads::Auto.resolve(emg_cnn::Kernel::Avx512F32, 16), 2);
        assert_eq!(Threads::Auto.resolve(emg_cnn::Kernel::Faer, 1), 1);
        assert_eq!(Threads::Count(3).resolve(emg_cnn::Kernel::AmxBf16, 2), 3);
        assert_eq!("auto".parse::<Threads>(), Ok(Threads::Auto));
        assert!("2x".parse::<Threads>().unwrap_err().contains("\"2x\""));
    }

    #[test]
    fn sizes_and_durations_are_bounded() {
        // This one was accepted and made the decision stage panic ("capacity overflow").
        assert_eq!(err("[voter]\nfifo = 9223372036854775807\n"), "c.toml: field `voter.fifo`: must be at most 1001, found 9223372036854775807");
        assert_eq!(err("[voter]\nfifo = 1003\n"), "c.toml: field `voter.fifo`: must be at most 1001, found 1003");
        assert_eq!(Config::parse("[voter]\nfifo = 1001\n", "c.toml").unwrap().voter.fifo, MAX_FIFO);
        assert!(aggregator::Voter::new(aggregator::FifoSize::new(MAX_FIFO).unwrap(), 15).is_ok());
        assert_eq!(err("[voter]\nfifo = -1\n"), "c.toml:2: field `voter.fifo`: invalid value: integer `-1`, expected usize");
        assert_eq!(err("[window]\nhop = 2001\n"), "c.toml: field `window.hop`: must be in 1..=2000 samples, found 2001");
        assert_eq!(err("[model]\nthreads = 65\n"), "c.toml: field `model.threads`: must be in 1..=64 or \"auto\", found 65");
        for p in ["0.5", "0", "-5.0", "100.5", "1e300"] {
            assert!(err(&format!("[hal]\nperiod_ms = {p}\n")).starts_with("c.toml: field `hal.period_ms`: must be in [1, 100] ms"), "{p}");
        }
        for w in ["-1.0", "1000.5", "1e300"] {
            assert!(err(&format!("[safety]\nwatchdog_ms = {w}\n")).starts_with("c.toml: field `safety.watchdog_ms`: must be in [0, 1000]"), "{w}");
        }
        assert_eq!(err("[source]\nhold_s = [1.0, 1e9]\n"), "c.toml: field `source.hold_s`: needs 0 < min <= max <= 3600 s, found [1, 1000000000]");
        assert_eq!(err("[source]\nrest_s = 1e9\n"), "c.toml: field `source.rest_s`: must be in [0, 3600] s, found 1000000000");
        assert_eq!(err("[realtime]\ncpus = [0, 1024]\n"), "c.toml: field `realtime.cpus`: value 1: CPU 1024 is out of range (0..1024)");
        // Values at which a safety check can never fire are refused, not taken as "off".
        for v in ["-1.0", "0.0", "0.01", "50.5", "4999.9", "5000.0"] {
            assert!(err(&format!("[safety]\nflat_uv = {v}\n")).starts_with("c.toml: field `safety.flat_uv`: must be in [0.1, 50] uV"), "{v}");
        }
        // A rail no front end reaches (saturation never fires) or below EMG itself (always).
        for v in ["3e38", "100.5", "0.0002", "0.4", "0.0", "-1.0"] {
            assert!(err(&format!("[safety]\nrail_mv = {v}\n")).starts_with("c.toml: field `safety.rail_mv`: must be in [0.5, 100] mV"), "{v}");
        }
        Config::parse("[safety]\nrail_mv = 0.5\nflat_uv = 50.0\n", "c.toml").unwrap();
        for (v, shown) in [("1.0", "1"), ("0.9999", "0.9999")] {
            assert!(err(&format!("[safety]\nsaturation_fraction = {v}\n")).starts_with(&format!("c.toml: field `safety.saturation_fraction`: must be in (0, 0.5], found {shown} ")), "{v}");
        }
        assert!(err("[limiter]\nmax_rate = 1e9\n").starts_with("c.toml: field `limiter.max_rate`: must be below 200 strokes/s (1000 / hal.period_ms), found 1000000000"));
        assert!(err("[limiter]\nmax_rate = 20.0\n[hal]\nperiod_ms = 100.0\n").starts_with("c.toml: field `limiter.max_rate`: must be below 10 strokes/s"));
        assert!(err("[limiter]\nmax_accel = 1e6\n").starts_with("c.toml: field `limiter.max_accel`: must be below 800 strokes/s^2"));
        // The ends too: one full stroke, or full speed from rest, in exactly one period. (The
        // default acceleration is that end at a 100 ms period.)
        assert!(err("[limiter]\nmax_rate = 200.0\n").starts_with("c.toml: field `limiter.max_rate`: must be below 200"));
        assert!(err("[hal]\nperiod_ms = 100.0\n").starts_with("c.toml: field `limiter.max_accel`: must be below 40 strokes/s^2"));
        Config::parse("[limiter]\nmax_rate = 199.0\nmax_accel = 39000.0\n", "c.toml").unwrap();
        // Every accepted duration converts.
        let c = Config::parse("[safety]\nwatchdog_ms = 1000.0\n[hal]\nperiod_ms = 100.0\n[limiter]\nmax_accel = 20.0\n", "c.toml").unwrap();
        assert_eq!((c.watchdog(2000.0), std::time::Duration::from_secs_f64(c.hal.period_ms / 1000.0)), (std::time::Duration::from_secs(1), std::time::Duration::from_millis(100)));
        let c = Config::parse("[window]\nhop = 2000\n", "c.toml").unwrap();
        assert_eq!(c.watchdog(2000.0), std::time::Duration::from_millis(2005));
        assert_eq!(c.watchdog(200.0), std::time::Duration::from_millis(20_005), "an armband at 200 Hz: a hop of 2000 samples is 10 s");
    }

    #[test]
    fn the_automatic_watchdog_follows_an_engine_that_cannot_keep_up_and_a_set_one_wins() {
        let ms = std::time::Duration::from_millis;
        let near = |d: std::time::Duration, want_ms: f64| (d.as_secs_f64() * 1e3 - want_ms).abs() < 1e-6;
        let c = Config::default(); // a 10 ms hop at 2000 samples/s
        assert!(near(c.watchdog_for(2000.0, ms(2)), 25.0), "an engine that keeps up: two hops + 5 ms");
        assert_eq!(c.watchdog_for(2000.0, std::time::Duration::ZERO), c.watchdog(2000.0));
        // 12 ms a window in a tight loop: commands about every 36 ms in the daemon; two of those + 5.
        let w = c.watchdog_for(2000.0, ms(12));
        assert!(near(w, 77.0), "{w:?}");
        assert!(near(c.watchdog_for(2000.0, ms(400)), 250.0), "a busy start-up does not stretch it past 250 ms");
        let slow = Config::parse("[window]\nhop = 2000\n", "c.toml").unwrap();
        assert!(near(slow.watchdog_for(2000.0, ms(900)), 2005.0), "never below two hops + 5 ms");
        let set = Config::parse("[safety]\nwatchdog_ms = 30.0\n", "c.toml").unwrap();
        assert!(near(set.watchdog_for(2000.0, ms(12)), 30.0), "a configured watchdog is kept");
    }

    /// A set watchdog below two hops trips between healthy commands (0.001 ms held the hand in
    /// its watchdog state 97 % of the time; 99 ms at a 100 ms hop flapped): refused at start,
    /// naming the field and the range that works at this rate.
    #[test]
    fn a_watchdog_shorter_than_two_hops_is_refused_for_the_stream_s_rate() {
        let at = |toml: &str| Config::parse(toml, "c.toml").unwrap().validate_for_rate(2000.0, "c.toml").map_err(|e| e.to_string());
        let e = at("[safety]\nwatchdog_ms = 0.001\n").unwrap_err();
        assert!(e.starts_with("c.toml: field `safety.watchdog_ms`: must be 0 (automatic) or in [20, 1000] ms, found 0.001"), "{e}");
        let e = at("[window]\nhop = 200\n[safety]\nwatchdog_ms = 99.0\n").unwrap_err();
        assert!(e.contains("in [200, 1000] ms, found 99"), "{e}");
        assert!(at("[window]\nhop = 200\n[safety]\nwatchdog_ms = 200.0\n").is_ok());
        assert!(at("").is_ok(), "the automatic watchdog");
    }

    #[test]
    fn watchdog_of_an_unchecked_config_does_not_panic() {
        for w in [f64::INFINITY, f64::NAN, -1.0, 1e300, f64::MAX] {
            let mut c = Config::default();
            c.safety.watchdog_ms = w;
            assert!(c.validate("x").is_err(), "{w}");
            assert!(c.watchdog(2000.0) <= std::time::Duration::from_secs(1 << 62), "{w}");
        }
    }

    #[test]
    fn lsl_settings_are_checked() {
        let ok =
            Config::parse("[source]\nkind = \"lsl\"\n[source.lsl]\nname = \"EMG amp\"\ntype = \"EMG\"\n[lsl]\nlibrary = \"/opt/liblsl.so\"\noutlets = [\"vote\", \"command\"]\n", "l.toml").unwrap();
        assert_eq!((ok.source.kind, ok.source.lsl.name.as_deref(), ok.source.lsl.stream_type.as_deref()), (SourceKind::Lsl, Some("EMG amp"), Some("EMG")));
        assert_eq!(ok.lsl.outlets, vec![LslOutlet::Vote, LslOutlet::Command]);
        assert_eq!(Config::parse(&Config::generate(), "g.toml").unwrap().lsl, LslConfig::default(), "the defaults round-trip");
        assert_eq!(err("[source]\nkind = \"lsl\"\n"), "c.toml: field `source.lsl`: needs at least one of name, type and source_id to find the stream");
        assert_eq!(err("[source.lsl]\nname = \"\"\n"), "c.toml: field `source.lsl.name`: must not be empty (leave it out to match any)");
        assert_eq!(err("[source.lsl]\ntype = \"E'G\"\n"), "c.toml: field `source.lsl.type`: \"E'G\": '\\'' cannot be part of an LSL query");
        assert_eq!(err("[source.lsl]\ngap_ms = 0.1\n"), "c.toml: field `source.lsl.gap_ms`: must be in [1, 1000] ms, found 0.1");
        assert_eq!(err("[source.lsl]\nresolve_timeout_s = 0\n"), "c.toml: field `source.lsl.resolve_timeout_s`: must be in (0, 600] s, found 0");
        assert_eq!(err("[source.lsl]\nmax_rate_error = 0.9\n"), "c.toml: field `source.lsl.max_rate_error`: must be in (0, 0.5], found 0.9");
        assert_eq!(err("[source.lsl]\nscale = 0.0\n"), "c.toml: field `source.lsl.scale`: must not be 0");
        assert_eq!(err("[source.lsl]\nscale = inf\n"), "c.toml: field `source.lsl.scale`: must be a finite number, found inf (single precision: |x| < 3.4e38)");
        assert_eq!(err("[source.lsl]\nstream = \"x\"\n"), "c.toml:2: unknown field `stream`, expected one of `name`, `type`, `source_id`, `resolve_timeout_s`, `gap_ms`, `max_rate_error`, `scale`");
        assert_eq!(err("[lsl]\noutlets = [\"vote\", \"votes\"]\n"), "c.toml:2: field `lsl.outlets`: unknown variant `votes`, expected one of `prediction`, `vote`, `command`");
        assert_eq!(err("[lsl]\noutlets = [\"vote\", \"command\", \"vote\"]\n"), "c.toml: field `lsl.outlets`: values 0 and 2 are both \"vote\"");
        assert_eq!(err("[lsl]\nlibrary = \"\"\n"), "c.toml: field `lsl.library`: must name a liblsl file (leave it out to search the usual places)");
    }

    #[test]
    fn type_errors_name_the_field() {
        assert_eq!(err("[model]\nthreads = 2.5\n"), "c.toml:2: field `model.threads`: invalid type: floating point `2.5`, expected a thread count or \"auto\"");
        assert_eq!(err("[hal]\ndac = { address = 300 }\n"), "c.toml:2: field `hal.dac.address`: invalid value: integer `300`, expected u8");
        assert_eq!(err("hal.flex.tolerance = \"x\"\n"), "c.toml:1: field `hal.flex.tolerance`: invalid type: string \"x\", expected f32");
        assert_eq!(err("window = 5\n"), "c.toml:1: field `window`: invalid type: integer `5`, expected struct WindowConfig");
        assert_eq!(err("[realtime]\nsched_fifo = true\ncpus = [1, \"a\"]\n"), "c.toml:3: field `realtime.cpus`: invalid type: string \"a\", expected usize");
        assert_eq!(err("[ipc]\ncontrol = \"yes\"\n"), "c.toml:2: field `ipc.control`: invalid type: string \"yes\", expected a boolean");
        // Of two bad values, the first in the file, named right.
        assert_eq!(err("[window]\nhop = \"a\"\n[model]\nthreads = \"b\"\n"), "c.toml:2: field `window.hop`: invalid type: string \"a\", expected usize");
        // Syntax errors and unknown keys keep the parser's words.
        assert!(err("[window\n").starts_with("c.toml:1: "), "{}", err("[window\n"));
        assert!(err("[voter]\nsize = 5\n").starts_with("c.toml:2: unknown field `size`"), "{}", err("[voter]\nsize = 5\n"));
    }
}
