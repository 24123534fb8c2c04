//! The paper's three boards on one I2C bus, and the I2C hand built from them.
//!
//! - EMG acquisition: one ADS112C04 per electrode (the ADS112C04 converts one input at a time,
//!   so 8 channels at 2000 SPS each take 8 devices), read in a fixed order each sample.
//! - Position measurement: ADS112C04s on the flex-sensor buffers, calibrated per finger to [0, 1].
//! - Actuators: one LTC2605, five of its channels, a voltage range (4 V in the paper's hardware).
//!
//! Errors name the bus, the device address and the register or command.

use embedded_hal::i2c::I2c;

use crate::drivers::ads112c04::{self, Ads112c04};
use crate::drivers::ltc2605::{Channel, Ltc2605, RangeError, VoltageRange};
use crate::drivers::BusError;
use crate::hand::{first_out_of_range, Fingers, Hand};

/// A board-level error: which bus, and what the driver said.
#[derive(Debug, thiserror::Error)]
pub enum BoardError {
    /// An ADC failed.
    #[error("{bus}: {message}")]
    Adc {
        /// Bus name (e.g. `/dev/i2c-1`).
        bus: String,
        /// Device address.
        address: u8,
        /// Driver message (names the register or command).
        message: String,
    },
    /// The DAC failed.
    #[error("{bus}: LTC2605 {message}")]
    Dac {
        /// Bus name.
        bus: String,
        /// Device address.
        address: u8,
        /// Driver message.
        message: String,
    },
    /// A finger command outside [0, 1] was refused before reaching the bus.
    #[error("finger {finger} command {value} is outside [0, 1]; nothing was sent")]
    Command {
        /// Finger.
        finger: usize,
        /// Value.
        value: f32,
    },
    /// A flex sensor reads outside its calibrated range by more than the tolerance.
    #[error("{bus}: finger {finger} flex sensor reads {mv} mV, outside its calibration [{lo}, {hi}] mV (sensor fault?)")]
    FlexRange {
        /// Bus name.
        bus: String,
        /// Finger.
        finger: usize,
        /// Reading.
        mv: f32,
        /// Calibrated relaxed reading.
        lo: f32,
        /// Calibrated contracted reading.
        hi: f32,
    },
    /// A configuration that cannot work.
    #[error("board configuration: {0}")]
    Config(String),
}

fn adc_err<E: core::fmt::Debug>(bus: &str, address: u8) -> impl FnOnce(ads112c04::Error<E>) -> BoardError + '_ {
    move |e| BoardError::Adc { bus: bus.to_string(), address, message: e.to_string() }
}

fn dac_err<E: core::fmt::Debug>(bus: &str, address: u8) -> impl FnOnce(BusError<E>) -> BoardError + '_ {
    move |e| BoardError::Dac { bus: bus.to_string(), address, message: e.to_string() }
}

/// One ADC channel: the device address and its configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdcChannel {
    /// 7-bit address.
    pub address: u8,
    /// Configuration written at start.
    pub config: ads112c04::Config,
}

/// Polls of DRDY before a sample is declared missing.
const DRDY_POLLS: u32 = 8;

fn start_adcs<I2C: I2c>(i2c: &mut I2C, bus: &str, channels: &[AdcChannel]) -> Result<(), BoardError> {
    for ch in channels {
        let mut adc = Ads112c04::new(&mut *i2c, ch.address);
        adc.reset().map_err(adc_err(bus, ch.address))?;
        adc.configure(&ch.config).map_err(adc_err(bus, ch.address))?;
        adc.start().map_err(adc_err(bus, ch.address))?;
    }
    Ok(())
}

fn read_adc<I2C: I2c>(i2c: &mut I2C, bus: &str, ch: &AdcChannel) -> Result<f32, BoardError> {
    let mut adc = Ads112c04::new(&mut *i2c, ch.address);
    adc.wait_ready_polling(DRDY_POLLS).map_err(adc_err(bus, ch.address))?;
    let code = adc.read_raw().map_err(adc_err(bus, ch.address))?;
    Ok(ch.config.code_to_millivolts(code))
}

/// EMG acquisition board: `N` channels sampled in a fixed order.
#[derive(Debug)]
pub struct EmgBoard<const N: usize> {
    channels: [AdcChannel; N],
    front_end_gain: f32,
}

impl<const N: usize> EmgBoard<N> {
    /// `front_end_gain` is the instrumentation amplifier's gain (660 in the paper): readings are
    /// returned in mV at the electrode.
    pub fn new(channels: [AdcChannel; N], front_end_gain: f32) -> Result<Self, BoardError> {
        if !(front_end_gain.is_finite() && front_end_gain > 0.0) {
            return Err(BoardError::Config(format!("front-end gain must be positive, found {front_end_gain}")));
        }
        for c in &channels {
            c.config.validate().map_err(|e| BoardError::Config(format!("ADC 0x{:02x}: {e}", c.address)))?;
        }
        Ok(EmgBoard { channels, front_end_gain })
    }

    /// The paper's board: eight ADS112C04 at 0x40..0x47, AIN0-AIN1 at gain 1, 2000 SPS, 660x.
    pub fn paper() -> EmgBoard<8> {
        let ch = |i: u8| AdcChannel { address: 0x40 + i, config: ads112c04::Config::emg_2000sps(ads112c04::Mux::Ain0Ain1, ads112c04::Gain::G1) };
        EmgBoard { channels: [ch(0), ch(1), ch(2), ch(3), ch(4), ch(5), ch(6), ch(7)], front_end_gain: 660.0 }
    }

    /// The converters' addresses, in channel order.
    pub fn addresses(&self) -> [u8; N] {
        self.channels.map(|c| c.address)
    }

    /// The instrumentation amplifier's gain in front of the converters.
    pub fn front_end_gain(&self) -> f32 {
        self.front_end_gain
    }

    /// Resets, configures (with read-back) and starts every ADC.
    pub fn start<I2C: I2c>(&self, i2c: &mut I2C, bus: &str) -> Result<(), BoardError> {
        start_adcs(i2c, bus, &self.channels)
    }

    /// Reads one sample of every channel, in channel order, in mV at the electrode.
    pub fn read_frame<I2C: I2c>(&self, i2c: &mut I2C, bus: &str, out: &mut [f32; N]) -> Result<(), BoardError> {
        for (o, ch) in out.iter_mut().zip(&self.channels) {
            *o = read_adc(i2c, bus, ch)? / self.front_end_gain;
        }
        Ok(())
    }
}

/// Per-finger flex calibration: ADC mV when relaxed and when fully contracted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlexCalibration {
    /// Reading at position 0.
    pub relaxed_mv: f32,
    /// Reading at position 1.
    pub contracted_mv: f32,
}

/// Position board: five flex-sensor channels, calibrated.
#[derive(Debug)]
pub struct PositionBoard {
    channels: [AdcChannel; 5],
    calibration: [FlexCalibration; 5],
    /// Readings this far (as a fraction of the stroke) outside the calibration are saturated to
    /// [0, 1]; further out they are a sensor fault.
    tolerance: f32,
}

impl PositionBoard {
    /// A checked board.
    pub fn new(channels: [AdcChannel; 5], calibration: [FlexCalibration; 5], tolerance: f32) -> Result<Self, BoardError> {
        for (i, c) in calibration.iter().enumerate() {
            if !(c.relaxed_mv.is_finite() && c.contracted_mv.is_finite()) || (c.contracted_mv - c.relaxed_mv).abs() < 1e-3 {
                return Err(BoardError::Config(format!("finger {i} flex calibration needs two distinct readings, found {} and {} mV", c.relaxed_mv, c.contracted_mv)));
            }
        }
        if !(0.0..=0.5).contains(&tolerance) {
            return Err(BoardError::Config(format!("flex tolerance must be in [0, 0.5], found {tolerance}")));
        }
        Ok(PositionBoard { channels, calibration, tolerance })
    }

    /// Starts every ADC.
    pub fn start<I2C: I2c>(&self, i2c: &mut I2C, bus: &str) -> Result<(), BoardError> {
        start_adcs(i2c, bus, &self.channels)
    }

    /// Five positions in [0, 1].
    pub fn read<I2C: I2c>(&self, i2c: &mut I2C, bus: &str, out: &mut Fingers) -> Result<(), BoardError> {
        for (i, (ch, cal)) in self.channels.iter().zip(&self.calibration).enumerate() {
            let mv = read_adc(i2c, bus, ch)?;
            let p = (mv - cal.relaxed_mv) / (cal.contracted_mv - cal.relaxed_mv);
            if !(-self.tolerance..=1.0 + self.tolerance).contains(&p) {
                return Err(BoardError::FlexRange { bus: bus.to_string(), finger: i, mv, lo: cal.relaxed_mv, hi: cal.contracted_mv });
            }
            out[i] = p.clamp(0.0, 1.0);
        }
        Ok(())
    }
}

/// Actuator board: an LTC2605 driving five fingers through a channel map.
#[derive(Debug)]
pub struct ActuatorBoard {
    address: u8,
    map: [Channel; 5],
    range: VoltageRange,
}

impl ActuatorBoard {
    /// A checked board; the map must name five distinct single channels.
    pub fn new(address: u8, map: [Channel; 5], range: VoltageRange) -> Result<Self, BoardError> {
        for (i, c) in map.iter().enumerate() {
            if *c == Channel::All || map[..i].contains(c) {
                return Err(BoardError::Config(format!("actuator channel map {map:?}: finger {i} needs its own single DAC channel")));
            }
        }
        Ok(ActuatorBoard { address, map, range })
    }

    /// The paper's board: LTC2605 at 0x10 (CA pins to GND), fingers on DAC A..E, 4 V.
    pub fn paper() -> Self {
        ActuatorBoard { address: 0x10, map: [Channel::A, Channel::B, Channel::C, Channel::D, Channel::E], range: VoltageRange::PAPER }
    }

    /// Writes every finger's input register, then updates all outputs at once, so the five
    /// fingers change together.
    pub fn apply<I2C: I2c>(&self, i2c: &mut I2C, bus: &str, command: &Fingers) -> Result<(), BoardError> {
        let mut codes = [0u16; 5];
        for (i, (&c, code)) in command.iter().zip(codes.iter_mut()).enumerate() {
            *code = self.code(i, c)?;
        }
        let mut dac = Ltc2605::new(&mut *i2c, self.address);
        for (ch, code) in self.map.iter().zip(codes) {
            dac.write(*ch, code).map_err(dac_err(bus, self.address))?;
        }
        dac.update(Channel::All).map_err(dac_err(bus, self.address))
    }

    /// Every finger to its value in `command`, each written and updated on its own, going on
    /// past a finger whose write fails: for the safe state written from outside the daemon,
    /// where one channel that does not answer must not keep the others where they were. How
    /// many fingers were written, and the first error.
    pub fn apply_each<I2C: I2c>(&self, i2c: &mut I2C, bus: &str, command: &Fingers) -> (usize, Option<BoardError>) {
        let mut dac = Ltc2605::new(&mut *i2c, self.address);
        let (mut written, mut first) = (0, None);
        for (i, (ch, &c)) in self.map.iter().zip(command).enumerate() {
            let done = self.code(i, c).and_then(|code| dac.write_and_update(*ch, code).map_err(dac_err(bus, self.address)));
            match done {
                Ok(()) => written += 1,
                Err(e) => first = first.or(Some(e)),
            }
        }
        (written, first)
    }

    /// The DAC code for `finger`'s command `c`.
    fn code(&self, finger: usize, c: f32) -> Result<u16, BoardError> {
        self.range.code(c).map_err(|e| match e {
            RangeError::Command(value) => BoardError::Command { finger, value },
            other => BoardError::Config(other.to_string()),
        })
    }

    /// DAC address.
    pub fn address(&self) -> u8 {
        self.address
    }
}

/// The real hand: actuator and position boards on one I2C bus.
#[derive(Debug)]
pub struct I2cHand<I2C> {
    i2c: I2C,
    bus: String,
    actuators: ActuatorBoard,
    positions: PositionBoard,
}

impl<I2C: I2c> I2cHand<I2C> {
    /// Starts the position ADCs and relaxes the hand.
    pub fn new(mut i2c: I2C, bus: impl Into<String>, actuators: ActuatorBoard, positions: PositionBoard) -> Result<Self, BoardError> {
        let bus = bus.into();
        positions.start(&mut i2c, &bus)?;
        actuators.apply(&mut i2c, &bus, &[0.0; 5])?;
        Ok(I2cHand { i2c, bus, actuators, positions })
    }

    /// Gives the bus back.
    pub fn release(self) -> I2C {
        self.i2c
    }

    /// The bus, e.g. to inspect a simulated one.
    pub fn bus_mut(&mut self) -> &mut I2C {
        &mut self.i2c
    }
}

impl<I2C: I2c> Hand for I2cHand<I2C> {
    type Error = BoardError;

    fn set_command(&mut self, command: &Fingers) -> Result<(), BoardError> {
        if let Some((finger, value)) = first_out_of_range(command) {
            return Err(BoardError::Command { finger, value });
        }
        self.actuators.apply(&mut self.i2c, &self.bus, command)
    }

    fn read_positions(&mut self, out: &mut Fingers) -> Result<(), BoardError> {
        self.positions.read(&mut self.i2c, &self.bus, out)
    }
}
