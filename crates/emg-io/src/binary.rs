//! Raw binary trials: a file of samples with no header (`classe_13.dat`: int16, 8 channels,
//! frame after frame), read by its stated type, byte order, channels and layout into mV, for
//! [`crate::csv_import`] beside CSV. The file's length must be whole frames; it is read through
//! the same memory bound as CSV, so a device or a huge file is refused before it is read.

use std::path::Path;

use crate::stream::StreamInfo;

/// A sample's type in the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    /// Signed 8-bit.
    I8,
    /// Unsigned 8-bit.
    U8,
    /// Signed 16-bit.
    I16,
    /// Unsigned 16-bit.
    U16,
    /// Signed 32-bit.
    I32,
    /// 32-bit float.
    F32,
    /// 64-bit float.
    F64,
}

impl Dtype {
    /// Every type, for messages.
    pub const ALL: [Dtype; 7] = [Dtype::I8, Dtype::U8, Dtype::I16, Dtype::U16, Dtype::I32, Dtype::F32, Dtype::F64];

    /// From NumPy's names (`int16`, `float32`, ...) or the short ones (`i16`, `f32`, ...).
    pub fn parse(name: &str) -> Option<Dtype> {
        Dtype::ALL.into_iter().find(|d| name == d.name() || name == d.short())
    }

    /// NumPy's name.
    pub fn name(self) -> &'static str {
        ["int8", "uint8", "int16", "uint16", "int32", "float32", "float64"][self as usize]
    }

    fn short(self) -> &'static str {
        ["i8", "u8", "i16", "u16", "i32", "f32", "f64"][self as usize]
    }

    /// Bytes per sample.
    pub fn size(self) -> usize {
        [1, 1, 2, 2, 4, 4, 8][self as usize]
    }

    /// Whether its samples are whole numbers (ADC counts).
    pub fn is_integer(self) -> bool {
        !matches!(self, Dtype::F32 | Dtype::F64)
    }

    fn read(self, b: &[u8], big: bool) -> f64 {
        macro_rules! num {
            ($t:ty, $n:expr) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(b);
                f64::from(if big { <$t>::from_be_bytes(a) } else { <$t>::from_le_bytes(a) })
            }};
        }
        match self {
            Dtype::I8 => f64::from(b[0] as i8),
            Dtype::U8 => f64::from(b[0]),
            Dtype::I16 => num!(i16, 2),
            Dtype::U16 => num!(u16, 2),
            Dtype::I32 => num!(i32, 4),
            Dtype::F32 => num!(f32, 4),
            Dtype::F64 => {
                let mut a = [0u8; 8];
                a.copy_from_slice(b);
                if big {
                    f64::from_be_bytes(a)
                } else {
                    f64::from_le_bytes(a)
                }
            }
        }
    }
}

/// How a file's samples are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// Frame after frame: all channels of a sample instant together (interleaved).
    Frames,
    /// Channel after channel: every sample of channel 0, then of channel 1, ...
    Channels,
}

/// How to read the files.
#[derive(Debug, Clone, PartialEq)]
pub struct BinaryOptions {
    /// Sample type.
    pub dtype: Dtype,
    /// Big-endian (most files are little).
    pub big_endian: bool,
    /// Channels per frame.
    pub channels: usize,
    /// Interleaved or channel after channel.
    pub layout: Layout,
    /// The file's rate, Hz (before `decimate`).
    pub sample_rate_hz: f64,
    /// Keep one frame in `decimate`.
    pub decimate: usize,
    /// Multiply every sample by this to get mV.
    pub scale_to_mv: f64,
}

/// One file read: its stream and its samples, channels-last, mV.
#[derive(Debug, Clone, PartialEq)]
pub struct BinaryTrial {
    /// Channels and rate (after decimation), mV.
    pub info: StreamInfo,
    /// `frames * channels` samples.
    pub data: Vec<f32>,
}

/// Reads `path` by `opts`; errors name the file and what does not fit.
pub fn read_trial(path: &Path, opts: &BinaryOptions) -> Result<BinaryTrial, String> {
    let file = path.display();
    if opts.channels == 0 || opts.channels > crate::mcap_io::MAX_RAW_CHANNELS as usize {
        return Err(format!("channels: must be in 1..={}, found {}", crate::mcap_io::MAX_RAW_CHANNELS, opts.channels));
    }
    if opts.decimate == 0 {
        return Err("decimate must be >= 1, found 0".into());
    }
    if !(opts.scale_to_mv.is_finite() && opts.scale_to_mv != 0.0) {
        return Err(format!("scale must be a non-zero number, found {}", opts.scale_to_mv));
    }
    let bytes = read_bounded(path).map_err(|e| format!("{file}: {e}"))?;
    let frame_bytes = opts.dtype.size() * opts.channels;
    if bytes.is_empty() {
        return Err(format!("{file}: no samples"));
    }
    if !bytes.len().is_multiple_of(frame_bytes) {
        return Err(format!(
            "{file}: {} bytes are not whole frames of {} {} channels ({frame_bytes} bytes each; {} left over): another type or channel count?",
            bytes.len(),
            opts.channels,
            opts.dtype.name(),
            bytes.len() % frame_bytes
        ));
    }
    let frames = bytes.len() / frame_bytes;
    let (c, size) = (opts.channels, opts.dtype.size());
    let kept = frames.div_ceil(opts.decimate);
    let mut data = Vec::with_capacity(kept * c);
    for f in (0..frames).step_by(opts.decimate) {
        for ch in 0..c {
            let at = match opts.layout {
                Layout::Frames => (f * c + ch) * size,
                Layout::Channels => (ch * frames + f) * size,
            };
            let v = opts.dtype.read(&bytes[at..at + size], opts.big_endian) * opts.scale_to_mv;
            if !(v.is_finite() && v.abs() <= f64::from(f32::MAX)) {
                return Err(format!("{file}: frame {f}, channel {ch}: {v} is not a finite number of mV (a float file of another type or byte order?)"));
            }
            data.push(v as f32);
        }
    }
    let info = StreamInfo { channels: c, sample_rate_hz: opts.sample_rate_hz / opts.decimate as f64, units: crate::session_desc::SESSION_UNITS.into() };
    Ok(BinaryTrial { info, data })
}

/// The file's bytes, through the memory bound CSV files are read with.
fn read_bounded(path: &Path) -> Result<Vec<u8>, String> {
    use std::io::Read;
    let limits = crate::mcap_io::ReadLimits::from_available_memory();
    // Each sample becomes an f32 of at most four times a byte's size.
    let most = limits.max_bytes / 5;
    let f = std::fs::File::open(path).map_err(|e| e.to_string())?;
    let mut bytes = Vec::new();
    f.take(most.saturating_add(1)).read_to_end(&mut bytes).map_err(|e| e.to_string())?;
    if bytes.len() as u64 > most {
        return Err(format!("more than {} bytes: with its samples, more than a read may take ({}); not read", most, limits.basis));
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts(dtype: Dtype, layout: Layout) -> BinaryOptions {
        BinaryOptions { dtype, big_endian: false, channels: 2, layout, sample_rate_hz: 200.0, decimate: 1, scale_to_mv: 0.5 }
    }

    fn file(name: &str, bytes: &[u8]) -> std::path::PathBuf {
        let p = std::env::temp_dir().join(format!("emg-io-bin-{}-{name}", std::process::id()));
        std::fs::write(&p, bytes).unwrap();
        p
    }

    #[test]
    fn samples_are_read_by_type_order_and_layout_into_mv() {
        let v: Vec<i16> = vec![1, -2, 3, -4, 5, -6];
        let le: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        let p = file("le", &le);
        let t = read_trial(&p, &opts(Dtype::I16, Layout::Frames)).unwrap();
        assert_eq!((t.info.channels, t.data.as_slice()), (2, [0.5, -1.0, 1.5, -2.0, 2.5, -3.0].as_slice()));
        let t = read_trial(&p, &opts(Dtype::I16, Layout::Channels)).unwrap();
        assert_eq!(t.data, [0.5, -2.0, -1.0, 2.5, 1.5, -3.0], "channel 0 is the first three samples");
        let be: Vec<u8> = v.iter().flat_map(|x| x.to_be_bytes()).collect();
        let t = read_trial(&file("be", &be), &BinaryOptions { big_endian: true, decimate: 2, ..opts(Dtype::I16, Layout::Frames) }).unwrap();
        assert_eq!((t.data.as_slice(), t.info.sample_rate_hz), ([0.5, -1.0, 2.5, -3.0].as_slice(), 100.0));
        let f: Vec<u8> = [0.25f32, -0.5].iter().flat_map(|x| x.to_le_bytes()).collect();
        assert_eq!(read_trial(&file("f32", &f), &opts(Dtype::F32, Layout::Frames)).unwrap().data, [0.125, -0.25]);
        assert_eq!(Dtype::parse("int16"), Some(Dtype::I16));
        assert_eq!(Dtype::parse("u8"), Some(Dtype::U8));
        assert_eq!(Dtype::parse("int64"), None);
    }

    #[test]
    fn files_that_are_not_whole_frames_or_finite_are_refused_naming_the_file() {
        let p = file("odd", &[0u8; 6]);
        let e = read_trial(&p, &BinaryOptions { channels: 4, ..opts(Dtype::I16, Layout::Frames) }).unwrap_err();
        assert!(e.contains("6 bytes are not whole frames of 4 int16 channels (8 bytes each; 6 left over)") && e.contains(&p.display().to_string()), "{e}");
        let e = read_trial(&file("empty", &[]), &opts(Dtype::I16, Layout::Frames)).unwrap_err();
        assert!(e.ends_with("no samples"), "{e}");
        let nan: Vec<u8> = [f32::NAN, 1.0].iter().flat_map(|x| x.to_le_bytes()).collect();
        let e = read_trial(&file("nan", &nan), &opts(Dtype::F32, Layout::Frames)).unwrap_err();
        assert!(e.contains("frame 0, channel 0: NaN is not a finite number of mV"), "{e}");
        assert!(read_trial(Path::new("/nonexistent/x.dat"), &opts(Dtype::I16, Layout::Frames)).unwrap_err().starts_with("/nonexistent/x.dat: "));
    }
}
