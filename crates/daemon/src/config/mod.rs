//! The daemon's TOML configuration. Defaults are [`Config::default`]; `daemon config generate`
//! prints them. Unknown fields and bad values are refused naming the file, line and field.

use std::path::Path;

use serde::{Deserialize, Serialize};
use spans::{field_at, tidy_line};

pub(crate) mod auto;
mod error;
mod hal;
mod model;
mod sections;
mod spans;
mod validate;

pub use crate::hop::Hop;
pub use error::ConfigError;
pub use hal::{BoardConfigError, Bus, DacChannel, DacConfig, FlexConfig, HalConfig, SafeStateCall, SafeStateKind};
pub use model::{default_model_path, Kernel, ModelConfig, Precision, Threads};
pub use sections::{
    FileSourceConfig, HandKind, I2cSourceConfig, IpcConfig, LimiterConfig, LslConfig, LslOutlet, LslSourceConfig, RealtimeConfig, SafetyConfig, SourceConfig, SourceKind, TableConfig, VoterConfig,
    WindowConfig,
};
pub use validate::{MAX_FIFO, MAX_SIM_SECONDS};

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

impl Config {
    /// How many times its tight-loop time the engine is taken to need per window in the
    /// running daemon, for the automatic watchdog ([`Config::watchdog_for`]; DESIGN.md has the
    /// measurements).
    pub const ENGINE_GAP_FACTOR: f64 = crate::hop::Hop::ENGINE_FACTOR;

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
        let hop = self.window.hop.samples_at(sample_rate_hz);
        let two_hops_ms = 2.0 * hop as f64 * 1000.0 / sample_rate_hz;
        let w = self.safety.watchdog_ms;
        if w > 0.0 && w < two_hops_ms {
            return Err(ConfigError::Value {
                file: file.into(),
                field: "safety.watchdog_ms",
                reason: format!(
                    "must be 0 (automatic) or in [{two_hops_ms}, 1000] ms, found {w}: a command comes once a hop ({hop} samples at {sample_rate_hz} samples/s), and a watchdog shorter than two hops trips between healthy commands"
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
        let hop_ms = self.window.hop.samples_at(sample_rate_hz) as f64 * 1000.0 / sample_rate_hz;
        let cadence_ms = hop_ms.max(Self::ENGINE_GAP_FACTOR * engine.as_secs_f64() * 1000.0);
        // At cadence == hop this is two hops + 5 ms: the keeping-up case needs no branch.
        let auto = (2.0 * cadence_ms + 5.0).min(Self::AUTO_WATCHDOG_MAX_MS).max(2.0 * hop_ms + 5.0);
        let ms = if self.safety.watchdog_ms > 0.0 { self.safety.watchdog_ms } else { auto };
        std::time::Duration::try_from_secs_f64(ms / 1000.0).or_else(|_| std::time::Duration::try_from_secs_f64(auto / 1000.0)).unwrap_or(std::time::Duration::from_secs(1))
    }

    /// The time between two windows: a window's command is late when it reaches the hand after
    /// this much from its last sample's arrival (the next window is due).
    pub fn hop(&self, sample_rate_hz: f64) -> std::time::Duration {
        std::time::Duration::try_from_secs_f64(self.window.hop.samples_at(sample_rate_hz) as f64 / sample_rate_hz).unwrap_or(std::time::Duration::from_secs(1))
    }

    /// Reads and validates a file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = aggregator::text_file::read(path)?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses and validates TOML text; `file` names it in errors. An error in a value names its
    /// field: `d.toml:2: field `window.hop`: invalid type: ...`.
    pub fn parse(text: &str, file: &str) -> Result<Config, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(|e| {
            let reason = e.span().and_then(|s| field_at(text, s.start)).map(|field| format!("field `{field}`: {}", e.message()));
            ConfigError::File(aggregator::text_file::parse_error(file, text, &e, reason))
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
        let table: toml::Table = toml::from_str(text).map_err(|e| ConfigError::File(aggregator::text_file::parse_error(file, text, &e, None)))?;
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
        // The model's default is looked up at every start (the shipped file of this checkout,
        // or ./models), so the file does not pin a path that is wrong once the binary moves.
        let default_path = format!("path = {}", toml::Value::String(default_model_path().display().to_string()));
        let body: Vec<String> =
            body.lines().map(|l| if l == default_path { "# path = \"models/table1-sim.safetensors\"   # default: the shipped model, looked up at start".to_string() } else { tidy_line(l) }).collect();
        format!("# emg-hand daemon configuration (the defaults). `daemon --config FILE` reads it.\n\n{}\n", body.join("\n"))
    }
}

#[cfg(test)]
mod tests;
