//! What an LSL source has seen, in atomics anyone may read.

use std::sync::atomic::{AtomicU64, Ordering};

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
    pub(super) fn new() -> Self {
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

    pub(super) fn add_latency(&self, ns: u64) {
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
