//! One suite for the `Source` trait, run against every source.

// A test fails by panicking: unwrap, expect and panic are its asserts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use emg_io::csv::{CsvOptions, CsvSource};
use emg_io::mcap_io::{read_session, Compression, Recorder, ReplaySource};
use emg_io::pacing::Paced;
use emg_io::sim::{Schedule, SimConfig, Simulator};
use emg_io::{Continuity, SequenceCheck, Source};

/// Reads everything (or `limit` frames) with varying buffer sizes and checks the contract.
fn conformance<S: Source>(mut src: S, finite: bool, limit: usize) -> usize {
    let c = src.info().channels;
    assert!(c > 0 && src.info().sample_rate_hz > 0.0);
    let mut check = SequenceCheck::new(src.info());
    let mut total = 0;
    let sizes = [1usize, 7, 64, 3, 200];
    let mut k = 0;
    loop {
        let cap = sizes[k % sizes.len()];
        k += 1;
        // Buffers larger than one read needs, labels sized to the frames.
        let mut frames = vec![f32::NAN; cap * c + 3];
        let mut labels = vec![Some(255u8); cap];
        let Some(chunk) = src.read(&mut frames, &mut labels).unwrap() else { break };
        assert!(chunk.frames >= 1 && chunk.frames <= cap, "{} frames into a buffer of {cap}", chunk.frames);
        assert_eq!(check.check(&chunk), Continuity::Contiguous);
        assert_eq!(chunk.first_seq, total as u64);
        let expect_ts = total as f64 * 1e9 / src.info().sample_rate_hz;
        assert!((chunk.timestamp_ns as f64 - expect_ts).abs() <= 1.0);
        assert!(frames[..chunk.frames * c].iter().all(|v| v.is_finite()), "frames written");
        assert!(labels[..chunk.frames].iter().all(|l| *l != Some(255)), "labels written");
        total += chunk.frames;
        if total >= limit {
            return total;
        }
    }
    if finite {
        // Stays ended.
        assert!(src.read(&mut [0.0; 64], &mut [None; 8]).unwrap().is_none());
    }
    total
}

fn sim_cfg() -> SimConfig {
    SimConfig { schedule: Schedule::Paper { reps: 1, hold_s: 0.05, rest_s: 0.01 }, ..SimConfig::default() }
}

#[test]
fn simulator() {
    let n = conformance(Simulator::new(sim_cfg()).unwrap(), true, usize::MAX);
    assert_eq!(n, 15 * 120);
}

#[test]
fn endless_simulator() {
    let cfg = SimConfig { schedule: Schedule::Random { hold_s: (0.1, 0.2), rest_s: 0.0, count: None }, ..SimConfig::default() };
    assert!(conformance(Simulator::new(cfg).unwrap(), false, 5000) >= 5000);
}

#[test]
fn csv() {
    let text: String = (0..500).map(|i| format!("{},{},{}\n", i, -i, i * 2)).collect();
    let src = CsvSource::parse(&text, "t.csv", &CsvOptions { sample_rate_hz: 200.0, ..CsvOptions::default() }, Some(2)).unwrap();
    assert_eq!(conformance(src, true, usize::MAX), 500);
}

#[test]
fn mcap_replay() {
    let p = std::env::temp_dir().join(format!("emg-io-conf-{}.mcap", std::process::id()));
    let mut sim = Simulator::new(sim_cfg()).unwrap();
    let info = sim.info().clone();
    let mut rec = Recorder::create(&p, Compression::Lz4).unwrap();
    let (mut buf, mut labels) = (vec![0.0f32; 50 * 8], vec![None; 50]);
    while let Some(c) = sim.read(&mut buf, &mut labels).unwrap() {
        rec.raw(&info, &c, &buf, &labels).unwrap();
    }
    rec.finish().unwrap();
    let src = ReplaySource::new(&read_session(&p).unwrap()).unwrap();
    assert_eq!(conformance(src, true, usize::MAX), 15 * 120);
}

#[test]
fn paced_simulator() {
    let t = std::time::Instant::now();
    let n = conformance(Paced::new(Simulator::new(sim_cfg()).unwrap()), true, 400);
    // 400 frames at 2 kHz take at least 0.2 s when paced.
    assert!(n >= 400);
    assert!(t.elapsed() >= std::time::Duration::from_millis(190));
}

/// The paper's EMG board: real drivers on converter models a simulated subject drives (built
/// with the `i2c` feature, which the workspace's test run enables through the daemon).
#[cfg(feature = "i2c")]
#[test]
fn i2c_board_on_a_simulated_bus() {
    use emg_io::i2c::SimulatedBoard;
    let board = hand_hal::boards::EmgBoard::<8>::paper();
    let src = SimulatedBoard::new(board, Simulator::new(SimConfig { schedule: Schedule::Random { hold_s: (0.1, 0.2), rest_s: 0.0, count: None }, ..SimConfig::default() }).unwrap()).unwrap();
    assert!(conformance(src, false, 2000) >= 2000);
    // Through 16-bit converters at the front-end gain, the subject's signal survives.
    let mut direct = Simulator::new(sim_cfg()).unwrap();
    let mut via_board = SimulatedBoard::new(hand_hal::boards::EmgBoard::<8>::paper(), Simulator::new(sim_cfg()).unwrap()).unwrap();
    let (mut a, mut b, mut la, mut lb) = (vec![0.0f32; 8 * 64], vec![0.0f32; 8 * 64], vec![None; 64], vec![None; 64]);
    direct.read(&mut a, &mut la).unwrap();
    via_board.read(&mut b, &mut lb).unwrap();
    assert_eq!(la, lb, "the board's labels are the subject's");
    let err = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    assert!(err < 0.01, "converter error {err} mV");
}
