//! Resource limits for loading a model and sizing a session, and the [`Footprint`] they are
//! checked against.
//!
//! A weights file is untrusted input: its metadata alone decides how large the parameter
//! tensors, the session's scratch buffers and the per-window compute are. Every figure here is
//! computed with checked arithmetic from the checked [`ModelSpec::plan`] before anything is
//! allocated, and compared with a [`LoadLimits`]; a model or session above it is refused with an
//! error naming the file, the figure and the limit.

use crate::layout::layout;
use crate::spec::{ModelSpec, SpecError};

/// Default [`LoadLimits::max_bytes`]: 4 GiB.
pub const DEFAULT_MAX_BYTES: u64 = 4 << 30;
/// Default [`LoadLimits::max_flops`]: 32 GFLOP per window (Table I needs 1.17).
pub const DEFAULT_MAX_FLOPS: u64 = 32_000_000_000;
/// Default [`LoadLimits::max_header_bytes`]: 16 MiB (Table I's header is under 4 KiB).
pub const DEFAULT_MAX_HEADER_BYTES: u64 = 16 << 20;
/// Most threads a [`crate::Session`] accepts.
pub const MAX_THREADS: usize = 1024;

/// What a model may cost. [`crate::Model::load`] uses [`LoadLimits::DEFAULT`];
/// [`crate::Model::load_with_limits`] takes others. The model keeps its limits, and
/// [`crate::Session::try_new`] checks a session's size against the same `max_bytes`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoadLimits {
    /// Most bytes for the file itself (checked before it is read), and for the model's
    /// parameters (as f32) plus one session's scratch buffers (for one window at load, for
    /// `max_batch` windows in [`crate::Session::try_new`]). Transient copies while loading (the
    /// file bytes, the JSON header) come on top, at most about as much again.
    pub max_bytes: u64,
    /// Most floating-point operations per window (2 per multiply-add; see
    /// [`ModelSpec::flops`]). Bounds the cost of the probe pass at load, and of every window.
    pub max_flops: u64,
    /// Most bytes of the safetensors JSON header (tensor table and metadata).
    pub max_header_bytes: u64,
}

impl LoadLimits {
    /// 4 GiB, 32 GFLOP per window, 16 MiB of header.
    pub const DEFAULT: LoadLimits = LoadLimits { max_bytes: DEFAULT_MAX_BYTES, max_flops: DEFAULT_MAX_FLOPS, max_header_bytes: DEFAULT_MAX_HEADER_BYTES };
}

impl Default for LoadLimits {
    fn default() -> Self {
        LoadLimits::DEFAULT
    }
}

/// Memory and compute a model needs, from its spec alone.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Footprint {
    /// Parameters (weights and biases) as f32, in bytes.
    pub param_bytes: u64,
    /// Scratch of a [`crate::Session`] per window of `max_batch`, in bytes: every activation
    /// buffer between compute layers, padding included.
    pub scratch_bytes_per_window: u64,
    /// Floating-point operations per window.
    pub flops_per_window: u64,
}

impl Footprint {
    /// Scratch bytes of a session for `max_batch` windows; `None` if that overflows a `u64`.
    pub fn scratch_bytes(&self, max_batch: usize) -> Option<u64> {
        self.scratch_bytes_per_window.checked_mul(u64::try_from(max_batch).ok()?)
    }

    /// Parameters plus the scratch of one session for `max_batch` windows; `None` on overflow.
    pub fn total_bytes(&self, max_batch: usize) -> Option<u64> {
        self.param_bytes.checked_add(self.scratch_bytes(max_batch)?)
    }

    /// The largest `max_batch` whose [`Footprint::total_bytes`] is within `max_bytes`; 0 if not
    /// even one window fits.
    pub fn max_batch_within(&self, max_bytes: u64) -> usize {
        let Some(room) = max_bytes.checked_sub(self.param_bytes) else { return 0 };
        usize::try_from(room / self.scratch_bytes_per_window.max(1)).unwrap_or(usize::MAX)
    }
}

impl ModelSpec {
    /// Checks the spec ([`ModelSpec::plan`]) and computes what it costs, with checked
    /// arithmetic: an overflow is a [`SpecError`] naming the layer and field.
    pub fn footprint(&self) -> Result<Footprint, SpecError> {
        let plan = self.plan()?;
        footprint_of(self, &plan)
    }
}

/// [`ModelSpec::footprint`] for an already checked plan.
pub(crate) fn footprint_of(spec: &ModelSpec, plan: &[crate::spec::LayerPlan]) -> Result<Footprint, SpecError> {
    // `plan` checked every per-layer product and the parameter bytes.
    let params = plan.iter().map(crate::spec::LayerPlan::param_count).sum::<usize>() as u64;
    let param_bytes = params * 4;
    let flops_per_window = spec.flops()?;
    let (steps, slots, _) = layout(spec, plan);
    let mut floats = 0u64;
    for (i, slot) in slots.iter().enumerate() {
        // Slot i is the input of step i (the last one is the output).
        let layer = steps.get(i).map(|s| s.layer());
        floats = floats.checked_add(slot.window_stride as u64).ok_or_else(|| SpecError { layer, field: "layers", reason: "session scratch per window overflows".into() })?;
    }
    let scratch_bytes_per_window = floats.checked_mul(4).filter(|b| b.checked_add(param_bytes).is_some()).ok_or_else(|| SpecError {
        layer: None,
        field: "layers",
        reason: format!("session scratch per window ({floats} floats) in bytes overflows"),
    })?;
    Ok(Footprint { param_bytes, scratch_bytes_per_window, flops_per_window })
}

/// The peak a load holds, from its parts (the file, the parameters, one packed copy, a
/// session's scratch, the probe window): decoding holds the first two, probing the other four;
/// `None` on overflow.
pub(crate) fn load_peak(parts: &[u64; 5]) -> Option<u64> {
    let decoding = parts[0].checked_add(parts[1]);
    let probing = parts[1..].iter().try_fold(0u64, |a, &b| a.checked_add(b));
    decoding.zip(probing).map(|(d, p)| d.max(p))
}

/// `bytes` as a short human figure, e.g. `4.0 GiB`.
pub(crate) fn human(bytes: u64) -> String {
    const UNITS: [&str; 7] = ["B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"];
    let mut v = bytes as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < UNITS.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{bytes} B")
    } else {
        format!("{v:.1} {}", UNITS[u])
    }
}

/// `param + per_window * max_batch` as text, `more than 2^64 - 1` on overflow.
pub(crate) fn total_text(param_bytes: u64, per_window: u64, max_batch: usize) -> String {
    match per_window.checked_mul(max_batch as u64).and_then(|s| s.checked_add(param_bytes)) {
        Some(t) => format!("{t} bytes ({})", human(t)),
        None => format!("more than {} bytes", u64::MAX),
    }
}
