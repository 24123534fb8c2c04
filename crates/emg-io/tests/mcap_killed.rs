//! A recorder process killed by SIGKILL at random moments: every file it leaves reads up to its
//! last complete chunk, undamaged, and replays. The recorder is this test binary run again as a
//! child (`recorder_child`), so the kill is a real signal to a real process, and the torn tail is
//! whatever the `mcap` writer had put on disk (a placeholder chunk header and part of its data).

// A test fails by panicking: unwrap, expect and panic are its asserts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use emg_io::mcap_io::{read_session, Compression, EventMsg, Recorder, ReplaySource};
use emg_io::sim::{SimConfig, Simulator};
use emg_io::Source;
use test_support::rng::Rng;

const SIGKILL: i32 = 9;
const CHILD: &str = "EMG_RECORDER_CHILD";

/// The child: records the simulator at four times real time, closing a chunk every second of
/// stream (as the daemon's recorder does by the clock), until it is killed.
#[test]
#[ignore = "the kill test runs it as a child process"]
fn recorder_child() {
    let Some(path) = std::env::var_os(CHILD) else { return };
    let compression = if std::env::var("EMG_RECORDER_COMPRESSION").as_deref() == Ok("none") { Compression::None } else { Compression::Zstd };
    let mut sim = Simulator::new(SimConfig::default()).unwrap();
    let info = sim.info().clone();
    let mut rec = Recorder::create(Path::new(&path), compression).unwrap();
    rec.metadata("session", BTreeMap::from([("software".to_string(), "kill test".to_string())])).unwrap();
    let (mut buf, mut labels) = (vec![0.0f32; 20 * 8], vec![None; 20]);
    let t0 = Instant::now();
    let mut k = 0u64;
    while let Some(c) = sim.read(&mut buf, &mut labels).unwrap() {
        rec.raw(&info, &c, &buf, &labels).unwrap();
        k += 1;
        if k.is_multiple_of(25) {
            rec.event(&EventMsg { timestamp_ns: c.timestamp_ns, kind: "mark".into(), detail: format!("{k}"), label: None }).unwrap();
        }
        if k.is_multiple_of(100) {
            rec.flush().unwrap();
        }
        // 20 frames are 10 ms of stream: four times real time.
        let due = Duration::from_micros(2500 * k);
        if let Some(wait) = due.checked_sub(t0.elapsed()) {
            std::thread::sleep(wait);
        }
    }
}

fn dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("emg-io-killed-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn a_recorder_killed_at_any_moment_leaves_a_file_that_reads_to_its_last_chunk_and_replays() {
    let exe = std::env::current_exe().unwrap();
    let mut rng = Rng(0x6B11_1ED5);
    let (mut torn, mut kills) = (0, 0);
    for i in 0..24 {
        let path = dir().join(format!("killed-{i}.mcap"));
        let _ = std::fs::remove_file(&path);
        let compression = if i % 4 == 3 { "none" } else { "zstd" };
        let mut child = Command::new(&exe)
            .args(["--exact", "recorder_child", "--ignored", "--test-threads", "1"])
            .env(CHILD, &path)
            .env("EMG_RECORDER_COMPRESSION", compression)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        // Wait for the file, then a random moment up to 1.5 s of recording (6 s of stream).
        let t0 = Instant::now();
        while !path.exists() {
            assert!(t0.elapsed() < Duration::from_secs(20), "the recorder child made no file");
            std::thread::sleep(Duration::from_millis(2));
        }
        std::thread::sleep(Duration::from_millis(rng.below(1500) as u64));
        assert!(child.try_wait().unwrap().is_none(), "the recorder child ended before it was killed");
        child.kill().unwrap(); // SIGKILL
        let status = child.wait().unwrap();
        assert_eq!(std::os::unix::process::ExitStatusExt::signal(&status), Some(SIGKILL));
        kills += 1;

        let s = read_session(&path).unwrap_or_else(|e| panic!("kill {i} ({compression}): {e}"));
        assert!(s.recovery.damaged.is_empty(), "kill {i} ({compression}): {:?}", s.recovery.damaged);
        assert!(!s.recovery.finished && !s.recovery.complete);
        if s.recovery.lost_bytes() > 0 {
            torn += 1;
        }
        // Every raw chunk up to the last complete chunk, in order, none missing.
        let seqs: Vec<u64> = s.raw().map(|r| r.seq).collect();
        assert!(seqs.iter().enumerate().all(|(k, &q)| q == 20 * k as u64), "kill {i}: sequence numbers {:?}...", &seqs[..seqs.len().min(8)]);
        if !seqs.is_empty() {
            let mut replay = ReplaySource::new(&s).unwrap();
            let (mut buf, mut labels) = (vec![0.0f32; 20 * 8], vec![None; 20]);
            let mut frames = 0;
            while let Some(c) = replay.read(&mut buf, &mut labels).unwrap() {
                frames += c.frames;
            }
            assert_eq!(frames, seqs.len() * 20, "kill {i}: replayed frames");
        }
        let _ = std::fs::remove_file(&path);
    }
    assert_eq!(kills, 24);
    // The kills landed inside chunks, not only between them: the torn tail is what this tests.
    assert!(torn >= 8, "only {torn} of 24 files ended inside a chunk");
    println!("{torn} of 24 killed recordings ended inside a chunk; all read to their last complete one");
}
