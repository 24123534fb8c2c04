//! An LSL stream of EMG as a source: buffers sized at open, a read allocates nothing.

use std::ffi::c_ulong;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::clock::{ClockMap, SenderClock};
use super::error::LslError;
use super::ffi::{Info, Inlet, Lsl, LSL_ARGUMENT_ERROR, LSL_LOST_ERROR, LSL_TIMEOUT_ERROR};
use super::resolve::{resolve_all, resolve_one, LslQuery};
use super::stats::LslStats;
use crate::stream::{Chunk, Label, Source, StreamInfo};

/// Frames one read can deliver at most (buffers are sized for this once, at open).
pub const MAX_READ_FRAMES: usize = 1024;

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
    model: Option<SenderClock>,
    /// Start of the span the rate is measured over (sender's clock).
    span: Option<SenderClock>,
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
                self.model = Some(SenderClock { seq, t });
                self.span = Some(SenderClock { seq, t });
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
            self.model = Some(SenderClock { seq, t });
            self.span = Some(SenderClock { seq, t });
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
