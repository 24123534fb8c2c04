//! Analog Devices (Linear) LTC2605: octal 16-bit voltage-output DAC with an I2C interface.
//!
//! Every transaction is the 7-bit address then three bytes: `C3 C2 C1 C0 A3 A2 A1 A0`, then the
//! 16-bit code MSB first (datasheet "Write Word Protocol", Table 1). Commands: `0000` write input
//! register n; `0001` update (power up) DAC register n; `0010` write input register n, update
//! (power up) all; `0011` write and update (power up) n; `0100` power down n; `1111` no
//! operation. Channels: `0000`..`0111` = DAC A..H, `1111` = all DACs.

use embedded_hal::i2c::I2c;

use super::{bus_err, BusError, Op};

/// Tri-state address pin (CA0, CA1, CA2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tri {
    /// Tied to GND.
    Gnd,
    /// Left floating.
    Float,
    /// Tied to VCC.
    Vcc,
}

/// Address every LTC2605 on the bus answers (datasheet Table 2, "global address").
pub const GLOBAL_ADDRESS: u8 = 0x73;

/// 7-bit address from the CA2, CA1, CA0 pins (datasheet Table 2): the 27 pin states, in order
/// GND < FLOAT < VCC with CA0 fastest, map to 0x10..0x13, 0x20..0x23, ..., 0x70..0x72 (four
/// addresses per high nibble).
pub fn address(ca2: Tri, ca1: Tri, ca0: Tri) -> u8 {
    let t = |p: Tri| match p {
        Tri::Gnd => 0u8,
        Tri::Float => 1,
        Tri::Vcc => 2,
    };
    let index = t(ca2) * 9 + t(ca1) * 3 + t(ca0); // 0..26
    ((index / 4 + 1) << 4) | (index % 4)
}

/// DAC output channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[allow(missing_docs)]
pub enum Channel {
    A = 0,
    B = 1,
    C = 2,
    D = 3,
    E = 4,
    F = 5,
    G = 6,
    H = 7,
    /// All eight DACs at once.
    All = 0xF,
}

impl Channel {
    /// The eight single channels in order.
    pub const EACH: [Channel; 8] = [Channel::A, Channel::B, Channel::C, Channel::D, Channel::E, Channel::F, Channel::G, Channel::H];
}

const WRITE_INPUT: u8 = 0x0;
const UPDATE: u8 = 0x1;
const WRITE_INPUT_UPDATE_ALL: u8 = 0x2;
const WRITE_AND_UPDATE: u8 = 0x3;
const POWER_DOWN: u8 = 0x4;
const NO_OP: u8 = 0xF;

/// Maps a command in [0, 1] to a DAC code for an actuator whose full stroke is `full_scale_volts`
/// on a DAC whose reference is `vref_volts` (the paper's hardware: 4 V range, adjustable lower
/// in software at reduced resolution).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoltageRange {
    vref: f32,
    full_scale: f32,
}

/// A range or command that cannot be mapped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RangeError {
    /// `vref` not positive, or `full_scale` not in (0, vref].
    BadRange {
        /// Reference volts.
        vref: f32,
        /// Full-scale volts.
        full_scale: f32,
    },
    /// A command outside [0, 1] or not a number. Never clamped here: the safety limiter clamps.
    Command(f32),
}

impl core::fmt::Display for RangeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            RangeError::BadRange { vref, full_scale } => {
                write!(f, "DAC range: full scale {full_scale} V must be in (0, reference {vref} V]")
            }
            RangeError::Command(c) => write!(f, "DAC command {c} is outside [0, 1]"),
        }
    }
}

impl VoltageRange {
    /// The paper's default: 4 V reference, 4 V full stroke.
    pub const PAPER: VoltageRange = VoltageRange { vref: 4.0, full_scale: 4.0 };

    /// A checked range.
    pub fn new(vref_volts: f32, full_scale_volts: f32) -> Result<Self, RangeError> {
        let ok = vref_volts.is_finite() && vref_volts > 0.0 && full_scale_volts > 0.0 && full_scale_volts <= vref_volts;
        if !ok {
            return Err(RangeError::BadRange { vref: vref_volts, full_scale: full_scale_volts });
        }
        Ok(VoltageRange { vref: vref_volts, full_scale: full_scale_volts })
    }

    /// Code for `command` in [0, 1]: `round(command * full_scale / vref * 65535)`.
    pub fn code(&self, command: f32) -> Result<u16, RangeError> {
        if !(0.0..=1.0).contains(&command) {
            return Err(RangeError::Command(command));
        }
        // Non-negative, so adding 0.5 and truncating rounds to nearest (no libm in no_std).
        let code = command * self.full_scale / self.vref * 65535.0 + 0.5;
        Ok(code as u16)
    }

    /// Output volts of a code.
    pub fn volts(&self, code: u16) -> f32 {
        code as f32 / 65535.0 * self.vref
    }

    /// The actuator's full-stroke voltage.
    pub fn full_scale(&self) -> f32 {
        self.full_scale
    }
}

/// The driver. Owns (or borrows, via `&mut I2C`) the bus; [`Ltc2605::release`] gives it back.
#[derive(Debug)]
pub struct Ltc2605<I2C> {
    i2c: I2C,
    address: u8,
}

impl<I2C: I2c> Ltc2605<I2C> {
    /// A driver for the device at `address` (see [`address`]). Touches nothing on the bus.
    pub fn new(i2c: I2C, address: u8) -> Self {
        Ltc2605 { i2c, address }
    }

    /// Gives the bus back.
    pub fn release(self) -> I2C {
        self.i2c
    }

    /// Device address.
    pub fn address(&self) -> u8 {
        self.address
    }

    fn send(&mut self, command: u8, channel: Channel, code: u16) -> Result<(), BusError<I2C::Error>> {
        let [hi, lo] = code.to_be_bytes();
        let ch = channel as u8;
        self.i2c.write(self.address, &[(command << 4) | ch, hi, lo]).map_err(bus_err(self.address, Op::Dac { command, channel: ch }))
    }

    /// Write the input register of `channel` (output unchanged until an update).
    pub fn write(&mut self, channel: Channel, code: u16) -> Result<(), BusError<I2C::Error>> {
        self.send(WRITE_INPUT, channel, code)
    }

    /// Update (and power up) the DAC register of `channel` from its input register.
    pub fn update(&mut self, channel: Channel) -> Result<(), BusError<I2C::Error>> {
        self.send(UPDATE, channel, 0)
    }

    /// Write the input register of `channel`, then update (power up) all channels.
    pub fn write_update_all(&mut self, channel: Channel, code: u16) -> Result<(), BusError<I2C::Error>> {
        self.send(WRITE_INPUT_UPDATE_ALL, channel, code)
    }

    /// Write and update (power up) `channel`.
    pub fn write_and_update(&mut self, channel: Channel, code: u16) -> Result<(), BusError<I2C::Error>> {
        self.send(WRITE_AND_UPDATE, channel, code)
    }

    /// Power down `channel` (output high-impedance, pulled to ground by 90 kOhm).
    pub fn power_down(&mut self, channel: Channel) -> Result<(), BusError<I2C::Error>> {
        self.send(POWER_DOWN, channel, 0)
    }

    /// No operation (a bus presence check).
    pub fn no_op(&mut self) -> Result<(), BusError<I2C::Error>> {
        self.send(NO_OP, Channel::All, 0)
    }
}
