//! # py-bindings
//!
//! Python bindings (pyo3) for the emg-hand engine.
//!
//! **Not built yet.** This crate is a placeholder in the workspace layout; it exports nothing
//! and claims nothing. See ARCHITECTURE.md for what it will hold and which issue builds it.
