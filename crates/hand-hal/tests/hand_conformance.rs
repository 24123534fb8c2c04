//! One test suite for the `Hand` trait, run against the simulated hand and against the I2C hand
//! (real drivers and boards over a simulated bus of ADS112C04 and LTC2605 models).

// A test fails by panicking: unwrap, expect and panic are its asserts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::Duration;

use hand_hal::boards::{ActuatorBoard, AdcChannel, FlexCalibration, I2cHand, PositionBoard};
use hand_hal::drivers::ads112c04::{Config, Gain, Mux};
use hand_hal::sim::{Faults, SimBus, SimHand, SimHandConfig, SimWiring, WiredHand};
use hand_hal::Hand;

/// What every hand must do. `settle` lets the hand's physics catch up with a command (time for
/// the simulated actuators, directly or through the chip models of the bus).
fn conformance<H: Hand>(hand: &mut H, settle: &mut dyn FnMut(&mut H)) {
    let mut pos = [0.0f32; 5];
    // Positions are always in [0, 1].
    hand.read_positions(&mut pos).unwrap();
    assert!(pos.iter().all(|p| (0.0..=1.0).contains(p)), "{pos:?}");
    // A valid command moves the fingers there.
    hand.set_command(&[1.0, 0.0, 1.0, 0.0, 0.5]).unwrap();
    settle(hand);
    hand.read_positions(&mut pos).unwrap();
    for (p, want) in pos.iter().zip([1.0, 0.0, 1.0, 0.0, 0.5]) {
        assert!((p - want).abs() < 0.05, "positions {pos:?}");
    }
    // Out-of-range or NaN commands are refused, not clamped, and change nothing.
    for bad in [[1.5, 0.0, 0.0, 0.0, 0.0], [0.0, -0.1, 0.0, 0.0, 0.0], [0.0, 0.0, f32::NAN, 0.0, 0.0]] {
        assert!(hand.set_command(&bad).is_err(), "{bad:?} accepted");
    }
    settle(hand);
    hand.read_positions(&mut pos).unwrap();
    assert!((pos[0] - 1.0).abs() < 0.05, "a refused command moved the hand: {pos:?}");
    // Relax goes to all zeros.
    hand.relax().unwrap();
    settle(hand);
    hand.read_positions(&mut pos).unwrap();
    assert!(pos.iter().all(|p| *p < 0.05), "{pos:?}");
}

#[test]
fn sim_hand_conforms() {
    let mut hand = SimHand::new(SimHandConfig::default());
    conformance(&mut hand, &mut |h: &mut SimHand| h.advance(Duration::from_secs(1)));
}

const FLEX: [u8; 5] = [0x48, 0x49, 0x4A, 0x4B, 0x4C];
const RELAXED_MV: f32 = 200.0;
const CONTRACTED_MV: f32 = 1800.0;

fn wiring() -> SimWiring {
    SimWiring { dac_address: 0x10, dac_channels: [0, 1, 2, 3, 4], vref_volts: 4.0, full_scale_volts: 4.0, flex_addresses: FLEX, relaxed_mv: [RELAXED_MV; 5], contracted_mv: [CONTRACTED_MV; 5] }
}

/// The paper's boards on a simulated bus, with the simulated hand wired between the DAC
/// outputs and the flex-sensor inputs (the same model the daemon's `hal.bus = "sim"` runs).
fn i2c_hand() -> (I2cHand<SimBus>, WiredHand) {
    let wired = WiredHand::new(wiring(), SimHand::new(SimHandConfig { sensor_noise: 0.0, ..SimHandConfig::default() }));
    let ch = |address| AdcChannel { address, config: Config::emg_2000sps(Mux::Ain0Avss, Gain::G1) };
    let positions = PositionBoard::new(FLEX.map(ch), [FlexCalibration { relaxed_mv: RELAXED_MV, contracted_mv: CONTRACTED_MV }; 5], 0.05).unwrap();
    (I2cHand::new(wired.bus(), "sim-i2c", ActuatorBoard::paper(), positions).unwrap(), wired)
}

/// The physics catch up with the command: a simulated second of actuator motion.
fn settle_bus(h: &mut I2cHand<SimBus>, wired: &mut WiredHand) {
    for _ in 0..1000 {
        wired.step(h.bus_mut(), Duration::from_millis(1));
    }
}

#[test]
fn i2c_hand_conforms() {
    let (mut hand, mut wired) = i2c_hand();
    conformance(&mut hand, &mut |h: &mut I2cHand<SimBus>| settle_bus(h, &mut wired));
}

#[test]
fn i2c_hand_moves_all_fingers_in_one_update_and_reports_bus_errors() {
    let (mut hand, _) = i2c_hand();
    let before = hand.bus_mut().transactions;
    hand.set_command(&[0.25; 5]).unwrap();
    // Five input-register writes and one update-all.
    assert_eq!(hand.bus_mut().transactions - before, 6);
    assert_eq!(hand.bus_mut().dacs[&0x10].output[..5], [16384; 5]);
    hand.bus_mut().fail_next = Some(embedded_hal::i2c::ErrorKind::ArbitrationLoss);
    let e = hand.set_command(&[0.5; 5]).unwrap_err().to_string();
    assert!(e.starts_with("sim-i2c: LTC2605 I2C device 0x10: DAC command 0x0 channel 0x0: ArbitrationLoss"), "{e}");
    // A missing flex ADC: no acknowledge, named by bus and address.
    hand.bus_mut().adcs.remove(&0x4A);
    let e = hand.read_positions(&mut [0.0; 5]).unwrap_err().to_string();
    assert!(e.starts_with("sim-i2c: ADS112C04: I2C device 0x4a: reading register 0x02: NoAcknowledgeAddress"), "{e}");
}

#[test]
fn flex_sensor_far_outside_calibration_is_a_fault() {
    let (mut hand, _) = i2c_hand();
    hand.bus_mut().adcs.get_mut(&0x49).unwrap().input_mv = 2047.0; // shorted high
    let e = hand.read_positions(&mut [0.0; 5]).unwrap_err().to_string();
    assert!(e.contains("finger 1 flex sensor reads"), "{e}");
}

#[test]
fn sim_hand_faults() {
    let mut hand = SimHand::new(SimHandConfig::default());
    hand.set_faults(Faults { stuck_finger: Some(2), ..Faults::default() });
    hand.set_command(&[1.0; 5]).unwrap();
    hand.advance(Duration::from_secs(1));
    let p = hand.true_positions();
    assert!(p[2] == 0.0 && p[0] > 0.95, "{p:?}");
    hand.set_faults(Faults { sensor_dropout: true, ..Faults::default() });
    assert!(hand.read_positions(&mut [0.0; 5]).is_err());
    hand.set_faults(Faults { i2c_error_rate: 0.3, ..Faults::default() });
    let errors = (0..1000).filter(|_| hand.set_command(&[0.5; 5]).is_err()).count();
    assert!((200..400).contains(&errors), "{errors} errors at rate 0.3");
}

#[test]
fn second_order_dynamics_settle() {
    let mut hand = SimHand::new(SimHandConfig { dynamics: hand_hal::sim::Dynamics::SecondOrder { omega: 30.0, zeta: 0.8 }, ..SimHandConfig::default() });
    hand.set_command(&[0.6; 5]).unwrap();
    hand.advance(Duration::from_secs(2));
    assert!(hand.true_positions().iter().all(|p| (p - 0.6).abs() < 0.01));
}
