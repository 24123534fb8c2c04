//! A short, stable fingerprint of a file, for session metadata.

/// A short, stable fingerprint of a file (FNV-1a, 64 bit), for session metadata.
/// Read in blocks: the file is not held a second time beside the model loaded from it.
pub fn file_fingerprint(path: &std::path::Path) -> String {
    use std::io::Read;
    let hash = || -> std::io::Result<u64> {
        let mut f = std::fs::File::open(path)?;
        let mut block = vec![0u8; 1 << 16];
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        loop {
            let n = match f.read(&mut block) {
                Ok(0) => return Ok(h),
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e),
            };
            for &b in &block[..n] {
                h ^= u64::from(b);
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        }
    };
    match hash() {
        Ok(h) => format!("fnv1a64:{h:016x}"),
        Err(e) => format!("unreadable: {e}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Read in blocks, the fingerprint is FNV-1a of the whole file (a known value, and a file
    /// across the block boundary against the definition).
    #[test]
    fn the_fingerprint_is_fnv1a_of_the_whole_file() {
        let p = std::env::temp_dir().join(format!("emg-daemon-fingerprint-{}", std::process::id()));
        std::fs::write(&p, b"a").unwrap();
        assert_eq!(file_fingerprint(&p), "fnv1a64:af63dc4c8601ec8c");
        let bytes: Vec<u8> = (0..200_003u32).map(|i| (i * 31 % 251) as u8).collect();
        std::fs::write(&p, &bytes).unwrap();
        let h = bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3));
        assert_eq!(file_fingerprint(&p), format!("fnv1a64:{h:016x}"));
        std::fs::remove_file(&p).unwrap();
        assert!(file_fingerprint(&p).starts_with("unreadable: "));
    }
}
