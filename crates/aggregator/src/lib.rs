//! # aggregator
//!
//! Odd-sized FIFO voter, class-to-finger look-up table, FIFO-size calibration.
//!
//! **Not built yet.** This crate is a placeholder in the workspace layout; it exports nothing
//! and claims nothing. See ARCHITECTURE.md for what it will hold and which issue builds it.
