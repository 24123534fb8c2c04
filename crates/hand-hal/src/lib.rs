//! # hand-hal
//!
//! The boundary to a person's hand: `no_std` drivers for the paper's TI ADS112C04 ADC and
//! Analog Devices LTC2605 DAC on `embedded-hal` 1.0, the three boards built from them, the
//! [`Hand`] trait with an I2C implementation and a simulated one, and the safety stage
//! (limiter, safe state, watchdog).
//!
//! ```
//! use hand_hal::{Hand, sim::{SimHand, SimHandConfig}};
//! use std::time::Duration;
//!
//! let mut hand = SimHand::new(SimHandConfig::default());
//! hand.set_command(&[0.0, 1.0, 1.0, 0.0, 0.0])?; // Index-Middle
//! hand.advance(Duration::from_millis(600));
//! let mut pos = [0.0; 5];
//! hand.read_positions(&mut pos)?;
//! assert!(pos[1] > 0.9 && pos[0] < 0.1);
//! assert!(hand.set_command(&[0.0, 1.5, 0.0, 0.0, 0.0]).is_err()); // refused, not clamped
//! # Ok::<(), hand_hal::sim::SimHandError>(())
//! ```
//!
//! Without the default `std` feature only [`drivers`] is compiled (`no_std`).

#![cfg_attr(not(feature = "std"), no_std)]
#![warn(missing_docs)]

pub mod drivers;

#[cfg(feature = "std")]
pub mod boards;
#[cfg(feature = "std")]
mod hand;
#[cfg(all(feature = "std", feature = "linux"))]
pub mod linux;
#[cfg(feature = "std")]
pub mod safety;
#[cfg(feature = "std")]
pub mod sim;

#[cfg(feature = "std")]
pub use hand::{first_out_of_range, Fingers, Hand};
