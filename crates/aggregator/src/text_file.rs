//! Reading a settings file (a look-up table, a daemon configuration) whole, with a bound: a
//! path that names `/dev/zero`, a FIFO or a multi-gigabyte file by mistake is refused, named,
//! instead of growing a string until the allocation aborts the process.

use std::io::Read;
use std::path::Path;

/// A settings file that cannot be read or is not TOML of the expected shape, naming the file
/// (and the line). The look-up table's and the daemon configuration's errors carry it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FileError {
    /// Unreadable, oversized or not UTF-8.
    #[error("{file}: {reason}")]
    Io {
        /// Path.
        file: String,
        /// OS error or what else is wrong.
        reason: String,
    },
    /// TOML syntax, an unknown / missing field, or a wrong type.
    #[error("{file}:{line}: {reason}")]
    Parse {
        /// Path.
        file: String,
        /// 1-based line.
        line: usize,
        /// Parser message.
        reason: String,
    },
}

/// The text of the settings file at `path`, or a [`FileError::Io`] naming it.
pub fn read(path: &Path) -> Result<String, FileError> {
    read_settings(path).map_err(|reason| FileError::Io { file: path.display().to_string(), reason })
}

/// 1-based line of byte `at` of `text` (the end, where `at` is past it).
pub fn line_of(text: &str, at: usize) -> usize {
    text.as_bytes()[..at.min(text.len())].iter().filter(|b| **b == b'\n').count() + 1
}

/// `e`, a TOML error in `text` of `file`, as a [`FileError::Parse`] at its line; `reason`
/// replaces the parser's message where given (one that names the field, say).
pub fn parse_error(file: &str, text: &str, e: &toml::de::Error, reason: Option<String>) -> FileError {
    let line = e.span().map_or(1, |s| line_of(text, s.start));
    FileError::Parse { file: file.to_string(), line, reason: reason.unwrap_or_else(|| e.message().to_string()) }
}

/// The most a settings file may hold: far above any table or configuration written by hand.
pub const MAX_SETTINGS_BYTES: u64 = 1 << 20;

/// The text of `path`, or the reason it is not read: the OS error, more than
/// [`MAX_SETTINGS_BYTES`], or bytes that are not UTF-8.
pub fn read_settings(path: &Path) -> Result<String, String> {
    let f = std::fs::File::open(path).map_err(|e| e.to_string())?;
    let mut bytes = Vec::new();
    f.take(MAX_SETTINGS_BYTES + 1).read_to_end(&mut bytes).map_err(|e| e.to_string())?;
    if bytes.len() as u64 > MAX_SETTINGS_BYTES {
        return Err(format!("more than {MAX_SETTINGS_BYTES} bytes, the most a settings file may hold: not read (is it the right file?)"));
    }
    String::from_utf8(bytes).map_err(|e| format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_endless_or_oversized_file_is_refused_and_a_small_one_read() {
        if Path::new("/dev/zero").exists() {
            let e = read_settings(Path::new("/dev/zero")).unwrap_err();
            assert!(e.starts_with("more than 1048576 bytes"), "{e}");
        }
        let p = std::env::temp_dir().join(format!("aggregator-settings-{}.toml", std::process::id()));
        std::fs::write(&p, "[voter]\nfifo = 5\n").unwrap();
        assert_eq!(read_settings(&p).unwrap(), "[voter]\nfifo = 5\n");
        std::fs::write(&p, b"fifo = \xff\n").unwrap();
        assert_eq!(read_settings(&p).unwrap_err(), "not UTF-8 text (byte 7)");
        std::fs::remove_file(&p).unwrap();
        assert!(read_settings(Path::new("/nonexistent/settings.toml")).unwrap_err().contains("No such file"));
    }

    #[test]
    fn a_file_error_names_the_file_and_the_line() {
        let e = read(Path::new("/nonexistent/t.toml")).unwrap_err();
        assert!(e.to_string().starts_with("/nonexistent/t.toml: No such file"), "{e}");
        let text = "a = 1\nb = = 2\n";
        let bad = toml::from_str::<toml::Table>(text).unwrap_err();
        assert_eq!(parse_error("t.toml", text, &bad, Some("why".into())), FileError::Parse { file: "t.toml".into(), line: 2, reason: "why".into() });
        assert_eq!((line_of(text, 0), line_of(text, 6), line_of(text, 999)), (1, 2, 3));
    }
}
