//! A simulated hand, and a simulated I2C bus carrying ADS112C04 and LTC2605 devices so that the
//! real drivers and boards can be exercised without hardware.

use std::collections::HashMap;
use std::time::Duration;

use embedded_hal::i2c::{ErrorKind, ErrorType, I2c, NoAcknowledgeSource, Operation};

use crate::hand::{first_out_of_range, Fingers, Hand};

/// Finger actuator dynamics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Dynamics {
    /// dp/dt = (u - p) / tau.
    FirstOrder {
        /// Time constant.
        tau: Duration,
    },
    /// p'' = w^2 (u - p) - 2 zeta w p'.
    SecondOrder {
        /// Natural frequency, rad/s.
        omega: f32,
        /// Damping ratio.
        zeta: f32,
    },
}

/// Simulated-hand parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct SimHandConfig {
    /// Actuator dynamics, the same for every finger.
    pub dynamics: Dynamics,
    /// Maximum finger speed, strokes per second.
    pub max_rate: f32,
    /// Flex-sensor noise, standard deviation in stroke units.
    pub sensor_noise: f32,
    /// Seed of the noise and fault generator.
    pub seed: u64,
}

impl Default for SimHandConfig {
    fn default() -> Self {
        SimHandConfig { dynamics: Dynamics::FirstOrder { tau: Duration::from_millis(80) }, max_rate: 3.0, sensor_noise: 0.005, seed: 1 }
    }
}

/// Faults to inject.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Faults {
    /// A finger that no longer moves.
    pub stuck_finger: Option<usize>,
    /// The flex sensors stop answering.
    pub sensor_dropout: bool,
    /// Probability that any call fails with a simulated I2C error.
    pub i2c_error_rate: f64,
}

/// What the simulated hand reports.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum SimHandError {
    /// Command outside [0, 1].
    #[error("finger {finger} command {value} is outside [0, 1]")]
    Command {
        /// Finger.
        finger: usize,
        /// Value.
        value: f32,
    },
    /// Injected sensor dropout.
    #[error("flex sensors are not answering (injected dropout)")]
    SensorDropout,
    /// Injected bus error.
    #[error("simulated I2C error (injected at rate {rate})")]
    Bus {
        /// Configured error rate.
        rate: f64,
    },
}

/// A simulated hand: each finger an actuator with first- or second-order dynamics and a rate
/// limit, a noisy flex-sensor reading, and fault injection. Time advances only through
/// [`SimHand::advance`], so runs are deterministic.
#[derive(Debug, Clone)]
pub struct SimHand {
    cfg: SimHandConfig,
    faults: Faults,
    command: Fingers,
    pos: Fingers,
    vel: Fingers,
    rng: u64,
}

impl SimHand {
    /// A relaxed hand.
    pub fn new(cfg: SimHandConfig) -> Self {
        let rng = cfg.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        SimHand { cfg, faults: Faults::default(), command: [0.0; 5], pos: [0.0; 5], vel: [0.0; 5], rng }
    }

    /// Sets the faults to inject from now on.
    pub fn set_faults(&mut self, faults: Faults) {
        self.faults = faults;
    }

    /// True finger positions (no sensor noise).
    pub fn true_positions(&self) -> Fingers {
        self.pos
    }

    /// The command last accepted.
    pub fn command(&self) -> Fingers {
        self.command
    }

    /// Advances the actuators by `dt` (integrated in steps of at most 1 ms).
    pub fn advance(&mut self, dt: Duration) {
        let mut left = dt.as_secs_f32();
        while left > 0.0 {
            let h = left.min(1e-3);
            left -= h;
            for i in 0..5 {
                if self.faults.stuck_finger == Some(i) {
                    self.vel[i] = 0.0;
                    continue;
                }
                let err = self.command[i] - self.pos[i];
                let v = match self.cfg.dynamics {
                    Dynamics::FirstOrder { tau } => err / tau.as_secs_f32().max(1e-4),
                    Dynamics::SecondOrder { omega, zeta } => self.vel[i] + h * (omega * omega * err - 2.0 * zeta * omega * self.vel[i]),
                };
                let v = v.clamp(-self.cfg.max_rate, self.cfg.max_rate);
                self.vel[i] = v;
                self.pos[i] = (self.pos[i] + v * h).clamp(0.0, 1.0);
            }
        }
    }

    fn uniform(&mut self) -> f64 {
        self.rng ^= self.rng << 13;
        self.rng ^= self.rng >> 7;
        self.rng ^= self.rng << 17;
        (self.rng >> 11) as f64 / (1u64 << 53) as f64
    }

    fn maybe_bus_error(&mut self) -> Result<(), SimHandError> {
        let rate = self.faults.i2c_error_rate;
        if rate > 0.0 && self.uniform() < rate {
            return Err(SimHandError::Bus { rate });
        }
        Ok(())
    }
}

impl Hand for SimHand {
    type Error = SimHandError;

    fn advance(&mut self, dt: Duration) {
        SimHand::advance(self, dt)
    }

    fn set_command(&mut self, command: &Fingers) -> Result<(), SimHandError> {
        if let Some((finger, value)) = first_out_of_range(command) {
            return Err(SimHandError::Command { finger, value });
        }
        self.maybe_bus_error()?;
        self.command = *command;
        Ok(())
    }

    fn read_positions(&mut self, out: &mut Fingers) -> Result<(), SimHandError> {
        self.maybe_bus_error()?;
        if self.faults.sensor_dropout {
            return Err(SimHandError::SensorDropout);
        }
        for (i, o) in out.iter_mut().enumerate() {
            // Box-Muller; the sensor saturates at its ends, so readings stay in [0, 1].
            let (u1, u2) = (self.uniform().max(1e-12), self.uniform());
            let n = ((-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()) as f32;
            *o = (self.pos[i] + n * self.cfg.sensor_noise).clamp(0.0, 1.0);
        }
        Ok(())
    }
}

/// A simulated I2C bus error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SimBusError(pub ErrorKind);

impl embedded_hal::i2c::Error for SimBusError {
    fn kind(&self) -> ErrorKind {
        self.0
    }
}

/// A register-level model of one ADS112C04: registers, commands and a settable input voltage.
#[derive(Debug, Clone, Default)]
pub struct SimAdc {
    /// Registers 0..3.
    pub regs: [u8; 4],
    /// Input voltage in millivolts (what the next conversion measures).
    pub input_mv: f32,
    /// Whether conversions have been started.
    pub running: bool,
    /// Powered down.
    pub powered_down: bool,
}

impl SimAdc {
    fn code(&self) -> i16 {
        let gain = (1u32 << ((self.regs[0] >> 1) & 7)) as f32;
        let vref_mv = match (self.regs[1] >> 1) & 3 {
            0 => 2048.0,
            _ => 3300.0, // external / supply references are modelled as 3.3 V
        };
        (self.input_mv * gain / vref_mv * 32768.0).round().clamp(-32768.0, 32767.0) as i16
    }
}

/// A register-level model of one LTC2605: input and DAC registers and power state.
#[derive(Debug, Clone, Default)]
pub struct SimDac {
    /// Input registers A..H.
    pub input: [u16; 8],
    /// DAC (output) registers A..H.
    pub output: [u16; 8],
    /// Powered-down channels.
    pub powered_down: [bool; 8],
}

/// A simulated bus with ADS112C04 and LTC2605 devices at their addresses. Any other address
/// does not acknowledge; `fail_next` makes the next transaction fail with a given error.
#[derive(Debug, Clone, Default)]
pub struct SimBus {
    /// ADCs by address.
    pub adcs: HashMap<u8, SimAdc>,
    /// DACs by address.
    pub dacs: HashMap<u8, SimDac>,
    /// Fail the next transaction with this error kind.
    pub fail_next: Option<ErrorKind>,
    /// Transactions seen.
    pub transactions: usize,
}

impl SimBus {
    fn handle(&mut self, address: u8, ops: &mut [Operation<'_>]) -> Result<(), SimBusError> {
        self.transactions += 1;
        if let Some(kind) = self.fail_next.take() {
            return Err(SimBusError(kind));
        }
        let nack = SimBusError(ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address));
        if let Some(adc) = self.adcs.get_mut(&address) {
            let mut last_cmd = None;
            for op in ops.iter_mut() {
                match op {
                    Operation::Write(bytes) => {
                        let Some(&cmd) = bytes.first() else { continue };
                        last_cmd = Some(cmd);
                        match cmd {
                            0x06 | 0x07 => *adc = SimAdc { input_mv: adc.input_mv, ..SimAdc::default() },
                            0x08 | 0x09 => {
                                adc.running = true;
                                adc.powered_down = false;
                            }
                            0x02 | 0x03 => adc.powered_down = true,
                            c if c & 0xF0 == 0x40 => {
                                let v = bytes.get(1).copied().ok_or(SimBusError(ErrorKind::Bus))?;
                                adc.regs[((c >> 2) & 3) as usize] = v;
                            }
                            _ => {}
                        }
                    }
                    Operation::Read(buf) => match last_cmd {
                        Some(c) if c & 0xF0 == 0x20 => {
                            let r = ((c >> 2) & 3) as usize;
                            let mut v = adc.regs[r];
                            if r == 2 && adc.running && !adc.powered_down {
                                v |= 0x80; // a conversion is always ready in the model
                            }
                            buf.iter_mut().for_each(|b| *b = v);
                        }
                        Some(c) if c & 0xF0 == 0x10 => {
                            let [hi, lo] = adc.code().to_be_bytes();
                            if let Some(b) = buf.get_mut(0) {
                                *b = hi;
                            }
                            if let Some(b) = buf.get_mut(1) {
                                *b = lo;
                            }
                        }
                        _ => return Err(SimBusError(ErrorKind::Bus)),
                    },
                }
            }
            return Ok(());
        }
        if let Some(dac) = self.dacs.get_mut(&address) {
            for op in ops.iter_mut() {
                let Operation::Write(bytes) = op else { return Err(nack) };
                if bytes.len() != 3 {
                    return Err(SimBusError(ErrorKind::NoAcknowledge(NoAcknowledgeSource::Data)));
                }
                let (cmd, ch) = (bytes[0] >> 4, bytes[0] & 0x0F);
                let code = u16::from_be_bytes([bytes[1], bytes[2]]);
                let chans = match ch {
                    0xF => 0..8,
                    c if c < 8 => c as usize..c as usize + 1,
                    _ => 0..0,
                };
                for c in chans {
                    match cmd {
                        0x0 => dac.input[c] = code,
                        0x1 => {
                            dac.output[c] = dac.input[c];
                            dac.powered_down[c] = false;
                        }
                        0x2 => dac.input[c] = code,
                        0x3 => {
                            dac.input[c] = code;
                            dac.output[c] = code;
                            dac.powered_down[c] = false;
                        }
                        0x4 => dac.powered_down[c] = true,
                        _ => {}
                    }
                }
                if cmd == 0x2 {
                    dac.output = dac.input;
                    dac.powered_down = [false; 8];
                }
            }
            return Ok(());
        }
        Err(nack)
    }
}

impl ErrorType for SimBus {
    type Error = SimBusError;
}

impl I2c for SimBus {
    fn transaction(&mut self, address: u8, operations: &mut [Operation<'_>]) -> Result<(), Self::Error> {
        self.handle(address, operations)
    }
}

/// How a simulated hand is wired to the chip models of a [`SimBus`]: which DAC output drives
/// each finger's actuator and which ADC reads its flex sensor, with the voltages in between.
#[derive(Debug, Clone, PartialEq)]
pub struct SimWiring {
    /// The LTC2605's address.
    pub dac_address: u8,
    /// The DAC channel (0 = A .. 7 = H) of each finger, thumb..little.
    pub dac_channels: [usize; 5],
    /// The DAC's reference, volts (code 65535 = this).
    pub vref_volts: f32,
    /// Actuator input for a full stroke, volts: the stroke saturates there.
    pub full_scale_volts: f32,
    /// Each finger's flex-sensor ADC address.
    pub flex_addresses: [u8; 5],
    /// Flex-sensor voltage with the finger relaxed, mV.
    pub relaxed_mv: [f32; 5],
    /// Flex-sensor voltage with the finger fully flexed, mV.
    pub contracted_mv: [f32; 5],
}

/// A [`SimHand`]'s physics between the DAC outputs and the flex-sensor inputs of a simulated
/// bus: the actuators follow the DAC, the ADC inputs report where the fingers are. With
/// [`I2cHand`](crate::boards::I2cHand) on the same bus this is the whole I2C hand without
/// hardware (the daemon's `hal.bus = "sim"` and the `Hand` conformance suite both use it).
#[derive(Debug, Clone)]
pub struct WiredHand {
    physics: SimHand,
    wiring: SimWiring,
}

impl WiredHand {
    /// `physics` moved by the wiring's DAC outputs.
    pub fn new(wiring: SimWiring, physics: SimHand) -> Self {
        WiredHand { physics, wiring }
    }

    /// A bus with the wiring's chips (an LTC2605, five ADS112C04s reading relaxed fingers).
    pub fn bus(&self) -> SimBus {
        let mut bus = SimBus::default();
        bus.dacs.insert(self.wiring.dac_address, SimDac::default());
        for (a, mv) in self.wiring.flex_addresses.iter().zip(self.wiring.relaxed_mv) {
            bus.adcs.insert(*a, SimAdc { input_mv: mv, ..SimAdc::default() });
        }
        bus
    }

    /// Lets `dt` pass: the actuators follow the DAC outputs now on `bus`, and the flex-sensor
    /// inputs on `bus` report the positions reached.
    pub fn step(&mut self, bus: &mut SimBus, dt: Duration) {
        let w = &self.wiring;
        let out = bus.dacs.get(&w.dac_address).map(|d| d.output).unwrap_or_default();
        let mut target = [0.0f32; 5];
        for (t, &ch) in target.iter_mut().zip(&w.dac_channels) {
            let volts = f32::from(out[ch.min(7)]) / 65535.0 * w.vref_volts;
            *t = (volts / w.full_scale_volts).clamp(0.0, 1.0);
        }
        let _ = self.physics.set_command(&target);
        self.physics.advance(dt);
        let pos = self.physics.true_positions();
        for (i, a) in w.flex_addresses.iter().enumerate() {
            if let Some(adc) = bus.adcs.get_mut(a) {
                adc.input_mv = w.relaxed_mv[i] + pos[i] * (w.contracted_mv[i] - w.relaxed_mv[i]);
            }
        }
    }
}
