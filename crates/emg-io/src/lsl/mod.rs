//! Lab Streaming Layer (feature `lsl`): EMG from any LSL outlet as a [`Source`] ([`LslSource`]),
//! and LSL outlets for what the daemon decides ([`LslOutlet`]).
//!
//! liblsl is not linked: [`Lsl::load`] opens it at run time (`libloading`) from a configured
//! path, the `EMG_HAND_LIBLSL` environment variable, or the usual library names, so that
//! everything builds and runs without it. The C API (`lsl_c.h`) is declared here by hand; only
//! the functions below are used. A missing library is [`LslError::LibraryNotFound`], which says
//! where it looked and that `pip install pylsl==1.18.6` ships one.
//!
//! ## Time
//! LSL stamps each sample with the capture time on the sending machine's clock
//! (`lsl_local_clock` there); `lsl_time_correction` is the offset to this machine's. The daemon's
//! stream time base is the sample index at the nominal rate (as for every other source: sample
//! `seq` is at `seq / rate` seconds), so windows and sequence checks work unchanged. The remote
//! timestamps are used for what they are good for:
//! - **gaps**: a sample stamped more than `gap` later than the stream's clock model expects
//!   means samples are missing (an outlet that stopped and came back, an overflowing buffer):
//!   the sequence jumps by as many frames as the time says, and the pipeline sees a gap and
//!   resets, exactly as after a bus error. A jump backwards by more than `gap` (a clock reset,
//!   another machine took over the source id) is a discontinuity too (one frame), never bridged.
//! - **rate drift**: the clock model follows the stream's timestamps slowly (jitter averages
//!   out, a sender whose clock runs slightly fast or slow is followed without false gaps), and
//!   the rate measured over the stream is compared with the nominal one: beyond
//!   `max_rate_error` it is reported once ([`LslError::RateDrift`], transient: no sample lost).
//! - **the LSL time of every sample**, on this machine's LSL clock (remote + correction), in a
//!   shared [`ClockMap`]: outlets stamp each decision with the LSL time of the last EMG sample of
//!   its window, so a lab's recording lines the decisions up with the EMG.
//!
//! Hostile input is counted, never trusted: non-finite timestamps (taken as on time), NaN or
//! infinite samples (passed on: the daemon's signal check faults the window and the hand goes
//! safe), element counts that are not whole frames (truncated), a stream whose shape changes on
//! reconnection (refused, naming both figures).

mod clock;
mod error;
mod ffi;
mod outlet;
mod resolve;
mod source;
mod stats;

pub use clock::ClockMap;
pub use error::LslError;
pub use ffi::{Lsl, LIBLSL_ENV, USUAL_NAMES};
pub use outlet::{ChannelMeta, LslOutlet, OutletSpec};
pub use resolve::LslQuery;
pub use source::{LslSource, LslSourceConfig, MAX_READ_FRAMES};
pub use stats::LslStats;

#[cfg(test)]
mod tests;
