//! `no_std` drivers, generic over [`embedded_hal::i2c::I2c`].

pub mod ads112c04;
pub mod ltc2605;

use embedded_hal::i2c::{ErrorKind, NoAcknowledgeSource};

/// What a driver was doing when the bus failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Op {
    /// A single-byte command (RESET, START/SYNC, POWERDOWN).
    Command(u8),
    /// Reading a configuration register.
    ReadRegister(u8),
    /// Writing a configuration register.
    WriteRegister(u8),
    /// Reading conversion data (RDATA).
    ReadData,
    /// A DAC command (command nibble, channel nibble).
    Dac {
        /// C3..C0.
        command: u8,
        /// A3..A0.
        channel: u8,
    },
}

/// The kind of bus failure, from `embedded_hal::i2c::ErrorKind`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusFault {
    /// The device did not acknowledge its address: absent, unpowered, or wrong address pins.
    NoAcknowledgeAddress,
    /// The device did not acknowledge a data byte.
    NoAcknowledgeData,
    /// Another master won arbitration.
    ArbitrationLoss,
    /// Bus error (misplaced START/STOP).
    Bus,
    /// Data overrun.
    Overrun,
    /// Anything else the HAL reports.
    Other,
}

impl BusFault {
    pub(crate) fn of<E: embedded_hal::i2c::Error>(e: &E) -> BusFault {
        match e.kind() {
            ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address) => BusFault::NoAcknowledgeAddress,
            ErrorKind::NoAcknowledge(NoAcknowledgeSource::Data) => BusFault::NoAcknowledgeData,
            ErrorKind::NoAcknowledge(NoAcknowledgeSource::Unknown) => BusFault::NoAcknowledgeAddress,
            ErrorKind::ArbitrationLoss => BusFault::ArbitrationLoss,
            ErrorKind::Bus => BusFault::Bus,
            ErrorKind::Overrun => BusFault::Overrun,
            _ => BusFault::Other,
        }
    }
}

/// A bus error, with the device address, the operation and the HAL's own error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BusError<E> {
    /// 7-bit device address.
    pub address: u8,
    /// What was being done.
    pub op: Op,
    /// Classified failure.
    pub fault: BusFault,
    /// The HAL's error.
    pub source: E,
}

impl<E: core::fmt::Debug> core::fmt::Display for BusError<E> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let what = match self.op {
            Op::Command(c) => return write!(f, "I2C device 0x{:02x}: command 0x{c:02x}: {:?} ({:?})", self.address, self.fault, self.source),
            Op::ReadRegister(r) => ("reading register", r),
            Op::WriteRegister(r) => ("writing register", r),
            Op::ReadData => return write!(f, "I2C device 0x{:02x}: RDATA: {:?} ({:?})", self.address, self.fault, self.source),
            Op::Dac { command, channel } => return write!(f, "I2C device 0x{:02x}: DAC command 0x{command:x} channel 0x{channel:x}: {:?} ({:?})", self.address, self.fault, self.source),
        };
        write!(f, "I2C device 0x{:02x}: {} 0x{:02x}: {:?} ({:?})", self.address, what.0, what.1, self.fault, self.source)
    }
}

pub(crate) fn bus_err<E: embedded_hal::i2c::Error>(address: u8, op: Op) -> impl FnOnce(E) -> BusError<E> {
    move |source| BusError { address, op, fault: BusFault::of(&source), source }
}
