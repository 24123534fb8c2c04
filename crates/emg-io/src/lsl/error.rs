//! What can go wrong with LSL, naming the stream and both figures of a mismatch.

use std::sync::Arc;

use super::ffi::LIBLSL_ENV;

/// What can go wrong with LSL. Errors name the stream and, for a mismatch, both figures.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LslError {
    /// No liblsl could be loaded.
    #[error("liblsl not found; tried {tried}. Set lsl.library in the configuration or {LIBLSL_ENV} to a liblsl.so (`pip install pylsl==1.18.6` ships one in site-packages/pylsl/lib/liblsl.so)")]
    LibraryNotFound {
        /// Each place tried, with why it failed.
        tried: String,
    },
    /// The library lacks a function of the C API.
    #[error("{library}: not a usable liblsl: symbol {symbol} missing ({reason})")]
    Symbol {
        /// The library.
        library: String,
        /// The function.
        symbol: &'static str,
        /// dlsym's words.
        reason: String,
    },
    /// A text given to LSL holds a NUL byte or a quote.
    #[error("LSL {what}: {value:?} cannot be passed to liblsl (NUL byte or quote)")]
    BadText {
        /// Which text.
        what: &'static str,
        /// The text.
        value: String,
    },
    /// No stream matched within the timeout.
    #[error("no LSL stream with {query} found within {timeout_s} s (is the outlet running, on this network?)")]
    NotFound {
        /// What was asked for.
        query: String,
        /// Seconds waited.
        timeout_s: f64,
    },
    /// More than one stream matched: which one is read would depend on which answered first.
    #[error(
        "LSL streams with {query}: {count} answer ({streams}); the daemon would read whichever answered first, so it reads none: name one by source.lsl.source_id (or a name or type only it has)"
    )]
    Ambiguous {
        /// What was asked for.
        query: String,
        /// How many distinct streams answered.
        count: usize,
        /// Each, with its source id and host.
        streams: String,
    },
    /// The stream's channel count is not the model's.
    #[error("LSL stream {stream} has {found} channels, the model expects {expected}")]
    ChannelCount {
        /// The stream.
        stream: String,
        /// The stream's count.
        found: i64,
        /// The model's.
        expected: usize,
    },
    /// The stream's nominal rate is not the model's.
    #[error("LSL stream {stream} has a nominal rate of {found} samples/s, the model expects {expected}")]
    SampleRate {
        /// The stream.
        stream: String,
        /// The stream's nominal rate (0 = irregular).
        found: f64,
        /// The model's.
        expected: f64,
    },
    /// The stream's samples are not numbers in a physical unit.
    #[error("LSL stream {stream} sends {found} samples, the daemon needs float32 or double64 (EMG in a physical unit)")]
    Format {
        /// The stream.
        stream: String,
        /// The channel format's name.
        found: &'static str,
    },
    /// liblsl refused an operation.
    #[error("LSL stream {stream}: {what} failed (liblsl error {code})")]
    Call {
        /// The stream (or outlet).
        stream: String,
        /// What was done.
        what: &'static str,
        /// liblsl's error code.
        code: i32,
    },
    /// The outlet went away and could not be recovered yet (transient: reads go on trying).
    #[error("LSL stream {stream} lost; reconnecting")]
    Lost {
        /// The stream.
        stream: String,
    },
    /// No sample arrived for a while (transient: reads go on, and the daemon's watchdog has put
    /// the hand in its safe state already). Reported by every read until samples flow again.
    #[error("LSL stream {stream}: no samples for {silent_s:.1} s (has the outlet stopped?)")]
    Stalled {
        /// The stream.
        stream: Arc<str>,
        /// Seconds since the last sample.
        silent_s: f64,
    },
    /// The stream's rate, measured from its timestamps, is off the nominal rate (transient).
    #[error("LSL stream {stream}: measured rate {measured:.1} samples/s over {span_s:.0} s differs from its nominal {nominal} by more than {max_error_pct} %")]
    RateDrift {
        /// The stream.
        stream: String,
        /// Nominal rate.
        nominal: f64,
        /// Measured.
        measured: f64,
        /// Over this span, s.
        span_s: f64,
        /// The tolerance, percent.
        max_error_pct: f64,
    },
}

impl LslError {
    /// Whether reading can go on (the stream may come back, or nothing was lost).
    pub fn is_transient(&self) -> bool {
        matches!(self, LslError::Lost { .. } | LslError::Stalled { .. } | LslError::RateDrift { .. } | LslError::Call { what: "pulling samples", .. })
    }
}
