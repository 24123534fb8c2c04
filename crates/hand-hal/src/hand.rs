//! The one hardware boundary the daemon talks to.

/// Five finger commands and positions, in [0, 1]: thumb, index, middle, ring, little.
pub type Fingers = [f32; 5];

/// A hand: something that takes finger commands and reports finger positions. Implemented by
/// [`crate::sim::SimHand`] and by [`crate::boards::I2cHand`]; `tests/hand_conformance.rs` runs
/// one suite against both.
pub trait Hand {
    /// What can go wrong (bus errors, sensor dropout, a refused command).
    type Error: std::error::Error + Send + Sync + 'static;

    /// Drives the fingers toward `command`. Every value must be in [0, 1]; anything else is
    /// refused with an error and nothing is sent (the [`crate::safety::Limiter`] clamps before).
    fn set_command(&mut self, command: &Fingers) -> Result<(), Self::Error>;

    /// Reads the finger positions into `out`, each in [0, 1].
    fn read_positions(&mut self, out: &mut Fingers) -> Result<(), Self::Error>;

    /// Lets `dt` pass for a hand whose time is simulated (its fingers move toward the command);
    /// a real hand moves on its own and does nothing here (the default).
    fn advance(&mut self, _dt: core::time::Duration) {}

    /// Relaxes every finger (command 0); used for the safe state.
    fn relax(&mut self) -> Result<(), Self::Error> {
        self.set_command(&[0.0; 5])
    }
}

/// Index of the first command outside [0, 1] (or NaN), if any.
pub fn first_out_of_range(command: &Fingers) -> Option<(usize, f32)> {
    command.iter().copied().enumerate().find(|(_, v)| !(0.0..=1.0).contains(v))
}
