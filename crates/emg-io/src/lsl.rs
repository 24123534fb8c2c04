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

use std::ffi::{c_char, c_ulong, c_void, CStr, CString, OsString};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::stream::{Chunk, Label, Source, StreamInfo};

/// The environment variable naming a liblsl to load (after the configured path).
pub const LIBLSL_ENV: &str = "EMG_HAND_LIBLSL";

/// Library names tried when neither a path nor the environment variable is given.
pub const USUAL_NAMES: [&str; 2] = ["liblsl.so", "liblsl.so.2"];

/// Frames one read can deliver at most (buffers are sized for this once, at open).
pub const MAX_READ_FRAMES: usize = 1024;

const CFT_FLOAT32: i32 = 1;
const CFT_DOUBLE64: i32 = 2;
const LSL_TIMEOUT_ERROR: i32 = -1;
const LSL_LOST_ERROR: i32 = -2;
const LSL_ARGUMENT_ERROR: i32 = -3;

type InfoPtr = *mut c_void;
type InletPtr = *mut c_void;
type OutletPtr = *mut c_void;
type XmlPtr = *mut c_void;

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

macro_rules! api {
    ($($field:ident : $sym:literal => fn($($arg:ty),*) $(-> $ret:ty)?;)*) => {
        /// The liblsl functions the daemon uses (resolved once, the library never unloaded:
        /// liblsl keeps background threads that must not outlive its code).
        struct Api {
            library: String,
            $($field: unsafe extern "C" fn($($arg),*) $(-> $ret)?,)*
        }

        impl Api {
            fn resolve(lib: &'static libloading::Library, library: String) -> Result<Api, LslError> {
                Ok(Api {
                    $($field: {
                        // SAFETY: the symbol's type is the C API's declaration (lsl_c.h, liblsl
                        // 1.14-1.18); the library is leaked, so the pointer stays valid.
                        let s = unsafe { lib.get::<unsafe extern "C" fn($($arg),*) $(-> $ret)?>(concat!($sym, "\0").as_bytes()) };
                        *s.map_err(|e| LslError::Symbol { library: library.clone(), symbol: $sym, reason: e.to_string() })?
                    },)*
                    library,
                })
            }
        }
    };
}

api! {
    library_version: "lsl_library_version" => fn() -> i32;
    local_clock: "lsl_local_clock" => fn() -> f64;
    resolve_byprop: "lsl_resolve_byprop" => fn(*mut InfoPtr, u32, *const c_char, *const c_char, i32, f64) -> i32;
    resolve_bypred: "lsl_resolve_bypred" => fn(*mut InfoPtr, u32, *const c_char, i32, f64) -> i32;
    create_streaminfo: "lsl_create_streaminfo" => fn(*const c_char, *const c_char, i32, f64, i32, *const c_char) -> InfoPtr;
    destroy_streaminfo: "lsl_destroy_streaminfo" => fn(InfoPtr);
    get_name: "lsl_get_name" => fn(InfoPtr) -> *const c_char;
    get_source_id: "lsl_get_source_id" => fn(InfoPtr) -> *const c_char;
    get_hostname: "lsl_get_hostname" => fn(InfoPtr) -> *const c_char;
    get_uid: "lsl_get_uid" => fn(InfoPtr) -> *const c_char;
    get_channel_count: "lsl_get_channel_count" => fn(InfoPtr) -> i32;
    get_nominal_srate: "lsl_get_nominal_srate" => fn(InfoPtr) -> f64;
    get_channel_format: "lsl_get_channel_format" => fn(InfoPtr) -> i32;
    get_desc: "lsl_get_desc" => fn(InfoPtr) -> XmlPtr;
    append_child: "lsl_append_child" => fn(XmlPtr, *const c_char) -> XmlPtr;
    append_child_value: "lsl_append_child_value" => fn(XmlPtr, *const c_char, *const c_char) -> XmlPtr;
    create_inlet: "lsl_create_inlet" => fn(InfoPtr, i32, i32, i32) -> InletPtr;
    destroy_inlet: "lsl_destroy_inlet" => fn(InletPtr);
    open_stream: "lsl_open_stream" => fn(InletPtr, f64, *mut i32);
    get_fullinfo: "lsl_get_fullinfo" => fn(InletPtr, f64, *mut i32) -> InfoPtr;
    time_correction: "lsl_time_correction" => fn(InletPtr, f64, *mut i32) -> f64;
    inlet_flush: "lsl_inlet_flush" => fn(InletPtr) -> u32;
    pull_chunk_f: "lsl_pull_chunk_f" => fn(InletPtr, *mut f32, *mut f64, c_ulong, c_ulong, f64, *mut i32) -> c_ulong;
    create_outlet: "lsl_create_outlet" => fn(InfoPtr, i32, i32) -> OutletPtr;
    destroy_outlet: "lsl_destroy_outlet" => fn(OutletPtr);
    push_sample_ft: "lsl_push_sample_ft" => fn(OutletPtr, *const f32, f64) -> i32;
}

/// A loaded liblsl (cheap to copy; the library stays loaded for the life of the process).
#[derive(Clone, Copy)]
pub struct Lsl {
    api: &'static Api,
}

impl std::fmt::Debug for Lsl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Lsl({})", self.api.library)
    }
}

impl Lsl {
    /// Loads liblsl: from `configured` if given, else from the environment value `env` (the
    /// caller passes `std::env::var_os(LIBLSL_ENV)`), else from [`USUAL_NAMES`] through the
    /// dynamic loader's search path. A configured path or environment value that fails is an
    /// error (no silent fall-back to another library); the error lists what was tried.
    pub fn load(configured: Option<&Path>, env: Option<OsString>) -> Result<Lsl, LslError> {
        let candidates: Vec<(String, PathBuf)> = match (configured, env.filter(|e| !e.is_empty())) {
            (Some(p), _) => vec![(format!("lsl.library = {}", p.display()), p.to_path_buf())],
            (None, Some(e)) => vec![(format!("{LIBLSL_ENV}={}", Path::new(&e).display()), PathBuf::from(e))],
            (None, None) => USUAL_NAMES.iter().map(|n| (format!("{n} (the loader's search path)"), PathBuf::from(n))).collect(),
        };
        let mut tried = Vec::new();
        for (label, path) in candidates {
            // SAFETY: loading a shared library runs its initialisers; liblsl's are plain C++
            // static constructors.
            match unsafe { libloading::Library::new(&path) } {
                Ok(lib) => {
                    let lib: &'static libloading::Library = Box::leak(Box::new(lib));
                    let api = Api::resolve(lib, path.display().to_string())?;
                    return Ok(Lsl { api: Box::leak(Box::new(api)) });
                }
                Err(e) => tried.push(format!("{label}: {e}")),
            }
        }
        Err(LslError::LibraryNotFound { tried: tried.join("; ") })
    }

    /// The library loaded.
    pub fn library(&self) -> &str {
        &self.api.library
    }

    /// liblsl's version, e.g. 118 for 1.18.
    pub fn version(&self) -> i32 {
        // SAFETY: no arguments.
        unsafe { (self.api.library_version)() }
    }

    /// This machine's LSL clock, seconds (what outlets stamp samples with).
    pub fn local_clock(&self) -> f64 {
        // SAFETY: no arguments.
        unsafe { (self.api.local_clock)() }
    }
}

fn cstring(what: &'static str, s: &str) -> Result<CString, LslError> {
    CString::new(s).map_err(|_| LslError::BadText { what, value: s.to_string() })
}

/// A stream info owned by us (destroyed on drop).
struct Info {
    lsl: Lsl,
    ptr: InfoPtr,
}

impl Drop for Info {
    fn drop(&mut self) {
        // SAFETY: ptr came from liblsl and is destroyed once.
        unsafe { (self.lsl.api.destroy_streaminfo)(self.ptr) }
    }
}

fn text(p: *const c_char) -> String {
    if p.is_null() {
        return String::new();
    }
    // SAFETY: liblsl returns NUL-terminated strings that live as long as the info.
    unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
}

impl Info {
    /// The host the outlet runs on, as it reports it.
    fn hostname(&self) -> String {
        // SAFETY: a valid info.
        text(unsafe { (self.lsl.api.get_hostname)(self.ptr) })
    }

    /// The source id ("" for none).
    fn source_id(&self) -> String {
        // SAFETY: a valid info.
        text(unsafe { (self.lsl.api.get_source_id)(self.ptr) })
    }

    /// The outlet's unique id (new each time an outlet is created).
    fn uid(&self) -> String {
        // SAFETY: a valid info.
        text(unsafe { (self.lsl.api.get_uid)(self.ptr) })
    }

    fn describe(&self) -> String {
        // SAFETY: a valid info.
        let (name, id) = unsafe { (text((self.lsl.api.get_name)(self.ptr)), text((self.lsl.api.get_source_id)(self.ptr))) };
        if id.is_empty() {
            format!("{name:?}")
        } else {
            format!("{name:?} (source id {id:?})")
        }
    }

    /// Channel count, format and nominal rate against what the model needs.
    fn check(&self, channels: usize, rate: f64) -> Result<(), LslError> {
        // SAFETY: a valid info.
        let (n, fmt, srate) = unsafe { ((self.lsl.api.get_channel_count)(self.ptr), (self.lsl.api.get_channel_format)(self.ptr), (self.lsl.api.get_nominal_srate)(self.ptr)) };
        if i64::from(n) != channels as i64 {
            return Err(LslError::ChannelCount { stream: self.describe(), found: i64::from(n), expected: channels });
        }
        if fmt != CFT_FLOAT32 && fmt != CFT_DOUBLE64 {
            let found = match fmt {
                3 => "string",
                4 => "int32",
                5 => "int16",
                6 => "int8",
                7 => "int64",
                _ => "undefined-format",
            };
            return Err(LslError::Format { stream: self.describe(), found });
        }
        if srate.to_bits() != rate.to_bits() {
            return Err(LslError::SampleRate { stream: self.describe(), found: srate, expected: rate });
        }
        Ok(())
    }
}

/// Which stream to read: any of name, type and source id (at least one).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct LslQuery {
    /// The stream's name.
    pub name: Option<String>,
    /// The stream's content type (e.g. "EMG").
    pub stream_type: Option<String>,
    /// The stream's source id (unique per device).
    pub source_id: Option<String>,
    /// The host the outlet runs on, as it reports it. Reconnections after a lost stream are
    /// pinned to the first stream's host (and source id, where it has one).
    pub hostname: Option<String>,
}

impl LslQuery {
    fn props(&self) -> Vec<(&'static str, &str)> {
        [("name", &self.name), ("type", &self.stream_type), ("source_id", &self.source_id), ("hostname", &self.hostname)].into_iter().filter_map(|(k, v)| v.as_deref().map(|v| (k, v))).collect()
    }

    /// This query narrowed to `info`'s host, and its source id where it has one: a lost stream
    /// is found again only where it was (another outlet of the same name elsewhere on the
    /// network does not take over the hand).
    fn pinned_to(&self, info: &Info) -> LslQuery {
        // A value an XPath predicate cannot quote is not pinned (it would make every
        // reconnection fail); nor is an empty one.
        let usable = |v: String| (!v.is_empty() && !v.contains('\'')).then_some(v);
        LslQuery { source_id: self.source_id.clone().or_else(|| usable(info.source_id())), hostname: self.hostname.clone().or_else(|| usable(info.hostname())), ..self.clone() }
    }
}

impl std::fmt::Display for LslQuery {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p: Vec<String> = self.props().iter().map(|(k, v)| format!("{k} {v:?}")).collect();
        if p.is_empty() {
            f.write_str("no property (name, type or source_id needed)")
        } else {
            f.write_str(&p.join(" and "))
        }
    }
}

/// The streams matching `q` (byprop for one property, an XPath predicate for several), at
/// most 8: returns once `minimum` have answered or `timeout` has passed.
fn resolve_all(lsl: Lsl, q: &LslQuery, timeout: Duration, minimum: i32) -> Result<Vec<Info>, LslError> {
    let props = q.props();
    let mut buf: [InfoPtr; 8] = [std::ptr::null_mut(); 8];
    let t = timeout.as_secs_f64();
    let n = match props.as_slice() {
        [] => return Err(LslError::NotFound { query: q.to_string(), timeout_s: 0.0 }),
        [(k, v)] => {
            let (k, v) = (cstring("property", k)?, cstring("property value", v)?);
            // SAFETY: buffer of 8 entries, NUL-terminated strings that outlive the call.
            unsafe { (lsl.api.resolve_byprop)(buf.as_mut_ptr(), buf.len() as u32, k.as_ptr(), v.as_ptr(), minimum, t) }
        }
        _ => {
            let mut pred = String::new();
            for (k, v) in &props {
                if v.contains('\'') {
                    return Err(LslError::BadText { what: "stream property", value: v.to_string() });
                }
                if !pred.is_empty() {
                    pred.push_str(" and ");
                }
                pred.push_str(&format!("{k}='{v}'"));
            }
            let pred = cstring("predicate", &pred)?;
            // SAFETY: as above.
            unsafe { (lsl.api.resolve_bypred)(buf.as_mut_ptr(), buf.len() as u32, pred.as_ptr(), minimum, t) }
        }
    };
    let n = usize::try_from(n).unwrap_or(0).min(buf.len());
    Ok(buf[..n].iter().filter(|p| !p.is_null()).map(|&ptr| Info { lsl, ptr }).collect())
}

/// How long the start waits, after a first stream answered, for a second one matching the same
/// query (LSL resolves in waves of about 0.1-0.5 s).
const AMBIGUITY_WAIT: Duration = Duration::from_secs(1);

/// The one stream matching `q`: none within `timeout` is `Ok(None)`; two or more distinct
/// outlets answering within [`AMBIGUITY_WAIT`] of the first is [`LslError::Ambiguous`].
fn resolve_one(lsl: Lsl, q: &LslQuery, timeout: Duration) -> Result<Option<Info>, LslError> {
    let mut first = resolve_all(lsl, q, timeout, 1)?;
    if first.is_empty() {
        return Ok(None);
    }
    let mut all = resolve_all(lsl, q, AMBIGUITY_WAIT, 2)?;
    all.append(&mut first);
    let mut uids: Vec<String> = Vec::new();
    let mut streams: Vec<String> = Vec::new();
    let mut one = None;
    for info in all {
        let uid = info.uid();
        if uids.contains(&uid) {
            continue;
        }
        uids.push(uid);
        streams.push(format!("{} on host {:?}", info.describe(), info.hostname()));
        one.get_or_insert(info);
    }
    if streams.len() > 1 {
        return Err(LslError::Ambiguous { query: q.to_string(), count: streams.len(), streams: streams.join(", ") });
    }
    Ok(one)
}

/// An inlet owned by us.
struct Inlet {
    lsl: Lsl,
    ptr: InletPtr,
}

// SAFETY: an inlet is used from one thread at a time (the owner's); liblsl's objects are not
// tied to the thread that created them.
unsafe impl Send for Inlet {}

impl Drop for Inlet {
    fn drop(&mut self) {
        // SAFETY: ptr came from lsl_create_inlet, destroyed once.
        unsafe { (self.lsl.api.destroy_inlet)(self.ptr) }
    }
}

/// How to read an LSL stream.
#[derive(Debug, Clone, PartialEq)]
pub struct LslSourceConfig {
    /// Which stream.
    pub query: LslQuery,
    /// How long to look for it at start.
    pub resolve_timeout: Duration,
    /// Channels the model needs.
    pub channels: usize,
    /// Nominal rate the model needs.
    pub sample_rate_hz: f64,
    /// A timestamp off the clock model by more than this is a discontinuity, seconds.
    pub gap_s: f64,
    /// Largest accepted relative difference of the measured rate from the nominal one.
    pub max_rate_error: f64,
    /// Samples are multiplied by this to give mV.
    pub scale: f32,
}

/// The LSL time (this machine's LSL clock) of the stream's samples, shared with outlets.
#[derive(Debug)]
pub struct ClockMap {
    rate: f64,
    /// (sequence number, its LSL time on this machine).
    anchor: Mutex<Option<(u64, f64)>>,
}

impl ClockMap {
    fn new(rate: f64) -> Self {
        ClockMap { rate, anchor: Mutex::new(None) }
    }

    /// The LSL time (this machine's clock, seconds) of sample `seq`, once samples arrived.
    pub fn lsl_time(&self, seq: u64) -> Option<f64> {
        let (a_seq, a_t) = (*self.anchor.lock().ok()?)?;
        Some(a_t + (seq as f64 - a_seq as f64) / self.rate)
    }

    fn set(&self, seq: u64, t: f64) {
        if let Ok(mut a) = self.anchor.lock() {
            *a = Some((seq, t));
        }
    }
}

/// Latency bins: 50 us wide up to 200 ms.
const LAT_BIN_NS: u64 = 50_000;
const LAT_BINS: usize = 4000;

/// What an [`LslSource`] has seen (atomics, read by anyone).
#[derive(Debug)]
pub struct LslStats {
    /// Reads that delivered frames.
    pub chunks: AtomicU64,
    /// Frames delivered.
    pub frames: AtomicU64,
    /// Discontinuities found in the timestamps (forward gaps and backward jumps).
    pub gaps: AtomicU64,
    /// Frames missing in forward gaps.
    pub missing_frames: AtomicU64,
    /// Timestamps that jumped backwards beyond the tolerance (or implausibly far forward, more
    /// than an hour): a discontinuity of one frame.
    pub backwards: AtomicU64,
    /// Non-finite timestamps (taken as on time).
    pub bad_timestamps: AtomicU64,
    /// NaN or infinite samples passed on.
    pub non_finite_samples: AtomicU64,
    /// Pulls whose element count was not whole frames.
    pub partial_frames: AtomicU64,
    /// Samples the outlet had buffered before a connection (flushed, or already stale on
    /// arrival after a connection or a silence), dropped.
    pub flushed: AtomicU64,
    /// Times the stream was lost.
    pub lost: AtomicU64,
    /// Times it was found again by resolving.
    pub reconnects: AtomicU64,
    /// Rate drift reports.
    pub rate_drift: AtomicU64,
    /// Latest time correction, s (f64 bits).
    pub correction_bits: AtomicU64,
    /// Latest measured rate, samples/s (f64 bits; 0 until measured).
    pub measured_rate_bits: AtomicU64,
    latency: Box<[AtomicU64]>,
    latency_max_ns: AtomicU64,
}

impl LslStats {
    fn new() -> Self {
        LslStats {
            chunks: AtomicU64::new(0),
            frames: AtomicU64::new(0),
            gaps: AtomicU64::new(0),
            missing_frames: AtomicU64::new(0),
            backwards: AtomicU64::new(0),
            bad_timestamps: AtomicU64::new(0),
            non_finite_samples: AtomicU64::new(0),
            partial_frames: AtomicU64::new(0),
            flushed: AtomicU64::new(0),
            lost: AtomicU64::new(0),
            reconnects: AtomicU64::new(0),
            rate_drift: AtomicU64::new(0),
            correction_bits: AtomicU64::new(0),
            measured_rate_bits: AtomicU64::new(0),
            latency: (0..LAT_BINS).map(|_| AtomicU64::new(0)).collect(),
            latency_max_ns: AtomicU64::new(0),
        }
    }

    fn add_latency(&self, ns: u64) {
        let i = ((ns / LAT_BIN_NS) as usize).min(LAT_BINS - 1);
        self.latency[i].fetch_add(1, Ordering::Relaxed);
        self.latency_max_ns.fetch_max(ns, Ordering::Relaxed);
    }

    /// Latency samples (one per read that delivered frames).
    pub fn latency_count(&self) -> u64 {
        self.latency.iter().map(|b| b.load(Ordering::Relaxed)).sum()
    }

    /// The q-quantile of the latency from a sample's LSL timestamp (its push, for an outlet
    /// that stamps at push time) to the read that delivered it, ms (upper bin edge): the newest
    /// sample of each read, once the inlet's buffer was found drained after a (re)connection or
    /// a silence (before, what is measured is the age of the backlog).
    pub fn latency_quantile_ms(&self, q: f64) -> f64 {
        let count = self.latency_count();
        if count == 0 {
            return 0.0;
        }
        let target = ((count as f64) * q).ceil().max(1.0) as u64;
        let mut acc = 0;
        for (i, b) in self.latency.iter().enumerate() {
            acc += b.load(Ordering::Relaxed);
            if acc >= target {
                return ((i + 1) as u64 * LAT_BIN_NS) as f64 / 1e6;
            }
        }
        self.latency_max_ns.load(Ordering::Relaxed) as f64 / 1e6
    }

    /// A one-line summary.
    pub fn summary(&self) -> String {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        format!(
            "LSL: {} frames in {} reads ({} stale ones dropped on (re)connection), {} gaps ({} frames missing, {} backward jumps), {} lost / {} reconnected, {} rate-drift reports (measured {:.2} samples/s), time correction {:.3} ms, {} bad timestamps, {} non-finite samples, {} partial frames; push -> read latency p50 {:.2} ms p99 {:.2} ms max {:.2} ms",
            g(&self.frames), g(&self.chunks), g(&self.flushed), g(&self.gaps), g(&self.missing_frames), g(&self.backwards), g(&self.lost), g(&self.reconnects), g(&self.rate_drift),
            f64::from_bits(g(&self.measured_rate_bits)), f64::from_bits(g(&self.correction_bits)) * 1e3, g(&self.bad_timestamps), g(&self.non_finite_samples), g(&self.partial_frames),
            self.latency_quantile_ms(0.5), self.latency_quantile_ms(0.99), g(&self.latency_max_ns) as f64 / 1e6
        )
    }
}

/// The clock model in the sender's clock: sample `seq` is expected at `t + (seq - seq0) / rate`.
#[derive(Debug, Clone, Copy)]
struct Model {
    seq: u64,
    t: f64,
}

/// An LSL stream of EMG as a [`Source`]. Buffers are sized at open; a read allocates nothing.
pub struct LslSource {
    lsl: Lsl,
    cfg: LslSourceConfig,
    info: StreamInfo,
    stream: String,
    /// The same, for errors raised while stalled (cloned without allocating).
    stream_arc: Arc<str>,
    last_sample: Instant,
    inlet: Option<Inlet>,
    ts: Vec<f64>,
    carry: Vec<f32>,
    carry_ts: Vec<f64>,
    carry_len: usize,
    seq: u64,
    model: Option<Model>,
    /// Start of the span the rate is measured over (sender's clock).
    span: Option<Model>,
    drifting: bool,
    pending: Option<LslError>,
    correction: f64,
    /// Whether `correction` came from liblsl (without one, ages cannot be judged).
    correction_ok: bool,
    catch_up: Option<(Instant, Stale)>,
    /// Whether a read has found the inlet's buffer drained since the last (re)connection or
    /// silence: latency is recorded from then on (before, it is the backlog's age).
    caught_up: bool,
    /// The newest finite timestamp seen (sender's clock).
    last_ts: f64,
    last_correction: Instant,
    stats: Arc<LslStats>,
    clock: Arc<ClockMap>,
    /// The query a lost stream is found again by: the configured one pinned to the first
    /// stream's host and source id ([`LslQuery::hostname`]).
    pinned: LslQuery,
}

impl std::fmt::Debug for LslSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LslSource").field("stream", &self.stream).field("seq", &self.seq).field("connected", &self.inlet.is_some()).finish()
    }
}

/// How much of each chunk's clock residual the model takes up (per read).
const FOLLOW: f64 = 0.02;
/// The rate is judged over at least this span of the stream, s.
const RATE_SPAN_S: f64 = 5.0;
/// Longest forward gap taken at face value (a larger jump is one frame: a clock jump).
const MAX_GAP_S: f64 = 3600.0;
/// Buffered in the inlet, s.
const INLET_BUFFER_S: i32 = 2;
/// After the first sample of a read, how long to wait for the rest of its chunk (liblsl hands
/// a chunk over sample by sample), s: without it a 20-sample push arrives as several reads.
const CHUNK_COMPLETION_S: f64 = 0.0003;
/// No sample for this long is reported as a stall ([`LslError::Stalled`]).
const STALL_S: f64 = 0.5;
/// What an outlet buffered before the inlet (re)connected is not live EMG: after a connection,
/// samples stamped before it (less this margin, s) are dropped; after the stream's timestamps
/// jump forward by this much (an outlet that liblsl reconnected by itself), samples older than
/// [`STALE_S`] on arrival are; until the first fresh sample, for at most [`CATCH_UP_S`].
const CONNECT_MARGIN_S: f64 = 0.05;
const RESUME_S: f64 = 0.25;
const CATCH_UP_S: f64 = 2.0;
const STALE_S: f64 = 0.25;

/// How a catch-up tells old samples (see [`CONNECT_MARGIN_S`]).
#[derive(Debug, Clone, Copy)]
enum Stale {
    /// Stamped before this LSL time (here).
    Before(f64),
    /// Older than [`STALE_S`] on arrival.
    Age,
}

impl LslSource {
    /// Resolves the stream, checks its channel count, format and nominal rate against
    /// `cfg` (naming both figures), opens it and gets the first time correction.
    pub fn open(lsl: Lsl, cfg: LslSourceConfig) -> Result<LslSource, LslError> {
        let rate = cfg.sample_rate_hz;
        let channels = cfg.channels;
        let (inlet, stream, stale, pinned) =
            connect(lsl, &cfg, &cfg.query, cfg.resolve_timeout, true)?.ok_or_else(|| LslError::NotFound { query: cfg.query.to_string(), timeout_s: cfg.resolve_timeout.as_secs_f64() })?;
        let mut src = LslSource {
            lsl,
            info: StreamInfo { channels, sample_rate_hz: rate, units: "mV".into() },
            stream_arc: Arc::from(stream.as_str()),
            last_sample: Instant::now(),
            stream,
            inlet: Some(inlet),
            ts: vec![0.0; MAX_READ_FRAMES],
            carry: vec![0.0; MAX_READ_FRAMES * channels],
            carry_ts: vec![0.0; MAX_READ_FRAMES],
            carry_len: 0,
            seq: 0,
            model: None,
            span: None,
            drifting: false,
            pending: None,
            correction: 0.0,
            correction_ok: false,
            caught_up: false,
            last_ts: f64::NAN,
            catch_up: Some((Instant::now() + Duration::from_secs_f64(CATCH_UP_S), Stale::Before(lsl.local_clock() - CONNECT_MARGIN_S))),
            last_correction: Instant::now(),
            stats: Arc::new(LslStats::new()),
            clock: Arc::new(ClockMap::new(rate)),
            cfg,
            pinned,
        };
        src.stats.flushed.fetch_add(stale, Ordering::Relaxed);
        src.update_correction(2.0);
        Ok(src)
    }

    /// The stream read, as LSL names it.
    pub fn stream(&self) -> &str {
        &self.stream
    }

    /// Counters (shared).
    pub fn stats(&self) -> Arc<LslStats> {
        Arc::clone(&self.stats)
    }

    /// The LSL time of the stream's samples (shared).
    pub fn clock(&self) -> Arc<ClockMap> {
        Arc::clone(&self.clock)
    }

    fn update_correction(&mut self, timeout: f64) {
        let Some(inlet) = &self.inlet else { return };
        let mut ec = 0;
        // SAFETY: a valid inlet; ec is written.
        let c = unsafe { (self.lsl.api.time_correction)(inlet.ptr, timeout, &mut ec) };
        if ec == 0 && c.is_finite() {
            self.correction = c;
            self.correction_ok = true;
            self.stats.correction_bits.store(c.to_bits(), Ordering::Relaxed);
        }
        self.last_correction = Instant::now();
    }

    /// During a catch-up, drops the leading frames that were already old on arrival; returns
    /// the frames left (moved to the front).
    fn drop_stale(&mut self, frames: &mut [f32], got: usize) -> usize {
        let Some((until, stale)) = self.catch_up else { return got };
        if !self.correction_ok || Instant::now() > until {
            self.catch_up = None;
            return got;
        }
        let since = match stale {
            Stale::Before(t) => t,
            Stale::Age => self.lsl.local_clock() - STALE_S,
        };
        let fresh = self.ts[..got].iter().position(|t| !t.is_finite() || t + self.correction >= since);
        let k = fresh.unwrap_or(got);
        if fresh.is_some() {
            self.catch_up = None;
        }
        if k > 0 {
            let c = self.info.channels;
            frames.copy_within(k * c..got * c, 0);
            self.ts.copy_within(k..got, 0);
            self.stats.flushed.fetch_add(k as u64, Ordering::Relaxed);
        }
        got - k
    }

    /// A read that found no sample: no frames, or a stall once the silence is long.
    fn idle(&self) -> Result<Option<Chunk>, LslError> {
        let silent_s = self.last_sample.elapsed().as_secs_f64();
        if silent_s >= STALL_S {
            return Err(LslError::Stalled { stream: Arc::clone(&self.stream_arc), silent_s });
        }
        Ok(Some(self.stall()))
    }

    fn stall(&self) -> Chunk {
        Chunk { frames: 0, first_seq: self.seq, timestamp_ns: self.ns(self.seq) }
    }

    fn ns(&self, seq: u64) -> u64 {
        (seq as f64 * 1e9 / self.info.sample_rate_hz) as u64
    }

    /// Pulls up to `n` frames into `frames` / `self.ts`: blocks up to 50 ms for the first,
    /// then up to [`CHUNK_COMPLETION_S`] for the rest of its chunk. Returns the frames pulled.
    fn pull(&mut self, frames: &mut [f32], n: usize) -> Result<usize, LslError> {
        let c = self.info.channels;
        let Some(inlet) = self.inlet.as_ref().map(|i| i.ptr) else { return Ok(0) };
        let api = self.lsl.api;
        let mut ec = 0;
        // SAFETY: buffers hold n * c floats and n timestamps (n >= 1), as passed.
        let got = unsafe { (api.pull_chunk_f)(inlet, frames.as_mut_ptr(), self.ts.as_mut_ptr(), c as c_ulong, 1, 0.05, &mut ec) } as usize;
        let mut total = got.min(c) / c;
        if ec == 0 && total == 1 && n > 1 {
            // SAFETY: the rest of the buffers, (n - 1) frames.
            let more = unsafe { (api.pull_chunk_f)(inlet, frames[c..].as_mut_ptr(), self.ts[1..].as_mut_ptr(), ((n - 1) * c) as c_ulong, (n - 1) as c_ulong, CHUNK_COMPLETION_S, &mut ec) } as usize;
            if !more.is_multiple_of(c) {
                self.stats.partial_frames.fetch_add(1, Ordering::Relaxed);
            }
            total += (more / c).min(n - 1);
        }
        match ec {
            0 | LSL_TIMEOUT_ERROR => Ok(total),
            LSL_LOST_ERROR => {
                self.stats.lost.fetch_add(1, Ordering::Relaxed);
                self.inlet = None;
                if total > 0 {
                    Ok(total) // delivered; the next read reconnects
                } else {
                    Err(LslError::Lost { stream: self.stream.clone() })
                }
            }
            LSL_ARGUMENT_ERROR => {
                // The stream's shape changed under a recovered connection: look again.
                let mut ec2 = 0;
                // SAFETY: a valid inlet.
                let full = unsafe { (api.get_fullinfo)(inlet, 1.0, &mut ec2) };
                if !full.is_null() {
                    Info { lsl: self.lsl, ptr: full }.check(c, self.info.sample_rate_hz)?;
                }
                Err(LslError::Call { stream: self.stream.clone(), what: "pulling samples", code: ec })
            }
            code => Err(LslError::Call { stream: self.stream.clone(), what: "pulling samples", code }),
        }
    }

    /// Finds the stream again after it was lost (briefly: the caller reads on).
    fn reconnect(&mut self) -> Result<bool, LslError> {
        match connect(self.lsl, &self.cfg, &self.pinned, Duration::from_millis(250), false)? {
            Some((inlet, stream, stale, _)) => {
                self.stats.flushed.fetch_add(stale, Ordering::Relaxed);
                self.inlet = Some(inlet);
                self.stream_arc = Arc::from(stream.as_str());
                self.stream = stream;
                self.stats.reconnects.fetch_add(1, Ordering::Relaxed);
                self.caught_up = false;
                self.catch_up = Some((Instant::now() + Duration::from_secs_f64(CATCH_UP_S), Stale::Before(self.lsl.local_clock() - CONNECT_MARGIN_S)));
                self.update_correction(1.0);
                Ok(true)
            }
            None => Ok(false),
        }
    }

    /// Timestamps `ts` of the frames from sequence `base` on: where the first discontinuity
    /// is, with the frames it skips and whether it is a forward gap (else a backward jump).
    fn follow(&mut self, base: u64, ts: &[f64]) -> (usize, Option<(u64, bool)>) {
        let rate = self.info.sample_rate_hz;
        for (i, &t0) in ts.iter().enumerate() {
            let seq = base + i as u64;
            let t = if t0.is_finite() {
                t0
            } else {
                self.stats.bad_timestamps.fetch_add(1, Ordering::Relaxed);
                continue; // taken as on time
            };
            let Some(m) = self.model else {
                self.model = Some(Model { seq, t });
                self.span = Some(Model { seq, t });
                continue;
            };
            let r = t - (m.t + seq.saturating_sub(m.seq) as f64 / rate);
            if r > self.cfg.gap_s {
                if r <= MAX_GAP_S {
                    return (i, Some((((r * rate).round() as u64).max(1), true)));
                }
                return (i, Some((1, false))); // a clock jump, not a gap of that many frames
            }
            if r < -self.cfg.gap_s {
                return (i, Some((1, false)));
            }
        }
        (ts.len(), None)
    }

    fn restart_model(&mut self, seq: u64, t: f64) {
        if t.is_finite() {
            self.model = Some(Model { seq, t });
            self.span = Some(Model { seq, t });
        } else {
            (self.model, self.span) = (None, None); // set by the next finite timestamp
        }
    }

    /// After a contiguous run ending at frame `last` (sequence `seq`, timestamp `t`): the
    /// model follows slowly, the rate is judged over the span.
    fn track(&mut self, seq: u64, t: f64) {
        let rate = self.info.sample_rate_hz;
        if !t.is_finite() {
            return;
        }
        if let Some(m) = &mut self.model {
            let r = t - (m.t + seq.saturating_sub(m.seq) as f64 / rate);
            m.t += FOLLOW * r;
            self.clock.set(m.seq, m.t + self.correction);
        }
        if let Some(s) = self.span {
            let dt = t - s.t;
            if dt >= RATE_SPAN_S {
                let measured = seq.saturating_sub(s.seq) as f64 / dt;
                self.stats.measured_rate_bits.store(measured.to_bits(), Ordering::Relaxed);
                let off = (measured / rate - 1.0).abs() > self.cfg.max_rate_error;
                if off && !self.drifting {
                    self.stats.rate_drift.fetch_add(1, Ordering::Relaxed);
                    self.pending = Some(LslError::RateDrift { stream: self.stream.clone(), nominal: rate, measured, span_s: dt, max_error_pct: self.cfg.max_rate_error * 100.0 });
                }
                self.drifting = off;
            }
        }
    }
}

/// Resolves and opens the stream `query` names, checking its shape against `cfg`; `None` when
/// not found. At the start (`first`) it must be the only one ([`resolve_one`]); on a
/// reconnection (a pinned query, a short timeout) the first that answers. Returns the inlet, the
/// stream's description, the samples flushed and the query pinned to it.
fn connect(lsl: Lsl, cfg: &LslSourceConfig, query: &LslQuery, timeout: Duration, first: bool) -> Result<Option<(Inlet, String, u64, LslQuery)>, LslError> {
    let found = if first { resolve_one(lsl, query, timeout)? } else { resolve_all(lsl, query, timeout, 1)?.into_iter().next() };
    let Some(info) = found else { return Ok(None) };
    let pinned = query.pinned_to(&info);
    let stream = info.describe();
    info.check(cfg.channels, cfg.sample_rate_hz)?;
    // SAFETY: a valid info; the inlet copies it. Buffer in seconds (the stream has a nominal
    // rate), chunks as the sender sends them, recovery on (an outlet with a source id that
    // restarts is reconnected by liblsl itself).
    let ptr = unsafe { (lsl.api.create_inlet)(info.ptr, INLET_BUFFER_S, 0, 1) };
    if ptr.is_null() {
        return Err(LslError::Call { stream, what: "creating the inlet", code: 0 });
    }
    let inlet = Inlet { lsl, ptr };
    let mut ec = 0;
    let t = timeout.as_secs_f64().max(1.0);
    // SAFETY: a valid inlet.
    unsafe { (lsl.api.open_stream)(inlet.ptr, t, &mut ec) };
    if ec != 0 {
        return Err(LslError::Call { stream, what: "opening the stream", code: ec });
    }
    // What the outlet itself says (the resolver's answer may be stale).
    // SAFETY: a valid inlet.
    let full = unsafe { (lsl.api.get_fullinfo)(inlet.ptr, t, &mut ec) };
    if ec != 0 || full.is_null() {
        return Err(LslError::Call { stream, what: "reading the stream's full info", code: ec });
    }
    Info { lsl, ptr: full }.check(cfg.channels, cfg.sample_rate_hz)?;
    // What the outlet had buffered before we connected is old news for a controller: dropped
    // (the next sample's timestamp then starts the stream, or shows the gap after a reconnect).
    // SAFETY: a valid inlet.
    let stale = unsafe { (lsl.api.inlet_flush)(inlet.ptr) };
    Ok(Some((inlet, stream, u64::from(stale), pinned)))
}

impl Source for LslSource {
    type Error = LslError;

    fn info(&self) -> &StreamInfo {
        &self.info
    }

    /// Up to `frames.len() / channels` frames (at most [`MAX_READ_FRAMES`]): waits up to 50 ms
    /// for the first, then takes what has arrived. No frames (`frames == 0`) while the stream
    /// is stalled or being reconnected; the daemon's watchdog answers a stall.
    fn read(&mut self, frames: &mut [f32], labels: &mut [Label]) -> Result<Option<Chunk>, LslError> {
        let c = self.info.channels;
        let n = (frames.len() / c).min(labels.len()).min(MAX_READ_FRAMES);
        if n == 0 {
            return Ok(Some(self.stall()));
        }
        if let Some(e) = self.pending.take() {
            return Err(e);
        }
        let from_carry = self.carry_len > 0;
        let got = if from_carry {
            let m = self.carry_len.min(n);
            frames[..m * c].copy_from_slice(&self.carry[..m * c]);
            self.ts[..m].copy_from_slice(&self.carry_ts[..m]);
            self.carry.copy_within(m * c..self.carry_len * c, 0);
            self.carry_ts.copy_within(m..self.carry_len, 0);
            self.carry_len -= m;
            m
        } else {
            if self.inlet.is_none() && !self.reconnect()? {
                return self.idle();
            }
            if self.last_correction.elapsed() >= Duration::from_secs(1) {
                self.update_correction(0.0);
            }
            self.pull(frames, n)?
        };
        if got == 0 {
            return self.idle();
        }
        // A silence in the stream itself (its timestamps jump forward: an outlet that liblsl
        // reconnected by itself), not a pause of this reader, starts a catch-up.
        let first = self.ts[0];
        if self.catch_up.is_none() && !from_carry && first.is_finite() && self.last_ts.is_finite() && first - self.last_ts >= RESUME_S {
            self.catch_up = Some((Instant::now() + Duration::from_secs_f64(CATCH_UP_S), Stale::Age));
            self.caught_up = false;
        }
        if let Some(t) = self.ts[..got].iter().rev().find(|t| t.is_finite()) {
            self.last_ts = *t;
        }
        if !from_carry && got < n {
            self.caught_up = true; // nothing more was waiting
        }
        self.last_sample = Instant::now();
        let got = if from_carry { got } else { self.drop_stale(frames, got) };
        if got == 0 {
            return Ok(Some(self.stall()));
        }
        // Latency of the newest frame just pulled: its LSL time here -> now.
        let newest = self.ts[got - 1];
        if newest.is_finite() && !from_carry && self.caught_up {
            let lat = self.lsl.local_clock() - (newest + self.correction);
            if lat.is_finite() && lat >= 0.0 {
                self.stats.add_latency((lat * 1e9) as u64);
            }
        }
        let ts = std::mem::take(&mut self.ts); // no allocation: put back below
        let (keep, skip) = self.follow(self.seq, &ts[..got]);
        let deliver = match skip {
            None => got,
            Some(_) if keep > 0 => keep,
            Some((s, forward)) => {
                // The discontinuity is before the first frame: the sequence jumps, the model
                // restarts there, and the other frames are checked against it.
                self.stats.gaps.fetch_add(1, Ordering::Relaxed);
                if forward {
                    self.stats.missing_frames.fetch_add(s, Ordering::Relaxed);
                } else {
                    self.stats.backwards.fetch_add(1, Ordering::Relaxed);
                }
                self.seq = self.seq.saturating_add(s);
                self.restart_model(self.seq, ts[0]);
                match self.follow(self.seq + 1, &ts[1..got]) {
                    (k, Some(_)) => 1 + k,
                    (_, None) => got,
                }
            }
        };
        if deliver < got {
            // Deliver up to the discontinuity; the rest is read next time, after it.
            let rest = got - deliver;
            self.carry.copy_within(0..self.carry_len * c, rest * c);
            self.carry_ts.copy_within(0..self.carry_len, rest);
            self.carry[..rest * c].copy_from_slice(&frames[deliver * c..got * c]);
            self.carry_ts[..rest].copy_from_slice(&ts[deliver..got]);
            self.carry_len += rest;
        }
        let first = self.seq;
        self.seq += deliver as u64;
        self.track(self.seq - 1, ts[deliver - 1]);
        self.ts = ts;
        let samples = &mut frames[..deliver * c];
        let mut bad = 0u64;
        for v in samples.iter_mut() {
            *v *= self.cfg.scale;
            bad += u64::from(!v.is_finite());
        }
        if bad > 0 {
            self.stats.non_finite_samples.fetch_add(bad, Ordering::Relaxed);
        }
        labels[..deliver].fill(None);
        self.stats.chunks.fetch_add(1, Ordering::Relaxed);
        self.stats.frames.fetch_add(deliver as u64, Ordering::Relaxed);
        Ok(Some(Chunk { frames: deliver, first_seq: first, timestamp_ns: self.ns(first) }))
    }
}

/// One channel of an outlet, for its metadata.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelMeta {
    /// Label (e.g. "thumb").
    pub label: String,
    /// Unit (e.g. "normalized", "class").
    pub unit: String,
    /// Type (e.g. "Command").
    pub kind: String,
}

/// What an outlet is.
#[derive(Debug, Clone, PartialEq)]
pub struct OutletSpec {
    /// Stream name.
    pub name: String,
    /// Content type.
    pub stream_type: String,
    /// Source id (stable across restarts, so recorders reconnect).
    pub source_id: String,
    /// Nominal rate (0 = irregular).
    pub nominal_rate_hz: f64,
    /// Channels, with their metadata.
    pub channels: Vec<ChannelMeta>,
    /// Extra `desc` entries (key, value).
    pub meta: Vec<(String, String)>,
}

/// An LSL outlet of float32 samples.
pub struct LslOutlet {
    lsl: Lsl,
    ptr: OutletPtr,
    name: String,
    channels: usize,
}

// SAFETY: liblsl's outlets are thread-safe (pushes are serialised inside).
unsafe impl Send for LslOutlet {}

impl std::fmt::Debug for LslOutlet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LslOutlet").field("name", &self.name).field("channels", &self.channels).finish()
    }
}

impl Drop for LslOutlet {
    fn drop(&mut self) {
        // SAFETY: ptr came from lsl_create_outlet, destroyed once.
        unsafe { (self.lsl.api.destroy_outlet)(self.ptr) }
    }
}

impl LslOutlet {
    /// Creates the outlet with its channel metadata (`desc/channels/channel/{label,unit,type}`)
    /// and the extra entries under `desc`.
    pub fn new(lsl: Lsl, spec: &OutletSpec) -> Result<LslOutlet, LslError> {
        let api = lsl.api;
        let (name, ty, id) = (cstring("outlet name", &spec.name)?, cstring("outlet type", &spec.stream_type)?, cstring("outlet source id", &spec.source_id)?);
        let n = i32::try_from(spec.channels.len()).map_err(|_| LslError::BadText { what: "channel count", value: spec.channels.len().to_string() })?;
        // SAFETY: NUL-terminated strings that outlive the call.
        let info = unsafe { (api.create_streaminfo)(name.as_ptr(), ty.as_ptr(), n, spec.nominal_rate_hz, CFT_FLOAT32, id.as_ptr()) };
        if info.is_null() {
            return Err(LslError::Call { stream: spec.name.clone(), what: "creating the stream info", code: 0 });
        }
        let info = Info { lsl, ptr: info };
        // SAFETY: a valid info; the desc pointer lives as long as the info.
        let desc = unsafe { (api.get_desc)(info.ptr) };
        let child = |parent: XmlPtr, k: &str| -> Result<XmlPtr, LslError> {
            let k = cstring("metadata key", k)?;
            // SAFETY: valid element, NUL-terminated name.
            Ok(unsafe { (api.append_child)(parent, k.as_ptr()) })
        };
        let value = |parent: XmlPtr, k: &str, v: &str| -> Result<(), LslError> {
            let (k, v) = (cstring("metadata key", k)?, cstring("metadata value", v)?);
            // SAFETY: as above.
            unsafe { (api.append_child_value)(parent, k.as_ptr(), v.as_ptr()) };
            Ok(())
        };
        let chans = child(desc, "channels")?;
        for ch in &spec.channels {
            let e = child(chans, "channel")?;
            value(e, "label", &ch.label)?;
            value(e, "unit", &ch.unit)?;
            value(e, "type", &ch.kind)?;
        }
        for (k, v) in &spec.meta {
            value(desc, k, v)?;
        }
        // SAFETY: a valid info (copied by the outlet); one sample per chunk, 10 s buffered.
        let ptr = unsafe { (api.create_outlet)(info.ptr, 1, 10) };
        if ptr.is_null() {
            return Err(LslError::Call { stream: spec.name.clone(), what: "creating the outlet", code: 0 });
        }
        Ok(LslOutlet { lsl, ptr, name: spec.name.clone(), channels: spec.channels.len() })
    }

    /// Pushes one sample stamped `timestamp` (this machine's LSL clock). A sample of the wrong
    /// length is refused without calling liblsl; returns liblsl's error code otherwise.
    pub fn push(&self, sample: &[f32], timestamp: f64) -> Result<(), i32> {
        if sample.len() != self.channels {
            return Err(LSL_ARGUMENT_ERROR);
        }
        // SAFETY: `channels` floats, as the outlet was created with.
        match unsafe { (self.lsl.api.push_sample_ft)(self.ptr, sample.as_ptr(), timestamp) } {
            0 => Ok(()),
            e => Err(e),
        }
    }

    /// The outlet's name.
    pub fn name(&self) -> &str {
        &self.name
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_library_says_where_it_looked_and_how_to_get_one() {
        let e = Lsl::load(Some(Path::new("/nonexistent/liblsl.so")), Some("/also/not/here.so".into())).unwrap_err();
        let s = e.to_string();
        assert!(s.contains("lsl.library = /nonexistent/liblsl.so") && !s.contains("/also/not/here.so"), "the configured path wins: {s}");
        assert!(s.contains("pip install pylsl==1.18.6") && s.contains("site-packages/pylsl/lib/liblsl.so") && s.contains(LIBLSL_ENV), "{s}");
        let e = Lsl::load(None, Some("/also/not/here.so".into())).unwrap_err().to_string();
        assert!(e.contains("EMG_HAND_LIBLSL=/also/not/here.so"), "{e}");
    }

    #[test]
    fn queries_describe_themselves() {
        let q = LslQuery { name: Some("EMG".into()), stream_type: None, source_id: Some("dev1".into()), hostname: None };
        assert_eq!(q.to_string(), "name \"EMG\" and source_id \"dev1\"");
        assert_eq!(LslQuery::default().to_string(), "no property (name, type or source_id needed)");
    }

    #[test]
    fn errors_name_the_stream_and_both_figures() {
        let e = LslError::ChannelCount { stream: "\"amp\"".into(), found: 16, expected: 8 };
        assert_eq!(e.to_string(), "LSL stream \"amp\" has 16 channels, the model expects 8");
        let e = LslError::SampleRate { stream: "\"amp\"".into(), found: 1000.0, expected: 2000.0 };
        assert_eq!(e.to_string(), "LSL stream \"amp\" has a nominal rate of 1000 samples/s, the model expects 2000");
        assert!(!e.is_transient() && LslError::Lost { stream: "x".into() }.is_transient());
    }
}
