//! MCAP recording and reading: a round trip checked with the `mcap` crate's own reader, a
//! truncated file recovered up to its last complete chunk, and refusals.

// A test fails by panicking: unwrap, expect and panic are its asserts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::PathBuf;

use emg_io::mcap_io::{read_session, Compression, EventMsg, FingersMsg, McapIoError, PredictionMsg, Recorder, ReplaySource, SessionMessage, VoteMsg};
use emg_io::sim::{Schedule, SimConfig, Simulator};
use emg_io::Source;

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("emg-io-mcap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Records `seconds` of simulation with every channel used; returns the raw data written.
fn record(path: &PathBuf, seconds: f64, compression: Compression, finish: bool) -> Vec<f32> {
    let cfg = SimConfig { schedule: Schedule::Paper { reps: 1, hold_s: seconds / 15.0, rest_s: 0.0 }, ..SimConfig::default() };
    let mut sim = Simulator::new(cfg).unwrap();
    let info = sim.info().clone();
    let mut rec = Recorder::create(path, compression).unwrap();
    rec.metadata("session", BTreeMap::from([("software".to_string(), "emg-io test".to_string())])).unwrap();
    let (mut buf, mut labels) = (vec![0.0f32; 20 * 8], vec![None; 20]);
    let mut all = Vec::new();
    let mut k = 0u64;
    while let Some(c) = sim.read(&mut buf, &mut labels).unwrap() {
        rec.raw(&info, &c, &buf, &labels).unwrap();
        all.extend_from_slice(&buf[..c.frames * 8]);
        if k.is_multiple_of(10) {
            let ts = c.timestamp_ns;
            rec.prediction(&PredictionMsg { timestamp_ns: ts, window_seq: c.first_seq, class: 3, probabilities: vec![0.1; 15] }).unwrap();
            rec.vote(&VoteMsg { timestamp_ns: ts, class: 3, majority: true, uncertain: false }).unwrap();
            rec.command(&FingersMsg::new(ts, [0.0, 0.0, 0.0, 1.0, 0.0])).unwrap();
            rec.position(&FingersMsg::new(ts, [0.0, 0.0, 0.1, 0.9, 0.0])).unwrap();
        }
        if !finish && k % 20 == 19 {
            rec.flush().unwrap(); // stands in for the once-a-second flush of a long session
        }
        if k == 0 {
            rec.event(&EventMsg { timestamp_ns: 0, kind: "label".into(), detail: "Thumb".into(), label: Some(0) }).unwrap();
        }
        k += 1;
    }
    if finish {
        rec.finish().unwrap();
    } else {
        rec.flush().unwrap();
        std::mem::forget(rec); // as if killed: no summary, no footer
    }
    all
}

#[test]
fn round_trip_through_the_mcap_crate_reader() {
    for compression in [Compression::Zstd, Compression::Lz4, Compression::None] {
        let p = tmp(&format!("rt-{compression:?}.mcap"));
        let written = record(&p, 1.5, compression, true);
        // The mcap crate itself reads it: channels, schemas, message counts.
        let bytes = std::fs::read(&p).unwrap();
        let mut counts: BTreeMap<String, usize> = BTreeMap::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            assert_eq!(m.channel.message_encoding, "json");
            assert!(m.channel.schema.as_ref().unwrap().name.starts_with("emg_hand."));
            *counts.entry(m.channel.topic.clone()).or_default() += 1;
        }
        assert_eq!(counts["/emg/raw"], 150);
        assert_eq!(counts["/cnn/prediction"], 15);
        assert_eq!(counts["/events"], 1);
        // Our reader gives the same samples back, bit for bit.
        let s = read_session(&p).unwrap();
        assert!(s.recovery.complete && s.recovery.lost_bytes() == 0);
        assert_eq!(s.metadata["session"]["software"], "emg-io test");
        let back: Vec<f32> = s.raw().flat_map(|r| r.data.iter().copied()).collect();
        assert_eq!(back, written);
        assert!(s.messages.iter().any(|(_, m)| matches!(m, SessionMessage::Position(f) if f.ring == 0.9)));
    }
}

#[test]
fn truncated_file_is_recovered_up_to_its_last_complete_chunk() {
    let p = tmp("killed.mcap");
    record(&p, 3.0, Compression::Zstd, false);
    let full = std::fs::read(&p).unwrap();
    // Also cut the file in half, into the middle of some chunk.
    let cut = tmp("killed-cut.mcap");
    std::fs::write(&cut, &full[..full.len() / 2]).unwrap();
    let total_frames = 3 * 2000;
    for path in [&p, &cut] {
        let s = read_session(path).unwrap();
        assert!(!s.recovery.complete);
        let frames: usize = s.raw().map(|r| r.frames as usize).sum();
        assert!(frames > 0, "nothing recovered from {}", path.display());
        // Recovered raw chunks are contiguous from the start.
        let mut next = 0;
        for r in s.raw() {
            assert_eq!(r.seq, next);
            next += r.frames as u64;
        }
        if path == &cut {
            assert!(s.recovery.lost_bytes() > 0);
            assert!(frames < total_frames && frames > total_frames / 4, "recovered {frames} of {total_frames}");
        } else {
            assert_eq!(frames, total_frames, "everything flushed is recovered");
        }
    }
}

#[test]
fn not_mcap_and_wrong_schema_are_refused() {
    let p = tmp("not.mcap");
    std::fs::write(&p, b"time,ch0\n0,1\n").unwrap();
    let e = read_session(&p).unwrap_err();
    assert!(matches!(e, McapIoError::NotMcap { .. }));
    assert!(e.to_string().ends_with("not.mcap: not an MCAP file (it does not start with the MCAP magic bytes)"));

    // A file whose /emg/raw channel carries something else.
    let p = tmp("foreign.mcap");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&p).unwrap())).unwrap();
    let sid = w.add_schema("sensor_msgs/Imu", "ros2msg", b"float64 x").unwrap();
    w.add_channel(sid, "/emg/raw", "cdr", &BTreeMap::new()).unwrap();
    w.finish().unwrap();
    drop(w);
    let e = read_session(&p).unwrap_err().to_string();
    assert!(e.contains("channel /emg/raw has schema \"sensor_msgs/Imu (cdr)\", expected \"emg_hand.RawChunk\""), "{e}");
}

#[test]
fn replay_gives_the_recorded_stream() {
    let p = tmp("replay.mcap");
    let written = record(&p, 1.5, Compression::Zstd, true);
    let s = read_session(&p).unwrap();
    let mut src = ReplaySource::new(&s).unwrap();
    assert_eq!(src.info().channels, 8);
    let (mut buf, mut labels) = (vec![0.0f32; 7 * 8], vec![None; 7]);
    let mut back = Vec::new();
    let mut label0 = None;
    while let Some(c) = src.read(&mut buf, &mut labels).unwrap() {
        back.extend_from_slice(&buf[..c.frames * 8]);
        label0 = label0.or(labels[0]);
    }
    assert_eq!(back, written);
    assert_eq!(label0, Some(0));
}
