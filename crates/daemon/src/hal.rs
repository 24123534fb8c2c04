//! The hand the daemon drives: the simulated hand (`hal.kind = "sim"`), or the paper's boards
//! over I2C (`hal.kind = "i2c"`): an LTC2605 DAC driving five actuators and five ADS112C04s
//! reading the flex sensors, with bus, addresses, channel map, voltage range and flex calibration
//! from `[hal]` of the configuration.
//!
//! `hal.bus = "sim"` runs the same drivers and boards against register models of the chips on a
//! simulated bus, with a simulated hand between the DAC outputs and the flex-sensor inputs: the
//! whole I2C path of the daemon, testable without hardware.

use std::time::Duration;

use hand_hal::boards::{ActuatorBoard, BoardError, I2cHand, PositionBoard};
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
    /// Putting the hand in its safe state from outside: some actuators took the 0.
    #[error("only {written} of the 5 actuators took the 0 (the others may be where the daemon left them): {source}")]
    Relax {
        /// Actuators written.
        written: usize,
        /// The first failure.
        source: BoardError,
    },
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

    /// A short name for logs.
    pub fn describe(&self) -> &'static str {
        match self {
            DaemonHand::Sim(_) => "simulated hand",
            DaemonHand::I2c(_) => "I2C hand (LTC2605 + ADS112C04 flex sensors)",
            DaemonHand::I2cSim(_) => "I2C hand on a simulated bus",
        }
    }
}

/// The configured hand is a [`Hand`] like the ones it wraps, with their errors as [`HandError`].
impl Hand for DaemonHand {
    type Error = HandError;

    fn advance(&mut self, dt: Duration) {
        match self {
            DaemonHand::Sim(h) => h.advance(dt),
            DaemonHand::I2c(h) => h.advance(dt),
            DaemonHand::I2cSim(b) => {
                let (hand, model) = &mut **b;
                model.step(hand.bus_mut(), dt);
            }
        }
    }

    fn set_command(&mut self, c: &Fingers) -> Result<(), HandError> {
        match self {
            DaemonHand::Sim(h) => h.set_command(c).map_err(HandError::from),
            DaemonHand::I2c(h) => h.set_command(c).map_err(HandError::from),
            DaemonHand::I2cSim(b) => b.0.set_command(c).map_err(HandError::from),
        }
    }

    fn read_positions(&mut self, out: &mut Fingers) -> Result<(), HandError> {
        match self {
            DaemonHand::Sim(h) => h.read_positions(out).map_err(HandError::from),
            DaemonHand::I2c(h) => h.read_positions(out).map_err(HandError::from),
            DaemonHand::I2cSim(b) => b.0.read_positions(out).map_err(HandError::from),
        }
    }
}

/// What [`put_in_safe_state`] did.
#[derive(Debug, Clone, PartialEq)]
pub enum AfterDaemon {
    /// `relax`: 0 written to every actuator; then the flex sensors' positions as read (the
    /// fingers are on their way), or why they could not be read.
    Relaxed(Result<Fingers, String>),
    /// `hold`: the DAC keeps its last output, which is that safe state; nothing written.
    Held,
    /// The simulated hand lives in the daemon's process and ended with it.
    NothingToDrive,
}

/// The configured hand put in its safe state from outside the daemon, after it ended in a way
/// that left it no time to do so itself (SIGKILL, an abort, the kernel's OOM killer, a systemd
/// watchdog kill): an LTC2605 keeps its last output, so a hand the daemon was closing would stay
/// closed. systemd runs it as the unit's `ExecStopPost=` (`daemon safe-state`). For `relax`, 0 is
/// written to every actuator first, each on its own (a channel or a flex ADC that does not
/// answer, maybe what ended the daemon, keeps no other finger closed), at once rather than
/// through the limiter (its state went with the daemon); then the flex ADCs are started and read.
/// For `hold` the bus is not touched. Errors name the bus and the device.
pub fn put_in_safe_state(hal: &HalConfig, safe_state: hand_hal::safety::SafeState) -> Result<AfterDaemon, HandError> {
    if hal.kind == HandKind::Sim {
        return Ok(AfterDaemon::NothingToDrive);
    }
    if safe_state == hand_hal::safety::SafeState::Hold {
        return Ok(AfterDaemon::Held);
    }
    let (actuators, positions) = hal.boards()?;
    match &hal.bus {
        Bus::Sim => relax_on(&mut WiredHand::new(wiring(hal), SimHand::new(SimHandConfig::default())).bus(), "sim", &actuators, &positions),
        Bus::Device(path) => {
            let name = path.display().to_string();
            relax_on(&mut open_bus(&name)?, &name, &actuators, &positions)
        }
    }
}

/// [`put_in_safe_state`]'s `relax` on a bus.
fn relax_on<I2C: embedded_hal::i2c::I2c>(i2c: &mut I2C, bus: &str, actuators: &ActuatorBoard, positions: &PositionBoard) -> Result<AfterDaemon, HandError> {
    let (written, failed) = actuators.apply_each(i2c, bus, &[0.0; 5]);
    if let Some(source) = failed {
        return Err(HandError::Relax { written, source });
    }
    let mut p = [0.0; 5];
    let read = positions.start(i2c, bus).and_then(|()| positions.read(i2c, bus, &mut p)).map(|()| p).map_err(|e| e.to_string());
    Ok(AfterDaemon::Relaxed(read))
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

    /// From outside the daemon: every actuator the daemon left closed gets its 0, even with a
    /// flex ADC that does not answer (reported, after the 0s); a DAC write that fails is
    /// named with how many fingers did take it.
    #[test]
    fn the_safe_state_from_outside_writes_every_actuator_first() {
        let c = i2c_sim();
        let (a, p) = c.boards().unwrap();
        let closed = || {
            let mut bus = WiredHand::new(wiring(&c), SimHand::new(SimHandConfig::default())).bus();
            bus.dacs.get_mut(&c.dac.address).unwrap().output = [50_000; 8];
            bus
        };
        let outputs = |bus: &SimBus| c.dac.channels.map(|ch| bus.dacs[&c.dac.address].output[ch.index()]);
        let mut bus = closed();
        assert!(matches!(relax_on(&mut bus, "sim", &a, &p).unwrap(), AfterDaemon::Relaxed(Ok(_))));
        assert_eq!(outputs(&bus), [0; 5]);
        let mut bus = closed();
        bus.adcs.remove(&c.flex.addresses[2]);
        match relax_on(&mut bus, "sim", &a, &p).unwrap() {
            AfterDaemon::Relaxed(Err(e)) => assert!(e.contains(&format!("{:#04x}", c.flex.addresses[2])), "{e}"),
            other => panic!("{other:?}"),
        }
        assert_eq!(outputs(&bus), [0; 5], "the 0s went out before the flex ADCs were touched");
        let mut bus = closed();
        bus.fail_next = Some(embedded_hal::i2c::ErrorKind::Bus);
        let e = relax_on(&mut bus, "sim", &a, &p).unwrap_err().to_string();
        assert!(e.starts_with("only 4 of the 5 actuators took the 0"), "{e}");
        assert_eq!(outputs(&bus)[1..], [0; 4], "the fingers after the failed one were written");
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
