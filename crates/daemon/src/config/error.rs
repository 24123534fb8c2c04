//! A configuration that cannot be used, naming the file, line and field.

/// A configuration that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// Unreadable, or not TOML of the configuration's shape.
    #[error(transparent)]
    File(#[from] aggregator::text_file::FileError),
    /// A value out of range.
    #[error("{file}: field `{field}`: {reason}")]
    Value {
        /// Path (or `<command line>`).
        file: String,
        /// Dotted field name.
        field: &'static str,
        /// Why.
        reason: String,
    },
}
