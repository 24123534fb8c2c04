//! TI ADS112C04: 16-bit, 4-input, 2000 SPS delta-sigma ADC with an I2C interface
//! (datasheet SBAS894). One ADC behind an input multiplexer: one channel per conversion.
//!
//! Commands (datasheet 8.5.3): RESET `0000 011x`, START/SYNC `0000 100x`, POWERDOWN
//! `0000 001x`, RDATA `0001 xxxx`, RREG `0010 rrxx`, WREG `0100 rrxx dddd dddd`.
//! Registers 0..3: mux / gain / PGA bypass; data rate / turbo / conversion mode / reference /
//! temperature sensor; DRDY / data counter / CRC / burn-out / IDAC; IDAC routing.

use embedded_hal::digital::InputPin;
use embedded_hal::i2c::I2c;

use super::{bus_err, BusError, Op};

const CMD_RESET: u8 = 0x06;
const CMD_START: u8 = 0x08;
const CMD_POWERDOWN: u8 = 0x02;
const CMD_RDATA: u8 = 0x10;
const CMD_RREG: u8 = 0x20;
const CMD_WREG: u8 = 0x40;
const DRDY_BIT: u8 = 0x80;

/// State of an address pin (A0 or A1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AddrPin {
    /// Tied to DGND.
    Dgnd,
    /// Tied to DVDD.
    Dvdd,
    /// Tied to SDA.
    Sda,
    /// Tied to SCL.
    Scl,
}

impl AddrPin {
    fn bits(self) -> u8 {
        match self {
            AddrPin::Dgnd => 0,
            AddrPin::Dvdd => 1,
            AddrPin::Sda => 2,
            AddrPin::Scl => 3,
        }
    }
}

/// 7-bit address from the A1 and A0 pins: `100 A1 A0` with each pin in four states,
/// 0x40 (both DGND) to 0x4F (both SCL) (datasheet table "Address Pin Connections").
pub fn address(a1: AddrPin, a0: AddrPin) -> u8 {
    0x40 | (a1.bits() << 2) | a0.bits()
}

/// Input multiplexer (register 0, bits 7:4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[allow(missing_docs)]
pub enum Mux {
    Ain0Ain1 = 0b0000,
    Ain0Ain2 = 0b0001,
    Ain0Ain3 = 0b0010,
    Ain1Ain2 = 0b0011,
    Ain1Ain3 = 0b0100,
    Ain2Ain3 = 0b0101,
    Ain1Ain0 = 0b0110,
    Ain3Ain2 = 0b0111,
    Ain0Avss = 0b1000,
    Ain1Avss = 0b1001,
    Ain2Avss = 0b1010,
    Ain3Avss = 0b1011,
    /// (VREFP - VREFN) / 4 monitor (PGA bypassed).
    RefMonitor = 0b1100,
    /// (AVDD - AVSS) / 4 monitor (PGA bypassed).
    SupplyMonitor = 0b1101,
    /// Inputs shorted to mid-supply (offset calibration).
    Shorted = 0b1110,
}

impl Mux {
    fn single_ended(self) -> bool {
        matches!(self, Mux::Ain0Avss | Mux::Ain1Avss | Mux::Ain2Avss | Mux::Ain3Avss)
    }
}

/// PGA gain (register 0, bits 3:1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[allow(missing_docs)]
pub enum Gain {
    G1 = 0,
    G2 = 1,
    G4 = 2,
    G8 = 3,
    G16 = 4,
    G32 = 5,
    G64 = 6,
    G128 = 7,
}

impl Gain {
    /// The gain factor.
    pub fn factor(self) -> f32 {
        (1u32 << (self as u32)) as f32
    }
}

/// Data rate code (register 1, bits 7:5). The rate in samples/s depends on the operating mode:
/// normal 20, 45, 90, 175, 330, 600, 1000; turbo twice that (40 ... 2000).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[allow(missing_docs)]
pub enum DataRate {
    Dr0 = 0,
    Dr1 = 1,
    Dr2 = 2,
    Dr3 = 3,
    Dr4 = 4,
    Dr5 = 5,
    Dr6 = 6,
}

/// Operating mode (register 1, bit 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OperatingMode {
    /// Modulator at 256 kHz.
    Normal,
    /// Modulator at 512 kHz: twice the data rate (2000 SPS at `Dr6`).
    Turbo,
}

/// Conversion mode (register 1, bit 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConversionMode {
    /// One conversion per START/SYNC.
    SingleShot,
    /// Back-to-back conversions after one START/SYNC.
    Continuous,
}

/// Voltage reference (register 1, bits 2:1), with the reference voltage for code conversion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reference {
    /// Internal 2.048 V.
    Internal,
    /// External REFP - REFN, volts.
    External(f32),
    /// Analog supply AVDD - AVSS, volts.
    Supply(f32),
}

impl Reference {
    fn bits(self) -> u8 {
        match self {
            Reference::Internal => 0b00,
            Reference::External(_) => 0b01,
            Reference::Supply(_) => 0b10,
        }
    }
    /// Reference voltage in volts.
    pub fn volts(self) -> f32 {
        match self {
            Reference::Internal => 2.048,
            Reference::External(v) | Reference::Supply(v) => v,
        }
    }
}

/// A complete configuration. [`Config::validate`] enforces the datasheet's constraints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Config {
    /// Input pair.
    pub mux: Mux,
    /// PGA gain.
    pub gain: Gain,
    /// Bypass (disable) the PGA; only for gains 1, 2, 4; required for single-ended inputs.
    pub pga_bypass: bool,
    /// Data rate code.
    pub data_rate: DataRate,
    /// Normal or turbo.
    pub mode: OperatingMode,
    /// Single-shot or continuous.
    pub conversion: ConversionMode,
    /// Reference.
    pub reference: Reference,
}

impl Config {
    /// 2000 SPS continuous (turbo, `Dr6`) on one input pair: the paper's EMG channel.
    pub fn emg_2000sps(mux: Mux, gain: Gain) -> Config {
        Config { mux, gain, pga_bypass: mux.single_ended(), data_rate: DataRate::Dr6, mode: OperatingMode::Turbo, conversion: ConversionMode::Continuous, reference: Reference::Internal }
    }

    /// Checks the datasheet's constraints.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.pga_bypass && self.gain.factor() > 4.0 {
            return Err(ConfigError::BypassWithHighGain(self.gain));
        }
        if self.mux.single_ended() && !self.pga_bypass {
            return Err(ConfigError::SingleEndedNeedsBypass(self.mux));
        }
        let v = self.reference.volts();
        if !(v.is_finite() && v > 0.0 && v <= 5.5) {
            return Err(ConfigError::ReferenceVolts(v));
        }
        Ok(())
    }

    /// Samples per second this configuration converts at.
    pub fn samples_per_second(&self) -> u32 {
        const NORMAL: [u32; 7] = [20, 45, 90, 175, 330, 600, 1000];
        let base = NORMAL[self.data_rate as usize];
        match self.mode {
            OperatingMode::Normal => base,
            OperatingMode::Turbo => 2 * base,
        }
    }

    /// Register 0.
    pub fn reg0(&self) -> u8 {
        ((self.mux as u8) << 4) | ((self.gain as u8) << 1) | u8::from(self.pga_bypass)
    }

    /// Register 1 (temperature sensor off).
    pub fn reg1(&self) -> u8 {
        ((self.data_rate as u8) << 5) | (u8::from(self.mode == OperatingMode::Turbo) << 4) | (u8::from(self.conversion == ConversionMode::Continuous) << 3) | (self.reference.bits() << 1)
    }

    /// Millivolts of a signed 16-bit result: `code * VREF / gain / 2^15`.
    pub fn code_to_millivolts(&self, code: i16) -> f32 {
        code as f32 * self.reference.volts() * 1000.0 / self.gain.factor() / 32768.0
    }
}

/// A configuration the device cannot run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ConfigError {
    /// The PGA can only be bypassed at gains 1, 2 and 4.
    BypassWithHighGain(Gain),
    /// Single-ended inputs (AINx - AVSS) need the PGA bypassed.
    SingleEndedNeedsBypass(Mux),
    /// Reference voltage not in (0, 5.5] V.
    ReferenceVolts(f32),
}

impl core::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ConfigError::BypassWithHighGain(g) => write!(f, "PGA bypass needs gain 1, 2 or 4, found {}", g.factor()),
            ConfigError::SingleEndedNeedsBypass(m) => write!(f, "single-ended input {m:?} needs the PGA bypassed"),
            ConfigError::ReferenceVolts(v) => write!(f, "reference voltage must be in (0, 5.5] V, found {v}"),
        }
    }
}

/// Driver errors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Error<E> {
    /// The bus failed.
    Bus(BusError<E>),
    /// The configuration breaks a datasheet constraint.
    Config(ConfigError),
    /// A register read back differs from what was written.
    Verify {
        /// Device address.
        address: u8,
        /// Register.
        register: u8,
        /// Written value.
        wrote: u8,
        /// Value read back.
        read: u8,
    },
    /// No conversion became ready within the allowed polls.
    NotReady {
        /// Device address.
        address: u8,
    },
    /// The DRDY pin could not be read.
    Pin,
}

impl<E> From<BusError<E>> for Error<E> {
    fn from(e: BusError<E>) -> Self {
        Error::Bus(e)
    }
}

impl<E: core::fmt::Debug> core::fmt::Display for Error<E> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Error::Bus(b) => write!(f, "ADS112C04: {b}"),
            Error::Config(c) => write!(f, "ADS112C04 configuration: {c}"),
            Error::Verify { address, register, wrote, read } => write!(f, "ADS112C04 0x{address:02x}: register {register} reads back 0x{read:02x}, wrote 0x{wrote:02x}"),
            Error::NotReady { address } => write!(f, "ADS112C04 0x{address:02x}: no conversion ready (DRDY stayed 0)"),
            Error::Pin => write!(f, "ADS112C04: DRDY pin read failed"),
        }
    }
}

/// The driver. Owns (or borrows, via `&mut I2C`) the bus; [`Ads112c04::release`] gives it back.
#[derive(Debug)]
pub struct Ads112c04<I2C> {
    i2c: I2C,
    address: u8,
    config: Option<Config>,
}

impl<I2C: I2c> Ads112c04<I2C> {
    /// A driver for the device at `address` (see [`address`]). Touches nothing on the bus.
    pub fn new(i2c: I2C, address: u8) -> Self {
        Ads112c04 { i2c, address, config: None }
    }

    /// Gives the bus back.
    pub fn release(self) -> I2C {
        self.i2c
    }

    /// Device address.
    pub fn address(&self) -> u8 {
        self.address
    }

    /// The configuration last written by [`Ads112c04::configure`].
    pub fn config(&self) -> Option<&Config> {
        self.config.as_ref()
    }

    fn command(&mut self, cmd: u8) -> Result<(), Error<I2C::Error>> {
        self.i2c.write(self.address, &[cmd]).map_err(bus_err(self.address, Op::Command(cmd)))?;
        Ok(())
    }

    /// RESET: registers back to their defaults.
    pub fn reset(&mut self) -> Result<(), Error<I2C::Error>> {
        self.config = None;
        self.command(CMD_RESET)
    }

    /// START/SYNC: start (single-shot) or restart (continuous) conversions.
    pub fn start(&mut self) -> Result<(), Error<I2C::Error>> {
        self.command(CMD_START)
    }

    /// POWERDOWN: stop converting and power the analog parts down.
    pub fn power_down(&mut self) -> Result<(), Error<I2C::Error>> {
        self.command(CMD_POWERDOWN)
    }

    /// RREG of register 0..3.
    pub fn read_register(&mut self, register: u8) -> Result<u8, Error<I2C::Error>> {
        let mut buf = [0u8; 1];
        let r = register & 0x03;
        self.i2c.write_read(self.address, &[CMD_RREG | (r << 2)], &mut buf).map_err(bus_err(self.address, Op::ReadRegister(r)))?;
        Ok(buf[0])
    }

    /// WREG of register 0..3.
    pub fn write_register(&mut self, register: u8, value: u8) -> Result<(), Error<I2C::Error>> {
        let r = register & 0x03;
        self.i2c.write(self.address, &[CMD_WREG | (r << 2), value]).map_err(bus_err(self.address, Op::WriteRegister(r)))?;
        Ok(())
    }

    /// Validates and writes registers 0 and 1, then reads both back to verify.
    pub fn configure(&mut self, config: &Config) -> Result<(), Error<I2C::Error>> {
        config.validate().map_err(Error::Config)?;
        for (reg, val) in [(0u8, config.reg0()), (1u8, config.reg1())] {
            self.write_register(reg, val)?;
        }
        for (reg, val) in [(0u8, config.reg0()), (1u8, config.reg1())] {
            let read = self.read_register(reg)?;
            if read != val {
                return Err(Error::Verify { address: self.address, register: reg, wrote: val, read });
            }
        }
        self.config = Some(*config);
        Ok(())
    }

    /// DRDY bit of register 2: a new conversion result is ready.
    pub fn data_ready(&mut self) -> Result<bool, Error<I2C::Error>> {
        Ok(self.read_register(2)? & DRDY_BIT != 0)
    }

    /// Polls DRDY up to `polls` times.
    pub fn wait_ready_polling(&mut self, polls: u32) -> Result<(), Error<I2C::Error>> {
        for _ in 0..polls {
            if self.data_ready()? {
                return Ok(());
            }
        }
        Err(Error::NotReady { address: self.address })
    }

    /// Waits on the active-low DRDY pin, up to `polls` reads of it.
    pub fn wait_ready_pin<P: InputPin>(&mut self, pin: &mut P, polls: u32) -> Result<(), Error<I2C::Error>> {
        for _ in 0..polls {
            if pin.is_low().map_err(|_| Error::Pin)? {
                return Ok(());
            }
        }
        Err(Error::NotReady { address: self.address })
    }

    /// RDATA: the latest signed 16-bit result, MSB first.
    pub fn read_raw(&mut self) -> Result<i16, Error<I2C::Error>> {
        let mut buf = [0u8; 2];
        self.i2c.write_read(self.address, &[CMD_RDATA], &mut buf).map_err(bus_err(self.address, Op::ReadData))?;
        Ok(i16::from_be_bytes(buf))
    }

    /// RDATA converted to millivolts at the ADC input with the configured reference and gain
    /// (the default configuration, 2.048 V and gain 1, before [`Ads112c04::configure`]).
    pub fn read_millivolts(&mut self) -> Result<f32, Error<I2C::Error>> {
        let code = self.read_raw()?;
        let cfg = self.config.unwrap_or(Config {
            mux: Mux::Ain0Ain1,
            gain: Gain::G1,
            pga_bypass: false,
            data_rate: DataRate::Dr0,
            mode: OperatingMode::Normal,
            conversion: ConversionMode::SingleShot,
            reference: Reference::Internal,
        });
        Ok(cfg.code_to_millivolts(code))
    }
}
