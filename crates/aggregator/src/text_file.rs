//! Reading a settings file (a look-up table, a daemon configuration) whole, with a bound: a
//! path that names `/dev/zero`, a FIFO or a multi-gigabyte file by mistake is refused, named,
//! instead of growing a string until the allocation aborts the process.

use std::io::Read;
use std::path::Path;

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
}
