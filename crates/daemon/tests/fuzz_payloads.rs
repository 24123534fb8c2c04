//! Arbitrary bytes as IPC payloads: every bit pattern of `RawFrames`, `Prediction` and
//! `Command` goes through the payload checks, and whatever passes goes through the code the
//! stages run on it (windowing, voter and look-up table, supervisor). Nothing may panic.
//! `EMG_FUZZ_CASES` sets the number of payloads of each kind (default 20,000; `bench/fuzz.sh`
//! runs a million in release).

use std::sync::Arc;
use std::time::Duration;

use emg_daemon::config::Config;
use emg_daemon::decide::{Classifier, Decision};
use emg_daemon::payload::*;
use hand_hal::safety::{Limiter, LimiterConfig, SafeState, Supervisor};
use rand::{Rng, RngCore, SeedableRng};

fn cases() -> usize {
    std::env::var("EMG_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(20_000)
}

/// A payload of type `T` from random bytes, sometimes with a field pushed to an edge value.
/// SAFETY of the transmute: every payload is `#[repr(C)]` of integers and floats, for which
/// every bit pattern is a valid value.
fn arbitrary<T: Copy>(rng: &mut impl RngCore, base: T) -> T {
    let mut v = base;
    let n = std::mem::size_of::<T>();
    // SAFETY: see above; the slice covers exactly the value's bytes.
    let bytes = unsafe { std::slice::from_raw_parts_mut(&mut v as *mut T as *mut u8, n) };
    match rng.next_u32() % 3 {
        0 => rng.fill_bytes(bytes),
        _ => {
            for _ in 0..1 + rng.next_u32() % 8 {
                let i = (rng.next_u32() as usize) % n;
                bytes[i] = match rng.next_u32() % 4 {
                    0 => 0xff,
                    1 => 0,
                    2 => 0x7f,
                    _ => rng.next_u32() as u8,
                };
            }
        }
    }
    v
}

#[test]
fn arbitrary_payloads_are_refused_or_handled_never_a_panic() {
    let n = cases();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x5eed);
    let mut cfg = Config::default();
    cfg.model.threads = 1.into();
    let model = Arc::new(emg_cnn::Model::load(&cfg.model.path).unwrap());
    let channels = model.spec().input.channels;
    let classes = model.num_classes();
    let mut clf = Classifier::new(&cfg, &emg_daemon::model::AnyModel::Network(Arc::clone(&model))).unwrap();
    let mut dec = Decision::new(&cfg, &model.spec().class_names).unwrap();
    let mut sup = Supervisor::new(Limiter::new(LimiterConfig::default(), [0.0; 5]).unwrap(), SafeState::Relax, Duration::from_millis(25));
    let raw0 = RawFrames {
        seq: 0,
        stream_ns: 0,
        published_ns: 0,
        sample_rate_hz: model.spec().sample_rate_hz,
        frames: CHUNK_FRAMES as u32,
        channels: channels as u32,
        data: [0.01; CHUNK_FRAMES * MAX_CHANNELS],
        labels: [-1; CHUNK_FRAMES],
    };
    let mut probs = [0.0f32; MAX_CLASSES];
    probs[..classes].fill(1.0 / classes as f32);
    let pred0 = Prediction {
        window_seq: 0,
        stream_ns: 0,
        ingest_ns: 0,
        received_ns: 0,
        compute_ns: 0,
        off_cpu_ns: 0,
        preempted_ns: u64::MAX,
        asleep_ns: 0,
        published_ns: 0,
        class: 0,
        classes: classes as u32,
        truth: -1,
        fault: 0,
        fault_channel: -1,
        probabilities: probs,
    };
    let cmd0 = Command { window_seq: 0, ingest_ns: 0, published_ns: 0, stream_ns: 0, fingers: [0.5; 5], fault: 0 };
    let (mut raw_ok, mut pred_ok, mut cmd_ok) = (0usize, 0usize, 0usize);
    let mut seq = 0u64;
    for i in 0..n {
        let mut r = arbitrary(&mut rng, raw0);
        if rng.gen_bool(0.5) {
            r.seq = seq; // in sequence, so that windows form
        }
        if r.check(channels, model.spec().sample_rate_hz).is_ok() {
            raw_ok += 1;
            seq = r.seq.saturating_add(u64::from(r.frames));
            for f in 0..r.frames as usize {
                if clf.push(r.seq.wrapping_add(f as u64), &r.data[f * channels..(f + 1) * channels]).is_err() {
                    clf.reset();
                }
            }
            let _ = clf.check_only();
        }
        let p = arbitrary(&mut rng, pred0);
        if p.check(classes).is_ok() {
            pred_ok += 1;
            if p.fault == 0 {
                let (v, fingers) = dec.decide(&p.probabilities[..classes]).unwrap();
                assert!(v.class < classes);
                assert!(fingers.iter().all(|f| (0.0..=1.0).contains(f)));
            } else {
                dec.reset();
            }
        }
        let c = arbitrary(&mut rng, cmd0);
        let now = Duration::from_micros(i as u64 * 500);
        if c.check().is_ok() {
            cmd_ok += 1;
            if c.fault == 0 {
                sup.command(c.fingers, now).unwrap();
            } else {
                sup.fault(now);
            }
        }
        let out = sup.tick(now);
        assert!(out.iter().all(|v| v.is_finite() && (0.0..=1.0).contains(v)), "{out:?}");
    }
    eprintln!("fuzzed {n} raw chunks ({raw_ok} accepted), {n} predictions ({pred_ok} accepted), {n} commands ({cmd_ok} accepted): 0 panics");
    assert!(raw_ok > n / 10 && pred_ok > 0 && cmd_ok > 0, "the generator reaches the accepting paths too");
}

#[test]
fn the_payloads_of_the_hostile_probe_are_refused() {
    let r = RawFrames { seq: 0, stream_ns: 0, published_ns: 0, sample_rate_hz: 2000.0, frames: 1000, channels: 8, data: [0.0; CHUNK_FRAMES * MAX_CHANNELS], labels: [-1; CHUNK_FRAMES] };
    assert!(r.check(8, 2000.0).is_err());
    assert!(RawFrames { frames: 20, channels: 200, ..r }.check(8, 2000.0).is_err());
    assert!(RawFrames { frames: 20, channels: 4, ..r }.check(8, 2000.0).is_err());
    assert!(RawFrames { frames: 20, channels: 8, ..r }.check(8, 2000.0).is_ok());
    let p = Prediction {
        window_seq: 0,
        stream_ns: 0,
        ingest_ns: 0,
        received_ns: 0,
        compute_ns: 0,
        off_cpu_ns: 0,
        preempted_ns: u64::MAX,
        asleep_ns: 0,
        published_ns: 0,
        class: 0,
        classes: 1000,
        truth: -1,
        fault: 0,
        fault_channel: -1,
        probabilities: [0.0; MAX_CLASSES],
    };
    assert!(p.check(15).is_err());
    assert!(Prediction { classes: 15, class: 15, ..p }.check(15).is_err());
    let mut nan = [0.0; MAX_CLASSES];
    nan[3] = f32::NAN;
    assert!(Prediction { classes: 15, probabilities: nan, ..p }.check(15).is_err());
    assert!(Prediction { classes: 15, fault: 99, ..p }.check(15).is_err());
    assert!(Prediction { classes: 15, ..p }.check(15).is_ok());
    let c = Command { window_seq: 0, ingest_ns: 0, published_ns: 0, stream_ns: 0, fingers: [0.5; 5], fault: 0 };
    assert!(c.check().is_ok());
    assert!(Command { fingers: [2.0; 5], ..c }.check().is_err());
    assert!(Command { fingers: [f32::INFINITY; 5], ..c }.check().is_err());
    assert!(Command { fault: 1234, ..c }.check().is_err());
}
