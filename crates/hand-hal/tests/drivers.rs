//! Exact I2C transactions of every datasheet command, on `embedded-hal-mock`, plus bus errors
//! turned into typed errors. Each expectation list is what the datasheet prescribes; `.done()`
//! checks nothing else was sent.

use embedded_hal::i2c::{ErrorKind, NoAcknowledgeSource};
use embedded_hal_mock::eh1::i2c::{Mock, Transaction as T};
use hand_hal::drivers::ads112c04::{self, AddrPin, Ads112c04, Config, ConversionMode, DataRate, Gain, Mux, OperatingMode, Reference};
use hand_hal::drivers::ltc2605::{self, Channel, Ltc2605, Tri, VoltageRange};
use hand_hal::drivers::{BusFault, Op};

const ADC: u8 = 0x40;
const DAC: u8 = 0x10;

#[test]
fn ads112c04_addresses_from_pins() {
    assert_eq!(ads112c04::address(AddrPin::Dgnd, AddrPin::Dgnd), 0x40);
    assert_eq!(ads112c04::address(AddrPin::Dgnd, AddrPin::Dvdd), 0x41);
    assert_eq!(ads112c04::address(AddrPin::Dvdd, AddrPin::Sda), 0x46);
    assert_eq!(ads112c04::address(AddrPin::Scl, AddrPin::Scl), 0x4F);
}

#[test]
fn ads112c04_single_byte_commands() {
    let mut bus = Mock::new(&[T::write(ADC, vec![0x06]), T::write(ADC, vec![0x08]), T::write(ADC, vec![0x02])]);
    let mut adc = Ads112c04::new(bus.clone(), ADC);
    adc.reset().unwrap(); // RESET 0000 011x
    adc.start().unwrap(); // START/SYNC 0000 100x
    adc.power_down().unwrap(); // POWERDOWN 0000 001x
    adc.release();
    bus.done();
}

#[test]
fn ads112c04_rreg_wreg_and_rdata() {
    let mut bus = Mock::new(&[
        T::write(ADC, vec![0x44, 0xD8]),                  // WREG reg 1: 0100 01xx, data
        T::write_read(ADC, vec![0x28], vec![0x80]),       // RREG reg 2: 0010 10xx -> DRDY set
        T::write_read(ADC, vec![0x10], vec![0x7F, 0xFF]), // RDATA: MSB first
        T::write_read(ADC, vec![0x10], vec![0x80, 0x00]),
    ]);
    let mut adc = Ads112c04::new(bus.clone(), ADC);
    adc.write_register(1, 0xD8).unwrap();
    assert!(adc.data_ready().unwrap());
    assert_eq!(adc.read_raw().unwrap(), 32767);
    assert_eq!(adc.read_raw().unwrap(), -32768);
    adc.release();
    bus.done();
}

#[test]
#[allow(clippy::unusual_byte_groupings)] // the digits are grouped by register field
fn ads112c04_configuration_bits_for_2000_sps() {
    // AIN0-AIN1, gain 1, PGA on; DR 110 | turbo | continuous | internal reference.
    let cfg = Config::emg_2000sps(Mux::Ain0Ain1, Gain::G1);
    assert_eq!(cfg.reg0(), 0b0000_000_0);
    assert_eq!(cfg.reg1(), 0b110_1_1_00_0);
    assert_eq!(cfg.samples_per_second(), 2000);
    let normal = Config { mode: OperatingMode::Normal, ..cfg };
    assert_eq!(normal.samples_per_second(), 1000);
    let slow = Config { data_rate: DataRate::Dr0, conversion: ConversionMode::SingleShot, ..normal };
    assert_eq!((slow.samples_per_second(), slow.reg1()), (20, 0x00));
    // AIN2-AVSS single-ended must bypass the PGA; gain 4; external reference.
    let se = Config { mux: Mux::Ain2Avss, gain: Gain::G4, pga_bypass: true, reference: Reference::External(3.3), ..cfg };
    assert_eq!(se.reg0(), 0b1010_010_1);
    assert_eq!(se.reg1() & 0b110, 0b010);
    assert!(Config { pga_bypass: false, ..se }.validate().is_err());
    assert!(Config { gain: Gain::G8, ..se }.validate().is_err());
    assert!(Config { reference: Reference::External(f32::NAN), ..se }.validate().is_err());
    // Full scale: +-VREF / gain.
    assert!((cfg.code_to_millivolts(16384) - 1024.0).abs() < 1e-3);
    let g128 = Config { gain: Gain::G128, ..cfg };
    assert!((g128.code_to_millivolts(-32768) + 16.0).abs() < 1e-4);
}

#[test]
fn ads112c04_configure_writes_then_verifies() {
    let cfg = Config::emg_2000sps(Mux::Ain1Ain0, Gain::G2);
    let mut bus = Mock::new(&[
        T::write(ADC, vec![0x40, cfg.reg0()]),
        T::write(ADC, vec![0x44, cfg.reg1()]),
        T::write_read(ADC, vec![0x20], vec![cfg.reg0()]),
        T::write_read(ADC, vec![0x24], vec![0x00]), // register 1 did not take
    ]);
    let mut adc = Ads112c04::new(bus.clone(), ADC);
    let e = adc.configure(&cfg).unwrap_err();
    assert_eq!(e, ads112c04::Error::Verify { address: ADC, register: 1, wrote: cfg.reg1(), read: 0 });
    assert_eq!(e.to_string(), "ADS112C04 0x40: register 1 reads back 0x00, wrote 0xd8");
    adc.release();
    bus.done();
}

#[test]
fn ads112c04_polling_gives_up_and_pin_waits() {
    let mut bus = Mock::new(&[T::write_read(ADC, vec![0x28], vec![0x00]), T::write_read(ADC, vec![0x28], vec![0x00])]);
    let mut adc = Ads112c04::new(bus.clone(), ADC);
    assert_eq!(adc.wait_ready_polling(2), Err(ads112c04::Error::NotReady { address: ADC }));
    adc.release();
    bus.done();

    use embedded_hal_mock::eh1::digital::{Mock as Pin, State, Transaction as P};
    let mut pin = Pin::new(&[P::get(State::High), P::get(State::Low)]);
    let mut bus = Mock::new(&[]);
    let mut adc = Ads112c04::new(bus.clone(), ADC);
    adc.wait_ready_pin(&mut pin, 5).unwrap();
    adc.release();
    bus.done();
    pin.done();
}

#[test]
fn bus_errors_are_typed_and_name_address_and_operation() {
    let nack = ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address);
    let mut bus = Mock::new(&[
        T::write(ADC, vec![0x06]).with_error(nack),
        T::write_read(ADC, vec![0x24], vec![0]).with_error(ErrorKind::ArbitrationLoss),
        T::write(DAC, vec![0x37, 0x12, 0x34]).with_error(ErrorKind::NoAcknowledge(NoAcknowledgeSource::Data)),
    ]);
    let mut adc = Ads112c04::new(bus.clone(), ADC);
    match adc.reset().unwrap_err() {
        ads112c04::Error::Bus(b) => {
            assert_eq!((b.address, b.op, b.fault), (ADC, Op::Command(0x06), BusFault::NoAcknowledgeAddress));
            assert!(b.to_string().starts_with("I2C device 0x40: command 0x06: NoAcknowledgeAddress"), "{b}");
        }
        other => panic!("{other:?}"),
    }
    match adc.read_register(1).unwrap_err() {
        ads112c04::Error::Bus(b) => {
            assert_eq!((b.op, b.fault), (Op::ReadRegister(1), BusFault::ArbitrationLoss));
            assert!(b.to_string().contains("reading register 0x01"), "{b}");
        }
        other => panic!("{other:?}"),
    }
    adc.release();
    let mut dac = Ltc2605::new(bus.clone(), DAC);
    let e = dac.write_and_update(Channel::H, 0x1234).unwrap_err();
    assert_eq!((e.address, e.fault), (DAC, BusFault::NoAcknowledgeData));
    dac.release();
    bus.done();
}

#[test]
fn ltc2605_addresses_from_pins() {
    assert_eq!(ltc2605::address(Tri::Gnd, Tri::Gnd, Tri::Gnd), 0x10);
    assert_eq!(ltc2605::address(Tri::Gnd, Tri::Float, Tri::Gnd), 0x13);
    assert_eq!(ltc2605::address(Tri::Gnd, Tri::Float, Tri::Float), 0x20);
    assert_eq!(ltc2605::address(Tri::Float, Tri::Float, Tri::Gnd), 0x40);
    assert_eq!(ltc2605::address(Tri::Vcc, Tri::Gnd, Tri::Vcc), 0x60);
    assert_eq!(ltc2605::address(Tri::Vcc, Tri::Vcc, Tri::Vcc), 0x72);
    assert_eq!(ltc2605::GLOBAL_ADDRESS, 0x73);
    // All 27 pin states give distinct addresses.
    let all = [Tri::Gnd, Tri::Float, Tri::Vcc];
    let mut seen = Vec::new();
    for a in all {
        for b in all {
            for c in all {
                seen.push(ltc2605::address(a, b, c));
            }
        }
    }
    seen.sort();
    seen.dedup();
    assert_eq!(seen.len(), 27);
}

#[test]
fn ltc2605_every_command_as_three_bytes() {
    let mut bus = Mock::new(&[
        T::write(DAC, vec![0x00, 0xAB, 0xCD]), // 0000 write input A
        T::write(DAC, vec![0x11, 0x00, 0x00]), // 0001 update B
        T::write(DAC, vec![0x22, 0xFF, 0xFF]), // 0010 write input C, update all
        T::write(DAC, vec![0x37, 0x80, 0x00]), // 0011 write and update H
        T::write(DAC, vec![0x4F, 0x00, 0x00]), // 0100 power down all
        T::write(DAC, vec![0xFF, 0x00, 0x00]), // 1111 no operation
    ]);
    let mut dac = Ltc2605::new(bus.clone(), DAC);
    dac.write(Channel::A, 0xABCD).unwrap();
    dac.update(Channel::B).unwrap();
    dac.write_update_all(Channel::C, 0xFFFF).unwrap();
    dac.write_and_update(Channel::H, 0x8000).unwrap();
    dac.power_down(Channel::All).unwrap();
    dac.no_op().unwrap();
    dac.release();
    bus.done();
}

#[test]
fn voltage_range_maps_commands_and_refuses_nonsense() {
    let r = VoltageRange::PAPER;
    assert_eq!(r.code(0.0), Ok(0));
    assert_eq!(r.code(1.0), Ok(65535));
    assert_eq!(r.code(0.5), Ok(32768));
    // A 1 V actuator on the 4 V hardware: a quarter of the codes (the paper's resolution drop).
    let one_volt = VoltageRange::new(4.0, 1.0).unwrap();
    assert_eq!(one_volt.code(1.0), Ok(16384));
    assert!((one_volt.volts(16384) - 1.0).abs() < 1e-3);
    assert!(r.code(1.01).is_err());
    assert!(r.code(-0.01).is_err());
    assert!(r.code(f32::NAN).is_err());
    assert!(VoltageRange::new(4.0, 5.0).is_err());
}
