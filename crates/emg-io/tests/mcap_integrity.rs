//! Hostile and damaged MCAP sessions: chunk CRCs, record lengths, invalid messages, and a fuzz
//! test over mutated recordings. Nothing may panic or abort; a damaged chunk is reported by its
//! offset and skipped while the chunks after it are still read; a file with any damage never
//! claims to be complete.
//!
//! `EMG_FUZZ_CASES` sets the number of fuzz cases (default 300), `EMG_FUZZ_SEED` the seed.

// A test fails by panicking: unwrap, expect and panic are its asserts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

use emg_io::mcap_io::{read_session, Compression, RawChunkMsg, Recorder, ReplayError, ReplaySource, Session, CHANNELS};
use emg_io::sim::{Schedule, SimConfig, Simulator};
use emg_io::Source;

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("emg-io-integrity-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Records `seconds` of simulation, closing a chunk every `per_chunk` raw messages; the file
/// is finished, or left as a killed recorder leaves it.
fn record(path: &Path, seconds: f64, compression: Compression, finish: bool, per_chunk: u64) {
    let cfg = SimConfig { schedule: Schedule::Paper { reps: 1, hold_s: seconds / 15.0, rest_s: 0.0 }, ..SimConfig::default() };
    let mut sim = Simulator::new(cfg).unwrap();
    let info = sim.info().clone();
    let mut rec = Recorder::create(path, compression).unwrap();
    rec.metadata("session", BTreeMap::from([("software".to_string(), "integrity test".to_string())])).unwrap();
    let (mut buf, mut labels) = (vec![0.0f32; 20 * 8], vec![None; 20]);
    let mut k = 0u64;
    while let Some(c) = sim.read(&mut buf, &mut labels).unwrap() {
        rec.raw(&info, &c, &buf, &labels).unwrap();
        k += 1;
        if k.is_multiple_of(per_chunk) {
            rec.flush().unwrap();
        }
    }
    if finish {
        rec.finish().unwrap();
    } else {
        rec.flush().unwrap();
        std::mem::forget(rec); // as if killed: no summary, no footer
    }
}

/// The top-level records of an intact file: (offset, opcode, body length).
fn records(b: &[u8]) -> Vec<(usize, u8, usize)> {
    let mut out = Vec::new();
    let mut p = 8;
    while p + 9 <= b.len() {
        let len = u64::from_le_bytes(b[p + 1..p + 9].try_into().unwrap()) as usize;
        if p + 9 + len > b.len() {
            break;
        }
        out.push((p, b[p], len));
        if b[p] == 0x02 {
            break;
        }
        p += 9 + len;
    }
    out
}

fn chunk_offsets(b: &[u8]) -> Vec<usize> {
    records(b).into_iter().filter(|r| r.1 == 0x06).map(|r| r.0).collect()
}

/// Where a chunk's (compressed) records start and end.
fn chunk_records(b: &[u8], chunk: usize) -> (usize, usize) {
    let clen = u32::from_le_bytes(b[chunk + 9 + 28..chunk + 9 + 32].try_into().unwrap()) as usize;
    let start = chunk + 9 + 32 + clen + 8;
    let size = u64::from_le_bytes(b[start - 8..start].try_into().unwrap()) as usize;
    (start, start + size)
}

fn crc_field(chunk: usize) -> usize {
    chunk + 9 + 24
}

fn read_bytes(name: &str, bytes: &[u8]) -> Session {
    let p = tmp(name);
    std::fs::write(&p, bytes).unwrap();
    read_session(&p).unwrap()
}

fn seqs(s: &Session) -> Vec<u64> {
    s.raw().map(|r| r.seq).collect()
}

/// The raw chunks recovered are unchanged originals, with one contiguous run missing (the
/// skipped chunk), and the chunks after it are there.
fn assert_one_run_missing(original: &Session, s: &Session) {
    let all = seqs(original);
    let got = seqs(s);
    let by_seq: BTreeMap<u64, &RawChunkMsg> = original.raw().map(|r| (r.seq, r)).collect();
    for r in s.raw() {
        assert_eq!(Some(&r), by_seq.get(&r.seq), "raw chunk {} changed", r.seq);
    }
    let missing: Vec<usize> = all.iter().enumerate().filter(|(_, q)| !got.contains(q)).map(|(i, _)| i).collect();
    assert!(!missing.is_empty(), "nothing skipped");
    assert!(missing.windows(2).all(|w| w[1] == w[0] + 1), "missing raw chunks are not one run: {missing:?}");
    assert!(*missing.last().unwrap() < all.len() - 1, "the chunks after the damaged one were not read");
    assert_eq!(got.last(), all.last());
}

#[test]
fn flipped_chunk_is_reported_by_offset_and_skipped_and_later_chunks_read() {
    for compression in [Compression::Zstd, Compression::Lz4, Compression::None] {
        for finish in [true, false] {
            let p = tmp(&format!("flip-{compression:?}-{finish}.mcap"));
            record(&p, 0.5, compression, finish, 5);
            let base = std::fs::read(&p).unwrap();
            let original = read_session(&p).unwrap();
            assert!(original.recovery.damaged.is_empty(), "{:?}", original.recovery.damaged);
            assert_eq!(original.recovery.complete, finish);
            let chunks = chunk_offsets(&base);
            assert!(chunks.len() >= 4, "{} chunks", chunks.len());
            let target = chunks[2];
            let (start, end) = chunk_records(&base, target);
            let mut bad = base.clone();
            if compression == Compression::None {
                // One sample digit changed to another: still valid JSON, so only the CRC sees it.
                let i = (start + (end - start) / 2..end).find(|&i| (b'1'..=b'8').contains(&bad[i])).unwrap();
                bad[i] += 1;
            } else {
                bad[(start + end) / 2] ^= 0x10;
            }
            let s = read_bytes(&format!("flip-{compression:?}-{finish}-bad.mcap"), &bad);
            let r = &s.recovery;
            assert!(!r.complete);
            assert_eq!(r.finished, finish);
            let hit = r.damaged.iter().find(|d| d.offset == target as u64);
            assert!(hit.is_some(), "chunk at {target} not reported: {:?}", r.damaged);
            if compression == Compression::None {
                assert!(hit.unwrap().reason.contains("CRC"), "{}", hit.unwrap());
            }
            // Only the chunk (and, in a finished file, the data section CRC) is reported.
            assert!(r.damaged.len() <= 2, "{:?}", r.damaged);
            assert_one_run_missing(&original, &s);
            // The metadata record after the header was not lost.
            assert_eq!(s.metadata["session"]["software"], "integrity test");
        }
    }
}

#[test]
fn wrong_crc_field_is_detected() {
    for finish in [true, false] {
        let p = tmp(&format!("crc-{finish}.mcap"));
        record(&p, 0.5, Compression::Zstd, finish, 5);
        let base = std::fs::read(&p).unwrap();
        let original = read_session(&p).unwrap();
        let target = chunk_offsets(&base)[1];
        let mut bad = base.clone();
        bad[crc_field(target)] ^= 0x01;
        let s = read_bytes(&format!("crc-{finish}-bad.mcap"), &bad);
        let d = s.recovery.damaged.iter().find(|d| d.offset == target as u64).expect("chunk with the wrong CRC reported");
        assert!(d.reason.contains("CRC"), "{d}");
        assert!(!s.recovery.complete);
        assert_one_run_missing(&original, &s);
        if finish {
            // The data section CRC covers chunk headers too.
            assert!(s.recovery.damaged.iter().any(|d| d.reason.starts_with("data section CRC mismatch")), "{:?}", s.recovery.damaged);
        }
    }
    // A changed data section CRC alone (every chunk intact) still makes the file not intact.
    let p = tmp("crc-data.mcap");
    record(&p, 0.3, Compression::Zstd, true, 5);
    let mut bad = std::fs::read(&p).unwrap();
    let data_end = records(&bad).into_iter().find(|r| r.1 == 0x0F).unwrap().0;
    bad[data_end + 9] ^= 0x80;
    let s = read_bytes("crc-data-bad.mcap", &bad);
    assert!(!s.recovery.complete && s.recovery.finished);
    assert_eq!(s.recovery.damaged.len(), 1, "{:?}", s.recovery.damaged);
    assert_eq!(s.recovery.damaged[0].offset, data_end as u64);
    // And so does a changed summary.
    let mut bad = std::fs::read(&p).unwrap();
    let stats = records(&bad).into_iter().find(|r| r.1 == 0x0B).unwrap().0;
    bad[stats + 9] ^= 0x01;
    let s = read_bytes("crc-summary-bad.mcap", &bad);
    assert!(!s.recovery.complete);
    assert!(s.recovery.damaged.iter().any(|d| d.reason.starts_with("summary CRC mismatch")), "{:?}", s.recovery.damaged);
}

fn set_len(b: &mut [u8], record: usize, len: u64) {
    b[record + 1..record + 9].copy_from_slice(&len.to_le_bytes());
}

#[test]
fn zero_and_oversized_record_lengths_are_reported_and_later_chunks_read() {
    for finish in [true, false] {
        let p = tmp(&format!("len-{finish}.mcap"));
        record(&p, 0.5, Compression::Zstd, finish, 5);
        let base = std::fs::read(&p).unwrap();
        let original = read_session(&p).unwrap();
        let target = chunk_offsets(&base)[2];
        for (what, len) in [("zero", 0u64), ("past the end", base.len() as u64), ("huge", u64::MAX), ("one short", 0), ("one long", 0)] {
            let mut bad = base.clone();
            let len = match what {
                "one short" => records(&base).iter().find(|r| r.0 == target).unwrap().2 as u64 - 1,
                "one long" => records(&base).iter().find(|r| r.0 == target).unwrap().2 as u64 + 1,
                _ => len,
            };
            set_len(&mut bad, target, len);
            let s = read_bytes(&format!("len-{finish}-bad.mcap"), &bad);
            let r = &s.recovery;
            assert!(!r.complete);
            if what == "one long" {
                // The chunk (read whole: a byte of padding) swallowed the next record's opcode:
                // the damage is reported where that record's remains begin.
                let next = target + 9 + len as usize;
                assert!(r.damaged.iter().any(|d| d.offset == next as u64), "{what} length at {target} (finished {finish}) not reported: {:?}", r.damaged);
                assert_eq!(seqs(&s), seqs(&original));
                continue;
            }
            assert!(r.damaged.iter().any(|d| d.offset == target as u64), "{what} length at {target} (finished {finish}) not reported: {:?}", r.damaged);
            assert_one_run_missing(&original, &s);
        }
    }
    // A zero-length chunk record inserted between two chunks.
    let p = tmp("len-insert.mcap");
    record(&p, 0.5, Compression::Zstd, false, 5);
    let base = std::fs::read(&p).unwrap();
    let at = chunk_offsets(&base)[2];
    let mut bad = base[..at].to_vec();
    bad.push(0x06);
    bad.extend_from_slice(&0u64.to_le_bytes());
    bad.extend_from_slice(&base[at..]);
    let s = read_bytes("len-insert-bad.mcap", &bad);
    assert_eq!(s.recovery.damaged.len(), 1, "{:?}", s.recovery.damaged);
    assert_eq!(s.recovery.damaged[0].offset, at as u64);
    assert_eq!(seqs(&s), seqs(&read_session(&p).unwrap()), "nothing else lost");
}

#[test]
fn record_length_inside_a_chunk_is_checked() {
    // An uncompressed chunk without a CRC (zero: not computed), so only the structure speaks.
    let p = tmp("inner.mcap");
    record(&p, 0.5, Compression::None, false, 5);
    let base = std::fs::read(&p).unwrap();
    let original = read_session(&p).unwrap();
    let target = chunk_offsets(&base)[2];
    let (start, _) = chunk_records(&base, target);
    let mut bad = base.clone();
    bad[crc_field(target)..crc_field(target) + 4].fill(0);
    assert_eq!(read_bytes("inner-nocrc.mcap", &bad).recovery.damaged, vec![], "a zero CRC is not damage");
    set_len(&mut bad, start, 1 << 40);
    let s = read_bytes("inner-bad.mcap", &bad);
    let d = s.recovery.damaged.iter().find(|d| d.offset == target as u64).expect("reported");
    assert!(d.reason.contains("runs past the chunk's end"), "{d}");
    assert_one_run_missing(&original, &s);
}

/// A file with raw messages written as given (the recorder itself cannot write invalid ones).
fn raw_file(name: &str, messages: &[String]) -> PathBuf {
    let p = tmp(name);
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&p).unwrap())).unwrap();
    let (topic, schema, data) = CHANNELS[0];
    let sid = w.add_schema(schema, "jsonschema", data.as_bytes()).unwrap();
    let ch = w.add_channel(sid, topic, "json", &BTreeMap::new()).unwrap();
    for (i, m) in messages.iter().enumerate() {
        let header = mcap::records::MessageHeader { channel_id: ch, sequence: i as u32, log_time: i as u64, publish_time: i as u64 };
        w.write_to_known_channel(&header, m.as_bytes()).unwrap();
    }
    w.finish().unwrap();
    p
}

fn raw_json(frames: u64, channels: u64, samples: usize, labels: usize, rate: &str, seq: u64) -> String {
    let data = vec!["0.5"; samples].join(",");
    let labels = vec!["1"; labels].join(",");
    let mean = vec!["0.5"; channels.min(16) as usize].join(",");
    format!(r#"{{"seq":{seq},"timestamp_ns":0,"sample_rate_hz":{rate},"channels":{channels},"frames":{frames},"data":[{data}],"labels":[{labels}],"mean_abs":[{mean}]}}"#)
}

#[test]
fn invalid_raw_messages_are_skipped_and_reported_never_allocated() {
    let msgs = [
        raw_json(u32::MAX as u64, 8, 16, 2, "2000.0", 0), // frames = u32::MAX over 16 samples
        raw_json(2, 0, 0, 2, "2000.0", 2),                // no channels
        raw_json(2, 1 << 20, 16, 2, "2000.0", 4),         // absurdly many channels
        raw_json(2, 8, 15, 2, "2000.0", 6),               // a sample short
        raw_json(2, 8, 16, 3, "2000.0", 8),               // a label too many
        raw_json(2, 8, 16, 2, "0.0", 10),                 // no sample rate
        raw_json(2, 8, 16, 2, "-2000.0", 12),             // negative sample rate
        raw_json(2, 8, 16, 2, "1e999", 14),               // infinite sample rate
        r#"{"seq":16,"frames":2}"#.to_string(),           // not a raw chunk at all
        raw_json(2, 8, 16, 2, "2000.0", 16),              // valid
    ];
    let p = raw_file("invalid-raw.mcap", &msgs);
    let s = read_session(&p).unwrap();
    let r = &s.recovery;
    assert!(r.finished && !r.complete);
    assert_eq!(r.damaged.len(), msgs.len() - 1, "{:#?}", r.damaged);
    for (i, d) in r.damaged.iter().enumerate() {
        assert!(d.reason.starts_with(&format!("message {i} on /emg/raw: ")), "{d}");
    }
    assert!(r.damaged[0].reason.contains("16 samples for 4294967295 frames x 8 channels"), "{}", r.damaged[0]);
    assert_eq!(seqs(&s), vec![16]);
    let mut src = ReplaySource::new(&s).unwrap();
    let (mut buf, mut labels) = (vec![0.0f32; 64], vec![None; 8]);
    assert_eq!(src.read(&mut buf, &mut labels).unwrap().unwrap().frames, 2);

    // A session put together by hand does not get past ReplaySource either.
    let mut hand = s.clone();
    if let Some((_, emg_io::mcap_io::SessionMessage::Raw(m))) = hand.messages.first_mut() {
        m.frames = u32::MAX;
    }
    assert!(matches!(ReplaySource::new(&hand), Err(ReplayError::Inconsistent { seq: 16, .. })));
    if let Some((_, emg_io::mcap_io::SessionMessage::Raw(m))) = hand.messages.first_mut() {
        m.frames = 0;
        m.channels = 0;
        m.data.clear();
        m.labels.clear();
    }
    assert!(ReplaySource::new(&hand).is_err());
    // A sequence number 50 years on: refused naming the gap, not played as frames lost.
    let mut gap = s.clone();
    if let Some((_, emg_io::mcap_io::SessionMessage::Raw(m))) = gap.messages.first().cloned() {
        let mut later = m.clone();
        later.seq = m.seq + m.frames as u64 + (50.0 * 365.25 * 86_400.0 * m.sample_rate_hz) as u64;
        gap.messages.push((0, emg_io::mcap_io::SessionMessage::Raw(later)));
    }
    match ReplaySource::new(&gap) {
        Err(ReplayError::Inconsistent { reason, .. }) => assert!(reason.contains("days at") && reason.contains("longer than any pause"), "{reason}"),
        other => panic!("a 50-year gap was accepted: {:?}", other.map(|_| ())),
    }
    // A pause of an hour is a recording's.
    let mut hour = s.clone();
    if let Some((_, emg_io::mcap_io::SessionMessage::Raw(m))) = hour.messages.first().cloned() {
        let mut later = m.clone();
        later.seq = m.seq + m.frames as u64 + (3600.0 * m.sample_rate_hz) as u64;
        hour.messages.push((0, emg_io::mcap_io::SessionMessage::Raw(later)));
    }
    assert!(ReplaySource::new(&hour).is_ok());
}

#[test]
fn a_lost_first_chunk_does_not_lose_the_channels_of_a_finished_file() {
    // The recorder defines schemas and channels in the first chunk (closed by the metadata
    // record before any message); the summary of a finished file repeats them.
    for finish in [true, false] {
        let p = tmp(&format!("first-{finish}.mcap"));
        record(&p, 0.5, Compression::Zstd, finish, 5);
        let base = std::fs::read(&p).unwrap();
        let original = read_session(&p).unwrap();
        let first = chunk_offsets(&base)[0];
        let mut bad = base.clone();
        bad[crc_field(first)] ^= 0x04;
        let s = read_bytes(&format!("first-{finish}-bad.mcap"), &bad);
        let r = &s.recovery;
        assert!(r.damaged.iter().any(|d| d.offset == first as u64), "{:?}", r.damaged);
        if finish {
            assert_eq!(seqs(&s), seqs(&original), "{:?}", r.damaged);
            assert_eq!(r.damaged.len(), 2, "the chunk and the data section CRC: {:?}", r.damaged);
        } else {
            // Without a summary the channels are gone: said once, with the count.
            assert_eq!(s.raw().count(), 0);
            let n = original.raw().count();
            let lost = format!("{n} messages on channel");
            assert!(r.damaged.iter().any(|d| d.reason.starts_with(&lost) && d.reason.contains("defined in no readable record")), "{:?}", r.damaged);
        }
    }
}

#[test]
fn truncation_is_not_damage() {
    for compression in [Compression::Zstd, Compression::None] {
        let p = tmp(&format!("trunc-{compression:?}.mcap"));
        record(&p, 0.5, compression, false, 5);
        let base = std::fs::read(&p).unwrap();
        let full = read_session(&p).unwrap().raw().count();
        let mut last = usize::MAX;
        for cut in (9..base.len()).rev().step_by(241) {
            let s = read_bytes(&format!("trunc-{compression:?}-cut.mcap"), &base[..cut]);
            assert!(s.recovery.damaged.is_empty(), "cut at {cut}: {:?}", s.recovery.damaged);
            assert!(!s.recovery.complete && !s.recovery.finished);
            let n = s.raw().count();
            assert!(n <= full && n <= last);
            last = n;
        }
    }
}

/// Where a test writes many cases: in memory where there is a RAM disk.
fn scratch(name: &str) -> PathBuf {
    let shm = Path::new("/dev/shm");
    if shm.is_dir() {
        shm.join(format!("emg-io-{}-{name}", std::process::id()))
    } else {
        tmp(name)
    }
}

#[test]
fn every_single_byte_change_of_a_finished_file_is_detected() {
    let p = tmp("every-byte.mcap");
    record(&p, 0.05, Compression::Zstd, true, 2);
    let base = std::fs::read(&p).unwrap();
    let original = read_session(&p).unwrap();
    assert!(original.recovery.complete);
    let q = scratch("every-byte-case.mcap");
    for i in 0..base.len() {
        let mut b = base.clone();
        b[i] ^= 0x01;
        std::fs::write(&q, &b).unwrap();
        match read_session(&q) {
            Err(_) => assert!(i < 8, "byte {i}: refused"), // the magic
            Ok(s) => {
                assert!(!s.recovery.damaged.is_empty() && !s.recovery.complete, "byte {i} changed without a report");
                let o: Vec<&RawChunkMsg> = original.raw().collect();
                assert!(s.raw().all(|r| o.contains(&r)), "byte {i}: a raw chunk changed");
            }
        }
    }
    let _ = std::fs::remove_file(&q);
    println!("{} single-byte changes, every one reported", base.len());
}

use test_support::rng::Rng;

fn mutate(rng: &mut Rng, base: &[u8]) -> (Vec<u8>, &'static str) {
    let mut b = base.to_vec();
    let n = b.len();
    match rng.below(6) {
        0 => {
            for _ in 0..1 + rng.below(4) {
                let i = rng.below(n);
                b[i] ^= 1 + rng.below(255) as u8;
            }
            (b, "flip")
        }
        1 => {
            b.truncate(rng.below(n));
            (b, "truncate")
        }
        2 => {
            // A length field of a record, top-level or (uncompressed) inside a chunk, or anywhere.
            let recs = records(base);
            let at = match rng.below(3) {
                0 if !recs.is_empty() => recs[rng.below(recs.len())].0,
                1 => {
                    let chunks: Vec<usize> = recs.iter().filter(|r| r.1 == 0x06).map(|r| r.0).collect();
                    if chunks.is_empty() {
                        rng.below(n)
                    } else {
                        chunk_records(base, chunks[rng.below(chunks.len())]).0
                    }
                }
                _ => rng.below(n),
            };
            let len = match rng.below(6) {
                0 => 0,
                1 => rng.below(64) as u64,
                2 => n as u64 + rng.below(64) as u64,
                3 => u64::MAX - rng.below(64) as u64,
                4 => 1 << rng.below(64),
                _ => rng.next_u64(),
            };
            let end = (at + 9).min(n);
            let bytes = len.to_le_bytes();
            b[(at + 1).min(end)..end].copy_from_slice(&bytes[..end - (at + 1).min(end)]);
            (b, "length")
        }
        3 => {
            let at = rng.below(n + 1);
            let ins: Vec<u8> = (0..1 + rng.below(16)).map(|_| rng.next_u64() as u8).collect();
            b.splice(at..at, ins);
            (b, "insert")
        }
        4 => {
            let at = rng.below(n);
            let len = 1 + rng.below(64.min(n - at));
            b.drain(at..at + len);
            (b, "delete")
        }
        _ => {
            // A record repeated, or moved.
            let recs = records(base);
            let (at, _, len) = recs[rng.below(recs.len())];
            let rec = base[at..at + 9 + len].to_vec();
            let to = rng.below(n + 1);
            b.splice(to..to, rec);
            (b, "duplicate")
        }
    }
}

#[test]
fn fuzzed_files_never_panic_and_never_pass_as_intact() {
    let cases: usize = std::env::var("EMG_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(300);
    let seed: u64 = std::env::var("EMG_FUZZ_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(0x5EED_E3C6);
    let bases: Vec<(Vec<u8>, Session, bool)> = [(Compression::Zstd, true), (Compression::None, true), (Compression::Lz4, true), (Compression::Zstd, false), (Compression::None, false)]
        .iter()
        .map(|&(c, finish)| {
            let p = tmp(&format!("fuzz-base-{c:?}-{finish}.mcap"));
            record(&p, 0.3, c, finish, 4);
            (std::fs::read(&p).unwrap(), read_session(&p).unwrap(), finish)
        })
        .collect();
    let path = scratch("fuzz-case.mcap");
    let mut rng = Rng(seed);
    let mut unchanged = 0usize;
    // Per mutation: cases, refused (an error), reported damage, read with no damage.
    let mut stats: BTreeMap<&str, [usize; 4]> = BTreeMap::new();
    let start = std::time::Instant::now();
    for case in 0..cases {
        let (base, original, finished) = &bases[rng.below(bases.len())];
        let (bytes, how) = mutate(&mut rng, base);
        if bytes == *base {
            unchanged += 1;
            continue;
        }
        std::fs::write(&path, &bytes).unwrap();
        let st = stats.entry(how).or_default();
        st[0] += 1;
        let by_seq: BTreeMap<u64, &RawChunkMsg> = original.raw().map(|r| (r.seq, r)).collect();
        let ctx = format!("case {case} ({how}, seed {seed:#x}, base finished {finished})");
        let outcome = catch_unwind(AssertUnwindSafe(|| {
            let s = match read_session(&path) {
                Ok(s) => s,
                Err(_) => return Err(()),
            };
            // Replaying what was recovered must not panic either.
            if let Ok(mut src) = ReplaySource::new(&s) {
                let (mut buf, mut labels) = (vec![0.0f32; 32 * 8], vec![None; 32]);
                while src.read(&mut buf, &mut labels).unwrap().is_some() {}
            }
            Ok(s)
        }));
        let s = match outcome {
            Err(_) => panic!("{ctx}: read_session or replay panicked"),
            Ok(Err(())) => {
                st[1] += 1;
                continue;
            }
            Ok(Ok(s)) => s,
        };
        let r = &s.recovery;
        assert!(r.readable_bytes <= r.file_bytes, "{ctx}");
        assert_eq!(r.complete, r.finished && r.damaged.is_empty(), "{ctx}");
        // Every chunk of the recordings carries a CRC, and a finished file's data section and
        // summary do too: no change to a finished file may pass as intact.
        if *finished {
            assert!(!r.complete, "{ctx}: a changed file claims to be intact");
        }
        // No sample changed silently: what is recovered is the recording's.
        for m in s.raw() {
            assert_eq!(Some(&m), by_seq.get(&m.seq), "{ctx}: raw chunk {} changed without a report", m.seq);
        }
        st[if r.damaged.is_empty() { 3 } else { 2 }] += 1;
    }
    let _ = std::fs::remove_file(&path);
    let per: Vec<String> = stats.iter().map(|(k, [n, e, d, c])| format!("{k} {n} ({e} refused, {d} damage reported, {c} without damage)")).collect();
    println!(
        "fuzz: {cases} cases (seed {seed:#x}) in {:.1} s, no panic, no changed file passed as intact, no sample changed silently; {unchanged} mutations changed nothing; {}",
        start.elapsed().as_secs_f64(),
        per.join("; ")
    );
}

/// `replay /dev/zero`: a device with no size is refused at its first 8 bytes, not read until
/// the memory bound (17 s of zeros before).
#[test]
fn a_device_with_no_size_is_refused_at_its_magic() {
    let e = read_session("/dev/zero").unwrap_err().to_string();
    assert!(e.starts_with("/dev/zero: not an MCAP file"), "{e}");
}

/// A footer whose summary CRC is zeroed (the spec's "not computed") and whose
/// summary_offset_start points nowhere is damage, not an intact file (found by bench/fuzz.sh at
/// case 70262 of seed 0x5eede3c6).
#[test]
fn a_footer_with_no_crc_and_a_wrong_summary_offset_is_damage() {
    let p = tmp("footer-offsets.mcap");
    record(&p, 0.3, Compression::Zstd, true, 4);
    let mut b = std::fs::read(&p).unwrap();
    assert!(read_session(&p).unwrap().recovery.complete);
    let footer = b.len() - 8 - 29;
    assert_eq!(b[footer], 0x02, "the footer record");
    let offsets = footer + 9 + 8;
    let garbage = u64::from_le_bytes(b[offsets..offsets + 8].try_into().unwrap()) | (8 << 40);
    b[offsets..offsets + 8].copy_from_slice(&garbage.to_le_bytes());
    b[offsets + 8..offsets + 12].copy_from_slice(&[0; 4]);
    let s = read_bytes("footer-offsets-changed.mcap", &b);
    assert!(!s.recovery.complete, "{:?}", s.recovery);
    assert!(s.recovery.damaged.iter().any(|d| d.reason.contains("summary_offset_start")), "{:?}", s.recovery.damaged);
}
