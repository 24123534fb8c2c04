//! # emg-io
//!
//! Where EMG samples come from and where they go: the [`Source`] trait and its
//! implementations (the [`sim::Simulator`], CSV files, recorded MCAP sessions), the
//! [`Windower`] that hands out the CNN's windows in place, and MCAP recording and replay.
//!
//! ```
//! use emg_io::{sim::{Simulator, SimConfig, Schedule}, Source, Windower, WindowConfig};
//!
//! let cfg = SimConfig { schedule: Schedule::Paper { reps: 1, hold_s: 0.5, rest_s: 0.0 }, ..SimConfig::default() };
//! let mut sim = Simulator::new(cfg)?;
//! let mut win = Windower::new(WindowConfig { window: 200, hop: 200, decimate: 1 }, 8)?;
//! let (mut frames, mut labels) = (vec![0.0f32; 20 * 8], vec![None; 20]);
//! let mut windows = 0;
//! while let Some(chunk) = sim.read(&mut frames, &mut labels)? {
//!     for i in 0..chunk.frames {
//!         if let Some(w) = win.push(chunk.first_seq + i as u64, &frames[i * 8..(i + 1) * 8])? {
//!             assert_eq!(w.data.len(), 200 * 8); // a [200, 8] channels-last window, in place
//!             windows += 1;
//!         }
//!     }
//! }
//! assert_eq!(windows, 15 * 1000 / 200); // 15 gestures x 0.5 s at 2 kHz, 100 ms windows
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! ## The simulator
//!
//! Eight electrodes evenly spaced around the forearm (any count works) see 18 finger and wrist
//! muscles / compartments placed around the circumference from forearm anatomy (the superficial
//! and deep finger flexors with per-finger compartments, the long thumb flexor, the thumb's
//! abductor and extensors, the finger extensors, and the wrist flexors). Each muscle's signal is
//! Gaussian noise band-limited to 20-450 Hz (4th-order high- and low-pass) with a per-muscle
//! spectral roll-off between 110 and 260 Hz, amplitude-modulated by its activation. Activation
//! follows the gesture: the flexors of the flexed fingers, weaker co-activation of neighbouring
//! compartments (finger enslaving), extensors holding the other fingers straight, and wrist
//! co-contraction in a full hand close, reached through about 120 ms onset / offset ramps and
//! fluctuating by about 15 % (2 Hz). The skin carries each muscle's signal to the electrodes with
//! a Gaussian spatial spread (20-30 degrees, wider for deep muscles, attenuated by depth).
//! On top come baseline noise (3-12 uV), 50/60 Hz mains pick-up (4-30 uV), per-electrode gain,
//! optional motion artefacts (0.5-3 mV bumps of 50-300 ms on 1-3 neighbouring electrodes) and
//! electrode lift-off (flat or railed), clipped at the amplifier rail (5 mV).
//!
//! A subject seed draws the person: armband rotation (+-30 degrees by default, electrodes are 45
//! degrees apart), muscle positions (+-8 degrees), depth and spread, strength (maximum
//! amplitude around 0.6 mV, log-normal), the person's own activation strategy for every gesture
//! (log-normal factor per muscle and gesture) and spectral roll-off. A session seed draws the
//! sitting: a small re-placement (4 degrees), contact gains, noise and mains levels.
//!
//! The numbers are chosen to match the usual textbook ranges of surface EMG (amplitudes up to a
//! few mV, most power between 20 and 450 Hz with the median frequency near 100 Hz; the paper's
//! own statement that sEMG peaks around 5 mV and needs 2 kHz sampling; and its Fig. 11). It is
//! a model, not a recording: its purpose is a classifier that must learn spatial patterns that
//! differ across people, not physiological fidelity.

#![warn(missing_docs)]

pub mod binary;
pub mod csv;
pub mod csv_import;
#[cfg(feature = "i2c")]
pub mod i2c;
pub mod index_rule;
#[cfg(feature = "lsl")]
pub mod lsl;
pub mod mcap_io;
pub mod memory;
pub mod pacing;
pub mod session_desc;
pub mod session_write;
pub mod sim;
mod stream;
pub mod units;
mod window;

pub use stream::{Chunk, Continuity, Label, SequenceCheck, Source, StreamInfo};
pub use window::{Window, WindowConfig, WindowError, Windower};
