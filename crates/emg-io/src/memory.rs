//! What the machine can give: reading a file whose contents expand (a compressed session) is
//! bounded by it, so that a crafted or oversized file is refused, named, instead of ending the
//! process in an allocation failure or the OOM killer.

/// The memory the kernel estimates it can give without swapping (`MemAvailable` of
/// /proc/meminfo), in bytes; `None` where /proc says nothing readable (another OS, a sandbox).
pub fn available_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let value = text.lines().find_map(|l| l.strip_prefix("MemAvailable:"))?;
    let kb: u64 = value.trim().trim_end_matches("kB").trim().parse().ok()?;
    kb.checked_mul(1024)
}

/// `bytes` for a message, in MB with one decimal.
pub(crate) fn mb(bytes: u64) -> String {
    format!("{:.1} MB", bytes as f64 / 1e6)
}

#[cfg(test)]
mod tests {
    #[test]
    fn linux_says_how_much_is_available() {
        if cfg!(target_os = "linux") && std::path::Path::new("/proc/meminfo").exists() {
            let n = super::available_bytes().expect("MemAvailable in /proc/meminfo");
            assert!(n > 1 << 20, "{n} bytes available");
        }
        assert_eq!(super::mb(1_260_000), "1.3 MB");
    }
}
