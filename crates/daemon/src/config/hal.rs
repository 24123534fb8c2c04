//! `[hal]`: the hand, its boards on a bus, and the safe state the hand falls back to.

use std::path::PathBuf;

use super::sections::{HandKind, I2cSourceConfig};
use super::spans::exactly;
use serde::{Deserialize, Serialize};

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
