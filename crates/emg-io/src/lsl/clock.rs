//! Sample times: the LSL time of the stream's samples on this machine, and the sender's clock model.

use std::sync::Mutex;

/// The LSL time (this machine's LSL clock) of the stream's samples, shared with outlets.
#[derive(Debug)]
pub struct ClockMap {
    rate: f64,
    /// (sequence number, its LSL time on this machine).
    anchor: Mutex<Option<(u64, f64)>>,
}

impl ClockMap {
    pub(super) fn new(rate: f64) -> Self {
        ClockMap { rate, anchor: Mutex::new(None) }
    }

    /// The LSL time (this machine's clock, seconds) of sample `seq`, once samples arrived.
    pub fn lsl_time(&self, seq: u64) -> Option<f64> {
        let (a_seq, a_t) = (*self.anchor.lock().ok()?)?;
        Some(a_t + (seq as f64 - a_seq as f64) / self.rate)
    }

    pub(super) fn set(&self, seq: u64, t: f64) {
        if let Ok(mut a) = self.anchor.lock() {
            *a = Some((seq, t));
        }
    }
}

/// The clock model in the sender's clock: sample `seq` is expected at `t + (seq - seq0) / rate`.
#[derive(Debug, Clone, Copy)]
pub(super) struct SenderClock {
    pub(super) seq: u64,
    pub(super) t: f64,
}
