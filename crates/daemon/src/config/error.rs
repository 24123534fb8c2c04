//! A configuration that cannot be used, naming the file, line and field.

/// A configuration that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// Unreadable.
    #[error("{file}: {reason}")]
    Io {
        /// Path.
        file: String,
        /// OS error.
        reason: String,
    },
    /// TOML syntax, an unknown field, or a wrong type.
    #[error("{file}:{line}: {reason}")]
    Parse {
        /// Path.
        file: String,
        /// 1-based line.
        line: usize,
        /// Parser message.
        reason: String,
    },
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
