//! The daemon's TOML configuration. Defaults are [`Config::default`]; `daemon config generate`
//! prints them. Unknown fields and bad values are refused naming the file, line and field.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Everything the daemon needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
}

/// Real-time scheduling. Each option that the system does not permit is reported as a warning
/// and the daemon runs on without it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// Run the inference, decision and hand stages under SCHED_FIFO.
    pub sched_fifo: bool,
    /// SCHED_FIFO priority (1..=99).
    pub priority: i32,
    /// Lock all memory (mlockall) so the hot path never page-faults.
    pub mlockall: bool,
    /// Pin the inference stage to these CPUs (empty: no pinning).
    pub cpus: Vec<usize>,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        RealtimeConfig { sched_fifo: false, priority: 50, mlockall: false, cpus: Vec::new() }
    }
}

/// Sample source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SourceConfig {
    /// `sim` (the simulated subject) or `i2c` (the paper's EMG board, `[source.i2c]`). Recorded
    /// sessions go through `daemon replay`.
    pub kind: String,
    /// Simulated subject.
    pub subject_seed: u64,
    /// Simulated session.
    pub session_seed: u64,
    /// Each simulated gesture is held for a uniform time in this range, seconds.
    pub hold_s: [f64; 2],
    /// Rest between simulated gestures, seconds.
    pub rest_s: f64,
    /// Pace the source in real time (false: as fast as the pipeline goes).
    pub realtime: bool,
    /// The EMG board, for `kind = "i2c"`.
    pub i2c: I2cSourceConfig,
}

/// The paper's EMG board: one ADS112C04 per electrode (AIN0-AIN1, gain 1, 2000 SPS turbo).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct I2cSourceConfig {
    /// Linux bus device, or `sim` for converter models fed by the simulated subject.
    pub bus: String,
    /// 7-bit address of each electrode's converter, in channel order.
    pub addresses: [u8; 8],
    /// Gain of the instrumentation amplifier in front of the converters (660 in the paper).
    pub front_end_gain: f32,
}

impl Default for I2cSourceConfig {
    fn default() -> Self {
        I2cSourceConfig { bus: "/dev/i2c-1".into(), addresses: [0x40, 0x41, 0x42, 0x43, 0x44, 0x45, 0x46, 0x47], front_end_gain: 660.0 }
    }
}

impl Default for SourceConfig {
    fn default() -> Self {
        SourceConfig { kind: "sim".into(), subject_seed: 1, session_seed: 7, hold_s: [3.0, 6.0], rest_s: 0.0, realtime: true, i2c: I2cSourceConfig::default() }
    }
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
    /// Engine threads (1 = no pool).
    pub threads: usize,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig { path: default_model_path(), threads: 2 }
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
    /// Class pushed on rejection.
    pub rest_class: usize,
}

impl Default for VoterConfig {
    fn default() -> Self {
        VoterConfig { fifo: 5, reject_below: 0.0, rest_class: 0 }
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
    /// `relax` (all fingers to 0) or `hold`.
    pub safe_state: String,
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
        SafetyConfig { safe_state: "relax".into(), watchdog_ms: 0.0, flat_uv: 1.0, saturation_fraction: 0.02, rail_mv: 5.0 }
    }
}

/// The hand.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HalConfig {
    /// `sim` (the simulated hand) or `i2c` (the paper's boards, see `crate::hal`).
    pub kind: String,
    /// For `i2c`: the Linux bus device, e.g. `/dev/i2c-1`, or `sim` for the simulated bus.
    pub bus: String,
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
        HalConfig { kind: "sim".into(), bus: "/dev/i2c-1".into(), dac: DacConfig::default(), flex: FlexConfig::default(), period_ms: 5.0 }
    }
}

/// The actuator DAC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DacConfig {
    /// 7-bit I2C address (0x10: CA2..CA0 to GND).
    pub address: u8,
    /// DAC channel (A..H) of each finger: thumb, index, middle, ring, little.
    pub channels: [String; 5],
    /// DAC reference, volts.
    pub vref_volts: f32,
    /// Actuator input for a full stroke, volts (<= the reference).
    pub full_scale_volts: f32,
}

impl Default for DacConfig {
    fn default() -> Self {
        DacConfig { address: 0x10, channels: ["A", "B", "C", "D", "E"].map(String::from), vref_volts: 4.0, full_scale_volts: 4.0 }
    }
}

/// The flex sensors. The default calibration is a placeholder: measure each finger relaxed and
/// fully flexed on your hand.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FlexConfig {
    /// 7-bit address of each finger's ADC (thumb..little).
    pub addresses: [u8; 5],
    /// Reading with the finger relaxed, mV.
    pub relaxed_mv: [f32; 5],
    /// Reading with the finger fully flexed, mV.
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

impl Default for Config {
    fn default() -> Self {
        Config {
            source: SourceConfig::default(),
            window: WindowConfig::default(),
            model: ModelConfig::default(),
            voter: VoterConfig::default(),
            table: TableConfig::default(),
            limiter: LimiterConfig::default(),
            safety: SafetyConfig::default(),
            hal: HalConfig::default(),
            ipc: IpcConfig::default(),
            realtime: RealtimeConfig::default(),
        }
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
    /// The watchdog timeout in force.
    pub fn watchdog(&self) -> std::time::Duration {
        // The simulator and the shipped model run at 2 kHz: a hop of h samples is h / 2 ms.
        let hop_ms = self.window.hop as f64 / 2.0;
        let ms = if self.safety.watchdog_ms > 0.0 { self.safety.watchdog_ms } else { 2.0 * hop_ms + 5.0 };
        std::time::Duration::from_secs_f64(ms / 1000.0)
    }

    /// Reads and validates a file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io { file: file.clone(), reason: e.to_string() })?;
        Self::parse(&text, &file)
    }

    /// Parses and validates TOML text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Config, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            file: file.into(),
            line: e.span().map_or(1, |s| text[..s.start.min(text.len())].matches('\n').count() + 1),
            reason: e.message().to_string(),
        })?;
        cfg.validate(file)?;
        Ok(cfg)
    }

    /// The defaults as TOML (I2C addresses in hex, single-precision values as written).
    pub fn generate() -> String {
        let body = toml::to_string(&Config::default()).unwrap_or_default();
        let body: Vec<String> = body.lines().map(tidy_line).collect();
        format!("# emg-hand daemon configuration (the defaults). `daemon --config FILE` reads it.\n\n{}\n", body.join("\n"))
    }

    /// Checks every value.
    pub fn validate(&self, file: &str) -> Result<(), ConfigError> {
        let bad = |field, reason: String| Err(ConfigError::Value { file: file.into(), field, reason });
        match self.source.kind.as_str() {
            "sim" => {}
            "i2c" => {
                let s = &self.source.i2c;
                if s.bus.is_empty() {
                    return bad("source.i2c.bus", "must name the I2C device (e.g. \"/dev/i2c-1\") or \"sim\"".into());
                }
                if !(s.front_end_gain.is_finite() && s.front_end_gain > 0.0) {
                    return bad("source.i2c.front_end_gain", format!("must be positive, found {}", s.front_end_gain));
                }
                // On a shared bus the hand's chips count too.
                let shared = self.hal.kind == "i2c" && self.hal.bus == s.bus;
                let hand: Vec<u8> = if shared { std::iter::once(self.hal.dac.address).chain(self.hal.flex.addresses).collect() } else { Vec::new() };
                for (i, a) in s.addresses.iter().enumerate() {
                    if !(0x08..=0x77).contains(a) {
                        return bad("source.i2c.addresses", format!("0x{a:02x} is not a 7-bit device address (0x08..=0x77)"));
                    }
                    if s.addresses[..i].contains(a) || hand.contains(a) {
                        return bad("source.i2c.addresses", format!("address 0x{a:02x} is used twice on bus {}", s.bus));
                    }
                }
            }
            other => return bad("source.kind", format!("must be \"sim\" or \"i2c\", found {other:?} (recorded sessions: `daemon replay FILE`)")),
        }
        let [lo, hi] = self.source.hold_s;
        if !(lo > 0.0 && hi >= lo && hi.is_finite()) {
            return bad("source.hold_s", format!("needs 0 < min <= max, found [{lo}, {hi}]"));
        }
        if !(self.source.rest_s >= 0.0 && self.source.rest_s.is_finite()) {
            return bad("source.rest_s", format!("must be >= 0, found {}", self.source.rest_s));
        }
        if self.window.hop == 0 || self.window.hop > 2000 {
            return bad("window.hop", format!("must be in 1..=2000 samples, found {}", self.window.hop));
        }
        if self.model.threads == 0 || self.model.threads > 64 {
            return bad("model.threads", format!("must be in 1..=64, found {}", self.model.threads));
        }
        if aggregator::FifoSize::new(self.voter.fifo).is_err() {
            return bad("voter.fifo", format!("must be an odd number >= 1, found {}", self.voter.fifo));
        }
        if !(0.0..=1.0).contains(&self.voter.reject_below) {
            return bad("voter.reject_below", format!("must be in [0, 1], found {}", self.voter.reject_below));
        }
        if !(self.limiter.max_rate > 0.0 && self.limiter.max_rate.is_finite()) {
            return bad("limiter.max_rate", format!("must be positive, found {}", self.limiter.max_rate));
        }
        if !(self.limiter.max_accel > 0.0 && self.limiter.max_accel.is_finite()) {
            return bad("limiter.max_accel", format!("must be positive, found {}", self.limiter.max_accel));
        }
        if self.safety.safe_state != "relax" && self.safety.safe_state != "hold" {
            return bad("safety.safe_state", format!("must be \"relax\" or \"hold\", found {:?}", self.safety.safe_state));
        }
        if !(self.safety.watchdog_ms >= 0.0 && self.safety.watchdog_ms <= 1000.0) {
            return bad("safety.watchdog_ms", format!("must be in [0, 1000] (0 = automatic), found {}", self.safety.watchdog_ms));
        }
        if !(self.safety.saturation_fraction > 0.0 && self.safety.saturation_fraction <= 1.0) {
            return bad("safety.saturation_fraction", format!("must be in (0, 1], found {}", self.safety.saturation_fraction));
        }
        if !(self.safety.flat_uv >= 0.0 && self.safety.rail_mv > 0.0) {
            return bad("safety.flat_uv", format!("flat_uv must be >= 0 and rail_mv > 0, found {} and {}", self.safety.flat_uv, self.safety.rail_mv));
        }
        if !(self.hal.period_ms >= 1.0 && self.hal.period_ms <= 100.0) {
            return bad("hal.period_ms", format!("must be in [1, 100] ms, found {}", self.hal.period_ms));
        }
        match self.hal.kind.as_str() {
            "sim" => {}
            "i2c" => {
                if self.hal.bus.is_empty() {
                    return bad("hal.bus", "must name the I2C device (e.g. \"/dev/i2c-1\") or \"sim\"".into());
                }
                let addrs = std::iter::once(("hal.dac.address", self.hal.dac.address)).chain(self.hal.flex.addresses.iter().map(|a| ("hal.flex.addresses", *a)));
                for (i, (field, a)) in addrs.clone().enumerate() {
                    if !(0x08..=0x77).contains(&a) {
                        return bad(field, format!("0x{a:02x} is not a 7-bit device address (0x08..=0x77)"));
                    }
                    if addrs.clone().take(i).any(|(_, b)| b == a) {
                        return bad(field, format!("address 0x{a:02x} is used twice on the bus"));
                    }
                }
                if let Err(reason) = crate::hal::boards(&self.hal) {
                    let field = if reason.starts_with("hal.dac.channels") {
                        "hal.dac.channels"
                    } else if reason.starts_with("hal.dac") {
                        "hal.dac"
                    } else {
                        "hal.flex"
                    };
                    return bad(field, reason.split_once(": ").map_or(reason.clone(), |(_, r)| r.to_string()));
                }
            }
            other => return bad("hal.kind", format!("must be \"sim\" or \"i2c\", found {other:?}")),
        }
        if self.ipc.instance.is_empty() || !self.ipc.instance.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
            return bad("ipc.instance", format!("must be non-empty letters, digits, '_' or '-', found {:?}", self.ipc.instance));
        }
        if !(1..=99).contains(&self.realtime.priority) {
            return bad("realtime.priority", format!("must be in 1..=99, found {}", self.realtime.priority));
        }
        if let Some(c) = self.realtime.cpus.iter().find(|c| **c >= 1024) {
            return bad("realtime.cpus", format!("CPU {c} is out of range"));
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
        assert!(e.starts_with("d.toml:2: invalid type"), "{e}");
    }

    #[test]
    fn i2c_hand_settings_are_checked() {
        let ok = Config::parse("[hal]\nkind = \"i2c\"\nbus = \"/dev/i2c-3\"\n[hal.dac]\naddress = 0x12\nchannels = [\"H\", \"G\", \"F\", \"E\", \"D\"]\n", "h.toml").unwrap();
        assert_eq!((ok.hal.bus.as_str(), ok.hal.dac.address, ok.hal.dac.channels[0].as_str()), ("/dev/i2c-3", 0x12, "H"));
        let err = |t: &str| Config::parse(&format!("[hal]\nkind = \"i2c\"\n{t}"), "h.toml").unwrap_err().to_string();
        assert_eq!(err("[hal.dac]\nchannels = [\"A\", \"B\", \"C\", \"D\", \"Q\"]\n"), "h.toml: field `hal.dac.channels`: finger 4: \"Q\" is not a DAC channel (A..H)");
        assert!(err("[hal.dac]\nchannels = [\"A\", \"B\", \"C\", \"D\", \"A\"]\n").contains("field `hal.dac.channels`"));
        assert_eq!(err("[hal.flex]\naddresses = [0x48, 0x49, 0x4A, 0x4B, 0x10]\n"), "h.toml: field `hal.flex.addresses`: address 0x10 is used twice on the bus");
        assert_eq!(err("[hal.dac]\naddress = 0x7f\n"), "h.toml: field `hal.dac.address`: 0x7f is not a 7-bit device address (0x08..=0x77)");
        assert!(err("[hal.dac]\nfull_scale_volts = 5.0\n").contains("field `hal.dac`: DAC range: full scale 5 V"));
        assert!(err("[hal.flex]\nrelaxed_mv = [200.0, 200.0, 1800.0, 200.0, 200.0]\n").contains("field `hal.flex`: board configuration: finger 2 flex calibration"));
        assert!(err("[hal.dac]\naddress = 300\n").starts_with("h.toml:4:"), "u8 range is a parse error with its line");
        let e = Config::parse("[source]\nkind = \"i2c\"\n[source.i2c]\naddresses = [0x40, 0x41, 0x42, 0x43, 0x44, 0x45, 0x46, 0x41]\n", "s.toml").unwrap_err().to_string();
        assert_eq!(e, "s.toml: field `source.i2c.addresses`: address 0x41 is used twice on bus /dev/i2c-1");
        let e = Config::parse("[source]\nkind = \"i2c\"\n[source.i2c]\naddresses = [0x40, 0x41, 0x42, 0x43, 0x44, 0x45, 0x46, 0x10]\n[hal]\nkind = \"i2c\"\n", "s.toml").unwrap_err().to_string();
        assert!(e.contains("address 0x10 is used twice"), "the DAC on the same bus: {e}");
        let e = Config::parse("[hal]\nkind = \"can\"\n", "h.toml").unwrap_err().to_string();
        assert_eq!(e, "h.toml: field `hal.kind`: must be \"sim\" or \"i2c\", found \"can\"");
    }
}
