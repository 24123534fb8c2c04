//! The emg-hand daemon.
//!
//! **Not built yet.** The real-time pipeline (simulated subject -> CNN -> voter -> look-up
//! table -> simulated hand, over iceoryx2) arrives with its own issue. Until then this binary
//! says so and exits with status 2 rather than pretending to run anything.

use std::process::ExitCode;

fn main() -> ExitCode {
    eprintln!(
        "emg-hand daemon {}: the real-time pipeline (--sim, --hal, record, replay) is not built yet.\n\
         What works today: the inference engine. Try `cargo bench -p emg-cnn` or see README.md.",
        env!("CARGO_PKG_VERSION")
    );
    ExitCode::from(2)
}
