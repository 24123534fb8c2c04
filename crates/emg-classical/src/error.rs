//! What fitting and loading refuse, naming the file, the field and the value.

use std::path::PathBuf;

/// Why a model could not be fitted.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FitError {
    /// Windows and labels disagree, or a window has the wrong length.
    #[error("{0}")]
    Shape(String),
    /// A class with too few windows to estimate what the classifier needs.
    #[error("class {index} ({name:?}) has {windows} windows; {classifier} needs at least {needed} per class")]
    TooFew {
        /// Class index.
        index: usize,
        /// Class name.
        name: String,
        /// Windows found.
        windows: usize,
        /// Classifier kind.
        classifier: &'static str,
        /// Windows needed.
        needed: usize,
    },
    /// A label outside the class list.
    #[error("window {window} has label {label}, the model has {classes} classes")]
    Label {
        /// Window index.
        window: usize,
        /// Its label.
        label: usize,
        /// Classes.
        classes: usize,
    },
    /// A parameter outside its range.
    #[error("{field} must be {range}, found {value}")]
    Range {
        /// Field name.
        field: &'static str,
        /// The range that works.
        range: &'static str,
        /// What was given.
        value: String,
    },
    /// A feature that is not finite (a window with a non-finite sample).
    #[error("window {window}: feature {feature} is {value}, not a finite number (a sample in the window is not finite)")]
    NotFinite {
        /// Window index.
        window: usize,
        /// Feature index.
        feature: usize,
        /// The value.
        value: f64,
    },
    /// A covariance that cannot be inverted even with the ridge.
    #[error("the {what} covariance cannot be inverted (features that never vary; more shrinkage may help)")]
    Singular {
        /// Which covariance.
        what: String,
    },
}

/// Why a model file was refused.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// Reading or writing the file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The file is not a classical model, or a field is missing or wrong.
    #[error("{path}: {field}: {why}")]
    Field {
        /// The file.
        path: PathBuf,
        /// The metadata key or tensor name.
        field: String,
        /// What is wrong with it.
        why: String,
    },
    /// The file is larger than a classical model can be.
    #[error("{path}: {bytes} bytes, a classical model file is at most {limit} bytes")]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// Its size.
        bytes: u64,
        /// The limit.
        limit: u64,
    },
    /// The file changed while it was read.
    #[error("{path}: the file changed while it was read (written in place?); read again once the writer is done")]
    Changed {
        /// The file.
        path: PathBuf,
    },
}
