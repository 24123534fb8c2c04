//! Errors. Load-time errors name the file and the tensor or field; run-time errors are small
//! `Copy` values that never allocate.

use crate::limits::{human, load_peak, total_text};

fn peak_text(parts: &[u64; 5]) -> String {
    match load_peak(parts) {
        Some(t) => format!("{t} bytes ({})", human(t)),
        None => format!("more than {} bytes", u64::MAX),
    }
}
use crate::spec::SpecError;

/// A weights file (or an in-memory set of tensors) that cannot become a [`crate::Model`].
///
/// Every variant carries `file`: the path as given, or `<memory>` for tensors handed over
/// directly. The message is one line, e.g.
/// `w.safetensors: tensor layers.3.weight has shape [16, 512, 512], expected [8, 512, 512]`.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The file could not be read or written.
    #[error("{file}: {source}")]
    Io {
        /// Path.
        file: String,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// Not a valid safetensors file (truncated, bad header, overlapping offsets...).
    #[error("{file}: not a valid safetensors file: {reason}")]
    Format {
        /// Path.
        file: String,
        /// What the parser said.
        reason: String,
    },
    /// A metadata field is missing or wrong.
    #[error("{file}: metadata field `{field}`: {reason}")]
    Metadata {
        /// Path.
        file: String,
        /// Metadata key.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// The architecture in the metadata cannot be run.
    #[error("{file}: architecture: {source}")]
    Spec {
        /// Path.
        file: String,
        /// What is wrong.
        #[source]
        source: SpecError,
    },
    /// A tensor the architecture needs is absent.
    #[error("{file}: tensor {tensor} is missing (expected shape {expected:?})")]
    MissingTensor {
        /// Path.
        file: String,
        /// Tensor name.
        tensor: String,
        /// Shape the architecture implies.
        expected: Vec<usize>,
    },
    /// A tensor the architecture does not use is present: the file and its metadata disagree.
    #[error("{file}: tensor {tensor} is not used by the architecture in the metadata")]
    UnexpectedTensor {
        /// Path.
        file: String,
        /// Tensor name.
        tensor: String,
    },
    /// A tensor has the wrong shape.
    #[error("{file}: tensor {tensor} has shape {found:?}, expected {expected:?}")]
    Shape {
        /// Path.
        file: String,
        /// Tensor name.
        tensor: String,
        /// Shape the architecture implies.
        expected: Vec<usize>,
        /// Shape in the file.
        found: Vec<usize>,
    },
    /// A tensor has an unsupported element type.
    #[error("{file}: tensor {tensor} has dtype {found}, expected F32, F16 or BF16")]
    Dtype {
        /// Path.
        file: String,
        /// Tensor name.
        tensor: String,
        /// Dtype in the file.
        found: String,
    },
    /// A tensor holds NaN or infinity.
    #[error("{file}: tensor {tensor} holds a non-finite value {value} at flat index {index}")]
    NonFinite {
        /// Path.
        file: String,
        /// Tensor name.
        tensor: String,
        /// Flat (row-major) index of the first bad element.
        index: usize,
        /// The value (NaN or +-inf).
        value: f32,
    },
    /// The file changed while it was read (written in place: `rsync --inplace`, an editor that
    /// saves over it): what was read may be a mix of two files, so none of it is used.
    #[error("{file}: the file changed while it was read ({what}); nothing of it was used: write the new file beside it and rename it over the old one, then load again")]
    Changed {
        /// Path.
        file: String,
        /// What differed: size, modification or change time.
        what: String,
    },
    /// The file is larger than [`crate::LoadLimits::max_bytes`] (checked before reading it).
    #[error("{file}: the file is {bytes} bytes ({}), above the limit of {limit} bytes ({}, LoadLimits::max_bytes)", human(*.bytes), human(*.limit))]
    FileTooLarge {
        /// Path.
        file: String,
        /// File size (or the bytes read before giving up).
        bytes: u64,
        /// The limit.
        limit: u64,
    },
    /// The safetensors JSON header is larger than [`crate::LoadLimits::max_header_bytes`].
    #[error("{file}: the safetensors header is {bytes} bytes, above the limit of {limit} bytes (LoadLimits::max_header_bytes)")]
    HeaderTooLarge {
        /// Path.
        file: String,
        /// Header length the file declares.
        bytes: u64,
        /// The limit.
        limit: u64,
    },
    /// Loading would hold more than [`crate::LoadLimits::max_bytes`] at its peak: checked from
    /// the header before anything is decoded or allocated.
    #[error(
        "{file}: loading it would hold {} at its peak (decoding: the file {} + parameters {}; probing: parameters + one packed copy {} + session scratch {} + the probe window {}), above the limit of {limit} bytes ({}, LoadLimits::max_bytes)",
        peak_text(parts), human(parts[0]), human(parts[1]), human(parts[2]), human(parts[3]), human(parts[4]), human(*.limit)
    )]
    PeakTooLarge {
        /// Path.
        file: String,
        /// Bytes of the file, the parameters, one packed copy, a session's scratch, the probe window.
        parts: [u64; 5],
        /// The limit.
        limit: u64,
    },
    /// The architecture needs more memory than [`crate::LoadLimits::max_bytes`]: checked from
    /// the metadata before any tensor is decoded or any buffer allocated.
    #[error(
        "{file}: the model needs {} (parameters {param_bytes} bytes + session scratch {scratch_bytes_per_window} bytes per window x {max_batch}), above the limit of {limit} bytes ({}, LoadLimits::max_bytes)",
        total_text(*.param_bytes, *.scratch_bytes_per_window, *.max_batch), human(*.limit)
    )]
    TooLarge {
        /// Path.
        file: String,
        /// Parameters as f32.
        param_bytes: u64,
        /// Scratch of a session per window.
        scratch_bytes_per_window: u64,
        /// Windows the check was made for (1 at load).
        max_batch: usize,
        /// The limit.
        limit: u64,
    },
    /// One window needs more operations than [`crate::LoadLimits::max_flops`].
    #[error("{file}: one window needs {flops} floating-point operations, above the limit of {limit} (LoadLimits::max_flops)")]
    TooManyFlops {
        /// Path.
        file: String,
        /// Operations per window.
        flops: u64,
        /// The limit.
        limit: u64,
    },
    /// Every weight is finite, but the forward pass on a probe window at load is not (weights
    /// so large that activations overflow f32, for instance).
    #[error("{file}: outputs are not finite on a probe window ({probe}): output {index} is {value}")]
    NonFiniteOutput {
        /// Path.
        file: String,
        /// Which probe window (`zeros`, `pseudo-random`, ... at the largest amplitude, at both rails).
        probe: &'static str,
        /// First bad output.
        index: usize,
        /// Its value.
        value: f32,
    },
}

/// A [`crate::Session`] that cannot be built. Nothing was allocated when this is returned for a
/// size reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SessionError {
    /// Parameters plus scratch for `max_batch` windows exceed the model's
    /// [`crate::LoadLimits::max_bytes`] (or overflow a `u64`).
    #[error(
        "session: max_batch {max_batch} needs {} (parameters {param_bytes} bytes + scratch {scratch_bytes_per_window} bytes per window x max_batch {max_batch}), above the limit of {limit} bytes ({}, LoadLimits::max_bytes); the most that fits is max_batch {}",
        total_text(*.param_bytes, *.scratch_bytes_per_window, *.max_batch), human(*.limit),
        crate::Footprint { param_bytes: *.param_bytes, scratch_bytes_per_window: *.scratch_bytes_per_window, flops_per_window: 0 }.max_batch_within(*.limit)
    )]
    TooLarge {
        /// Windows asked for.
        max_batch: usize,
        /// Parameters as f32.
        param_bytes: u64,
        /// Scratch per window.
        scratch_bytes_per_window: u64,
        /// The limit.
        limit: u64,
    },
    /// More threads than [`crate::MAX_THREADS`].
    #[error("session: threads {threads} is above the limit of {max}")]
    Threads {
        /// Threads asked for.
        threads: usize,
        /// The limit.
        max: usize,
    },
    /// The configuration asks for a kernel this CPU cannot run, or for a kernel and a
    /// precision that do not go together (AMX computes bf16 only).
    #[error("session: kernel {kernel:?} at precision {precision:?}: {reason}")]
    Kernel {
        /// Kernel asked for.
        kernel: crate::Kernel,
        /// Precision asked for.
        precision: crate::Precision,
        /// Why it cannot run.
        reason: &'static str,
    },
    /// The system refused the scratch allocation (within the limits, but not available).
    #[error("session: could not allocate {bytes} bytes ({}) of scratch for max_batch {max_batch}", human(*.bytes))]
    Alloc {
        /// Windows asked for.
        max_batch: usize,
        /// Bytes of the buffer that failed.
        bytes: u64,
    },
}

/// A call that cannot run. Never allocates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum RunError {
    /// The input slice does not hold `batch` windows of the model's shape.
    #[error("input holds {found} floats, expected {expected} ({batch} window(s) of {time} x {channels})")]
    InputLength {
        /// Floats given.
        found: usize,
        /// Floats expected.
        expected: usize,
        /// Windows requested.
        batch: usize,
        /// Samples per window.
        time: usize,
        /// Channels.
        channels: usize,
    },
    /// The output slice has the wrong length.
    #[error("output holds {found} floats, expected {expected} ({batch} x {classes})")]
    OutputLength {
        /// Floats given.
        found: usize,
        /// Floats expected.
        expected: usize,
        /// Windows requested.
        batch: usize,
        /// Classes.
        classes: usize,
    },
    /// More windows than the session was created for.
    #[error("batch of {found} windows exceeds the session's max_batch {max}")]
    BatchTooLarge {
        /// Windows requested.
        found: usize,
        /// Session capacity.
        max: usize,
    },
    /// The timing slice of [`crate::Session::run_timed`] has the wrong length.
    #[error("timing slice holds {found} entries, expected {expected} (one per conv/dense layer)")]
    TimesLength {
        /// Entries given.
        found: usize,
        /// Compute steps.
        expected: usize,
    },
    /// A batch of zero windows.
    #[error("batch of 0 windows")]
    EmptyBatch,
}
