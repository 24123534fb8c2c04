use super::frame::crc32;
use super::schema::check_raw;
use super::*;
use crate::stream::StreamInfo;

/// What replay, calibration and training compute from a raw chunk cannot overflow or read a
/// label as something else: such chunks are refused, naming the field.
#[test]
fn a_raw_chunk_with_a_sample_past_the_f32_range_is_refused_naming_it() {
    let json = r#"{"timestamp_ns":0,"seq":0,"frames":2,"channels":2,"sample_rate_hz":2000.0,"data":[0.1,1e39,0.2,0.3],"labels":[-1,-1],"mean_abs":[0.1,0.1]}"#;
    let r: RawChunkMsg = serde_json::from_str(json).unwrap();
    assert_eq!(check_raw(&r), Err("sample 1 (frame 0, channel 1) is inf: not a finite number of mV".to_string()));
}

#[test]
fn a_raw_chunk_whose_time_overflows_or_whose_labels_are_not_classes_is_refused() {
    let ok = RawChunkMsg { seq: 0, timestamp_ns: 0, sample_rate_hz: 2000.0, channels: 2, frames: 3, data: vec![0.0; 6], labels: vec![-1, 0, 255], mean_abs: vec![0.0; 2] };
    assert_eq!(check_raw(&ok), Ok(()));
    let late = RawChunkMsg { timestamp_ns: u64::MAX - 1000, ..ok.clone() };
    assert_eq!(check_raw(&late), Err(format!("timestamp_ns {} + 3 frames at 2000 Hz overflows", u64::MAX - 1000)));
    let slow = RawChunkMsg { sample_rate_hz: 1e-300, ..ok.clone() };
    assert!(check_raw(&slow).unwrap_err().starts_with("timestamp_ns 0 + 3 frames at 0.000"), "{:?}", check_raw(&slow));
    for (bad, at) in [(-2, 0), (256, 2)] {
        let mut l = ok.clone();
        l.labels[at] = bad;
        assert_eq!(check_raw(&l), Err(format!("label {bad} at frame {at} (-1 for none, or a class 0 to 255)")));
    }
}

/// A small file that decodes to much more (zstd makes a flat signal tiny) is refused past
/// the bound, naming the file and where, not read until an allocation fails; within the
/// bound the same file reads whole.
#[test]
fn a_read_that_would_hold_more_than_its_bound_is_refused_naming_where() {
    use crate::session_write::{write_session, WriteOptions};
    let p = std::env::temp_dir().join(format!("emg-io-read-limits-{}.mcap", std::process::id()));
    let frames = 2000 * 30;
    let info = StreamInfo { channels: 8, sample_rate_hz: 2000.0, units: "mV".into() };
    write_session(&p, &info, &vec![0.0; frames * 8], &vec![Some(3); frames], None, &WriteOptions::default()).unwrap();
    let file = std::fs::metadata(&p).unwrap().len();
    let whole = read_session_with(&p, &ReadLimits { max_bytes: u64::MAX, basis: "none".into() }).unwrap();
    assert_eq!(whole.raw().map(|r| r.frames as usize).sum::<usize>(), frames);
    let held: u64 = whole.messages.iter().map(|(_, m)| m.memory_bytes()).sum();
    assert!(held > 4 * file, "{held} bytes decoded from a {file}-byte file: the case this guards");
    let limits = |max_bytes| ReadLimits { max_bytes, basis: "the test's bound".into() };
    assert!(read_session_with(&p, &limits(file + held + (64 << 20))).is_ok(), "the file, its messages and one chunk fit");
    match read_session_with(&p, &limits(file + held / 2)) {
        Err(e @ McapIoError::TooLarge { .. }) => {
            let m = e.to_string();
            assert!(m.starts_with(&format!("{}: reading it would hold at least ", p.display())), "{m}");
            assert!(m.contains("at offset") && m.contains("the test's bound"), "{m}");
        }
        other => panic!("{other:?}"),
    }
    match read_session_with(&p, &limits(file - 1)) {
        Err(McapIoError::TooLarge { needed, what, .. }) => assert_eq!((needed, what), (file, format!("the file itself is {file} bytes"))),
        other => panic!("{other:?}"),
    }
    // The default bound is half of what the machine has available: this file fits.
    assert!(read_session(&p).is_ok());
    std::fs::remove_file(&p).unwrap();
}

#[test]
fn crc32_is_the_mcap_one() {
    assert_eq!(crc32(b""), 0);
    assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    // Every length around the eight-byte steps, against the bitwise definition.
    let data: Vec<u8> = (0..100u32).map(|i| (i * 37 + 11) as u8).collect();
    for n in 0..data.len() {
        let mut c = !0u32;
        for &b in &data[..n] {
            c ^= u32::from(b);
            for _ in 0..8 {
                c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
            }
        }
        assert_eq!(crc32(&data[..n]), !c, "{n} bytes");
    }
}
