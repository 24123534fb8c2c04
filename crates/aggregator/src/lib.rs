//! # aggregator
//!
//! The post-processing of Jafarzadeh, Hussey & Tadesse (2019): a FIFO of the last n predicted
//! classes (n odd) and an aggregation unit that outputs the class seen more than n/2 times, else
//! the latest; a look-up table from class to five finger commands (Table VI); the calibration of
//! n from recorded streams; and the exact error model of the vote.
//!
//! ```
//! use aggregator::{FifoSize, FingerTable, Voter, VoteSource};
//!
//! let mut voter = Voter::new(FifoSize::PAPER, 15)?; // n = 5
//! let table = FingerTable::default();               // Table VI ("Hand Close" = all ones)
//! for predicted in [1, 1, 1, 6, 1] {
//!     let vote = voter.push(predicted)?;
//!     assert_eq!(vote.class, 1); // one stray "Thumb-Middle" window does not move the hand
//! }
//! let vote = voter.push(1)?;
//! assert_eq!(vote.source, VoteSource::Majority);
//! assert_eq!(table.command(vote.class).unwrap().values(), [0.0, 1.0, 0.0, 0.0, 0.0]); // Index
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! No dependency on other crates of this workspace.

#![warn(missing_docs)]

pub mod calibrate;
pub mod error_model;
pub mod table;
pub mod text_file;
pub mod voter;

pub use calibrate::{calibrate, Calibration, CalibrationError, Labelled, SizeReport};
pub use error_model::{exact_error, paper_error, Confusion, ConfusionError};
pub use table::{FingerCommand, FingerTable, Gesture, TableError, FINGERS, HAND_CLOSE};
pub use voter::{FifoSize, PushError, Rejection, Vote, VoteSource, Voter, VoterError};
