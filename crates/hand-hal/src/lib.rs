//! # hand-hal
//!
//! Hardware boundary: ADS112C04 / LTC2605 drivers on embedded-hal, and a simulated hand.
//!
//! **Not built yet.** This crate is a placeholder in the workspace layout; it exports nothing
//! and claims nothing. See ARCHITECTURE.md for what it will hold and which issue builds it.
