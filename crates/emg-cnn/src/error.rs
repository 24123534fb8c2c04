//! Errors. Load-time errors name the file and the tensor or field; run-time errors are small
//! `Copy` values that never allocate.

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
