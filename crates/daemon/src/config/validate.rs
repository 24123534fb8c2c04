//! The checks of a parsed configuration: every value in its range, every combination one the
//! daemon can run.

use super::error::ConfigError;
use super::model::Threads;
use super::sections::{HandKind, SourceKind};
use super::Config;

/// The largest `voter.fifo`. The voter keeps one slot per entry and its decision lags by half
/// the FIFO: 1001 entries at a 10 ms hop lag 5 s, no longer a control loop. (The aggregator sets
/// no upper limit; an unchecked `usize::MAX / 2` made the decision stage panic allocating it.)
pub const MAX_FIFO: usize = 1001;

/// The longest simulated hold or rest, seconds.
pub const MAX_SIM_SECONDS: f64 = 3600.0;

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

impl Config {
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
        if let crate::hop::Hop::Samples(n @ (0 | 2001..)) = self.window.hop {
            return bad("window.hop", format!("must be in 1..=2000 samples or \"auto\", found {n}"));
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
