//! The hand the daemon drives: the simulated hand (`hal.kind = "sim"`), or the paper's boards
//! over I2C (`hal.kind = "i2c"`): an LTC2605 DAC driving five actuators and five ADS112C04s
//! reading the flex sensors, with bus, addresses, channel map, voltage range and flex calibration
//! from `[hal]` of the configuration.
//!
//! `hal.bus = "sim"` runs the same drivers and boards against register models of the chips on a
//! simulated bus, with a simulated hand between the DAC outputs and the flex-sensor inputs: the
//! whole I2C path of the daemon, testable without hardware.

use std::time::Duration;

use hand_hal::boards::{BoardError, I2cHand};
use hand_hal::linux::{open_bus, I2cdev};
use hand_hal::sim::{SimBus, SimHand, SimHandConfig, SimWiring, WiredHand};
use hand_hal::{Fingers, Hand};

use crate::config::{Bus, HalConfig, HandKind};

/// What went wrong with the hand; each names the bus, the device and the register or
/// command (the drivers' errors), or the configuration field.
#[derive(Debug, thiserror::Error)]
pub enum HandError {
    /// `[hal]` does not describe working boards.
    #[error(transparent)]
    Config(#[from] crate::config::BoardConfigError),
    /// The I2C boards (or opening the bus).
    #[error(transparent)]
    Board(#[from] BoardError),
    /// The simulated hand.
    #[error(transparent)]
    Sim(#[from] hand_hal::sim::SimHandError),
}

/// How `[hal]` wires the simulated hand to the chip models of the simulated bus.
fn wiring(cfg: &HalConfig) -> SimWiring {
    SimWiring {
        dac_address: cfg.dac.address,
        dac_channels: cfg.dac.channels.map(|c| c.index()),
        vref_volts: cfg.dac.vref_volts,
        full_scale_volts: cfg.dac.full_scale_volts,
        flex_addresses: cfg.flex.addresses,
        relaxed_mv: cfg.flex.relaxed_mv,
        contracted_mv: cfg.flex.contracted_mv,
    }
}

/// The hand the hand stage drives.
pub enum DaemonHand {
    /// `hal.kind = "sim"`.
    Sim(SimHand),
    /// `hal.kind = "i2c"` on a Linux bus.
    I2c(I2cHand<I2cdev>),
    /// `hal.kind = "i2c"`, `hal.bus = "sim"`.
    I2cSim(Box<(I2cHand<SimBus>, WiredHand)>),
}

impl std::fmt::Debug for DaemonHand {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.describe())
    }
}

impl DaemonHand {
    /// Opens the configured hand: for I2C, opens the bus, starts the flex ADCs (reset, configure
    /// with read-back, start) and relaxes the fingers. Errors name the bus and the device.
    pub fn open(cfg: &HalConfig) -> Result<DaemonHand, HandError> {
        match cfg.kind {
            HandKind::Sim => Ok(DaemonHand::Sim(SimHand::new(SimHandConfig::default()))),
            HandKind::I2c => {
                let (actuators, positions) = cfg.boards()?;
                match &cfg.bus {
                    Bus::Sim => {
                        let model = WiredHand::new(wiring(cfg), SimHand::new(SimHandConfig { sensor_noise: 0.0, ..SimHandConfig::default() }));
                        let hand = I2cHand::new(model.bus(), "sim", actuators, positions)?;
                        Ok(DaemonHand::I2cSim(Box::new((hand, model))))
                    }
                    Bus::Device(path) => {
                        let name = path.display().to_string();
                        let bus = open_bus(&name)?;
                        Ok(DaemonHand::I2c(I2cHand::new(bus, name, actuators, positions)?))
                    }
                }
            }
        }
    }

    /// Sends a command (each value in [0, 1]).
    pub fn set_command(&mut self, c: &Fingers) -> Result<(), HandError> {
        match self {
            DaemonHand::Sim(h) => h.set_command(c).map_err(HandError::from),
            DaemonHand::I2c(h) => h.set_command(c).map_err(HandError::from),
            DaemonHand::I2cSim(b) => b.0.set_command(c).map_err(HandError::from),
        }
    }

    /// Reads the five positions.
    pub fn read_positions(&mut self, out: &mut Fingers) -> Result<(), HandError> {
        match self {
            DaemonHand::Sim(h) => h.read_positions(out).map_err(HandError::from),
            DaemonHand::I2c(h) => h.read_positions(out).map_err(HandError::from),
            DaemonHand::I2cSim(b) => b.0.read_positions(out).map_err(HandError::from),
        }
    }

    /// Lets simulated physics run for `dt` (a real hand moves on its own).
    pub fn advance(&mut self, dt: Duration) {
        match self {
            DaemonHand::Sim(h) => h.advance(dt),
            DaemonHand::I2c(_) => {}
            DaemonHand::I2cSim(b) => {
                let (hand, model) = &mut **b;
                model.step(hand.bus_mut(), dt);
            }
        }
    }

    /// A short name for logs.
    pub fn describe(&self) -> &'static str {
        match self {
            DaemonHand::Sim(_) => "simulated hand",
            DaemonHand::I2c(_) => "I2C hand (LTC2605 + ADS112C04 flex sensors)",
            DaemonHand::I2cSim(_) => "I2C hand on a simulated bus",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    fn i2c_sim() -> HalConfig {
        let mut c = Config::default().hal;
        c.kind = HandKind::I2c;
        c.bus = Bus::Sim;
        c
    }

    #[test]
    fn the_i2c_hand_on_the_bus_model_follows_commands() {
        let mut h = DaemonHand::open(&i2c_sim()).unwrap();
        h.set_command(&[1.0, 0.0, 0.5, 0.0, 1.0]).unwrap();
        for _ in 0..2000 {
            h.advance(Duration::from_millis(1));
        }
        let mut p = [0.0; 5];
        h.read_positions(&mut p).unwrap();
        for (got, want) in p.iter().zip([1.0, 0.0, 0.5, 0.0, 1.0]) {
            assert!((got - want).abs() < 0.02, "{p:?}");
        }
        assert!(h.set_command(&[1.2, 0.0, 0.0, 0.0, 0.0]).is_err(), "out-of-range commands are refused");
    }

    #[test]
    fn a_missing_bus_is_named() {
        let mut c = i2c_sim();
        c.bus = Bus::Device("/dev/i2c-does-not-exist".into());
        let e = DaemonHand::open(&c).unwrap_err().to_string();
        assert!(e.contains("/dev/i2c-does-not-exist"), "{e}");
    }

    #[test]
    fn a_chip_that_does_not_answer_is_named() {
        let mut c = i2c_sim();
        let cfg = c.clone();
        c.flex.addresses[2] = 0x4E; // not on the simulated bus: the model only has cfg's chips
        let (a, p) = c.boards().unwrap();
        let e = I2cHand::new(WiredHand::new(wiring(&cfg), SimHand::new(SimHandConfig::default())).bus(), "sim", a, p).unwrap_err().to_string();
        assert!(e.contains("sim") && e.contains("0x4e"), "{e}");
    }
}
