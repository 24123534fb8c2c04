//! The simulator: deterministic, labelled, band-limited, and with spatial patterns that differ
//! between gestures (learnable within a subject) and between subjects (hard across subjects).

// A test fails by panicking: unwrap, expect and panic are its asserts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use emg_io::sim::{LiftOff, LiftOffKind, Schedule, SimConfig, Simulator, GESTURES};
use emg_io::Source;

fn run(cfg: SimConfig) -> (Vec<f32>, Vec<Option<u8>>) {
    let mut sim = Simulator::new(cfg).unwrap();
    let c = sim.info().channels;
    let (mut buf, mut labels) = (vec![0.0f32; 500 * c], vec![None; 500]);
    let (mut all, mut all_labels) = (Vec::new(), Vec::new());
    while let Some(ch) = sim.read(&mut buf, &mut labels).unwrap() {
        all.extend_from_slice(&buf[..ch.frames * c]);
        all_labels.extend_from_slice(&labels[..ch.frames]);
    }
    (all, all_labels)
}

fn short(subject: u64, session: u64) -> SimConfig {
    SimConfig { subject_seed: subject, session_seed: session, schedule: Schedule::Paper { reps: 2, hold_s: 2.0, rest_s: 0.5 }, ..SimConfig::default() }
}

#[test]
fn same_seed_same_session_bit_for_bit() {
    let (a, la) = run(short(3, 1));
    let (b, lb) = run(short(3, 1));
    assert_eq!(a, b);
    assert_eq!(la, lb);
    let (c, _) = run(short(3, 2));
    assert_ne!(a, c);
}

#[test]
fn labels_follow_the_paper_schedule() {
    let sim = Simulator::new(short(1, 1)).unwrap();
    let segs = sim.segments();
    assert_eq!(segs.len(), 2 * 15 * 2);
    assert_eq!(sim.total_frames(), Some(2 * 15 * 5000));
    let (_, labels) = run(short(1, 1));
    assert_eq!(labels.len(), 150_000);
    assert_eq!(labels[0], Some(0));
    assert_eq!(labels[4000], None); // rest after the first 2 s gesture
    assert_eq!(labels[5000], Some(1));
    assert_eq!(labels[75_000], Some(0)); // second repetition
}

/// Per-channel log-RMS over 100 ms windows in the middle of each hold.
fn features(data: &[f32], labels: &[Option<u8>], c: usize) -> Vec<(u8, Vec<f64>)> {
    let mut out = Vec::new();
    let mut start = 0;
    while start + 200 <= labels.len() {
        if let (Some(g), true) = (labels[start], labels[start..start + 200].iter().all(|l| *l == labels[start])) {
            let f: Vec<f64> = (0..c)
                .map(|e| {
                    let ms: f64 = (start..start + 200).map(|i| (data[i * c + e] as f64).powi(2)).sum::<f64>() / 200.0;
                    0.5 * ms.max(1e-12).ln()
                })
                .collect();
            out.push((g, f));
        }
        start += 200;
    }
    out
}

fn centroid_accuracy(train: &[(u8, Vec<f64>)], test: &[(u8, Vec<f64>)]) -> f64 {
    let c = train[0].1.len();
    let mut cent = vec![vec![0.0; c]; GESTURES];
    let mut n = [0.0; GESTURES];
    for (g, f) in train {
        for (s, x) in cent[*g as usize].iter_mut().zip(f) {
            *s += x;
        }
        n[*g as usize] += 1.0;
    }
    for (cg, ng) in cent.iter_mut().zip(n) {
        for s in cg.iter_mut() {
            *s /= ng;
        }
    }
    let ok = test
        .iter()
        .filter(|(g, f)| {
            let best = (0..GESTURES)
                .min_by(|&a, &b| {
                    let d = |k: usize| cent[k].iter().zip(f).map(|(x, y)| (x - y).powi(2)).sum::<f64>();
                    d(a).total_cmp(&d(b))
                })
                .unwrap();
            best == *g as usize
        })
        .count();
    ok as f64 / test.len() as f64
}

#[test]
fn spatial_patterns_are_learnable_within_and_shift_across_subjects() {
    // Subject 1, session 1 trains; the same subject's second session and other subjects test.
    let (a, la) = run(short(1, 1));
    let train = features(&a, &la, 8);
    let (b, lb) = run(short(1, 2));
    let within = centroid_accuracy(&train, &features(&b, &lb, 8));
    let mut across = 0.0;
    for s in 2..5 {
        let (x, lx) = run(short(s, 1));
        across += centroid_accuracy(&train, &features(&x, &lx, 8)) / 3.0;
    }
    eprintln!("RMS nearest-centroid trained on subject 1 session 1: subject 1 session 2 {within:.3}, subjects 2-4 {across:.3}");
    // A nearest-centroid on RMS alone already separates most gestures within a subject, but
    // falls far on other people (rotation, anatomy and strategy differ). Chance is 1/15.
    assert!(within > 0.6, "within-subject RMS-centroid accuracy {within}");
    assert!(across < within - 0.25, "across-subject accuracy {across} vs within {within}");
    assert!(across < 0.5, "across-subject accuracy {across}: subjects are too alike");
}

/// Power fraction of `x` (sampled at fs) between lo and hi Hz, by a plain DFT.
fn band_fraction(x: &[f64], fs: f64, lo: f64, hi: f64) -> f64 {
    let n = x.len();
    let (mut inside, mut total) = (0.0, 0.0);
    for k in 1..n / 2 {
        let w = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
        let (mut re, mut im) = (0.0, 0.0);
        for (i, v) in x.iter().enumerate() {
            re += v * (w * i as f64).cos();
            im -= v * (w * i as f64).sin();
        }
        let p = re * re + im * im;
        let f = k as f64 * fs / n as f64;
        total += p;
        if f >= lo && f <= hi {
            inside += p;
        }
    }
    inside / total
}

#[test]
fn contraction_power_is_in_the_emg_band_and_rest_shows_mains() {
    let cfg = SimConfig { schedule: Schedule::Paper { reps: 1, hold_s: 1.0, rest_s: 1.0 }, ..SimConfig::default() };
    let (a, labels) = run(cfg);
    // Channel with the most power during "Hand Close" (gesture 9): its hold, skipping the ramp.
    let start = labels.iter().position(|l| *l == Some(9)).unwrap() + 400;
    let e = (0..8)
        .max_by(|&i, &j| {
            let p = |e: usize| (start..start + 1024).map(|k| (a[k * 8 + e] as f64).powi(2)).sum::<f64>();
            p(i).total_cmp(&p(j))
        })
        .unwrap();
    let x: Vec<f64> = (start..start + 1024).map(|k| a[k * 8 + e] as f64).collect();
    assert!(band_fraction(&x, 2000.0, 20.0, 450.0) > 0.9);
    // During rest the 50 Hz line stands out.
    let rest = labels.iter().position(|l| l.is_none()).unwrap() + 600;
    let r: Vec<f64> = (rest..rest + 1000).map(|k| a[k * 8] as f64).collect();
    assert!(band_fraction(&r, 2000.0, 48.0, 52.0) > 0.2, "mains share {}", band_fraction(&r, 2000.0, 48.0, 52.0));
}

#[test]
fn lift_off_and_artefacts() {
    let cfg = SimConfig {
        schedule: Schedule::Paper { reps: 1, hold_s: 0.5, rest_s: 0.0 },
        lift_off: vec![LiftOff { channel: 2, at_s: 1.0, kind: LiftOffKind::Flat }, LiftOff { channel: 5, at_s: 2.0, kind: LiftOffKind::Railed }],
        artefact_rate_hz: 2.0,
        ..SimConfig::default()
    };
    let (a, _) = run(cfg);
    let frames = a.len() / 8;
    assert!((2000..frames).all(|i| a[i * 8 + 2] == 0.0), "lifted electrode is flat");
    let railed = (4000..frames).filter(|i| a[i * 8 + 5].abs() >= 4.99).count();
    assert!(railed > (frames - 4000) / 10, "railed electrode hits the rail: {railed}");
    assert!(a.iter().all(|v| v.abs() <= 5.0));
    assert!(Simulator::new(SimConfig { lift_off: vec![LiftOff { channel: 9, at_s: 0.0, kind: LiftOffKind::Flat }], ..SimConfig::default() }).is_err());
}

#[test]
fn random_schedule_is_endless_and_labelled() {
    let cfg = SimConfig { schedule: Schedule::Random { hold_s: (0.2, 0.5), rest_s: 0.1, count: None }, ..SimConfig::default() };
    let mut sim = Simulator::new(cfg).unwrap();
    let (mut buf, mut labels) = (vec![0.0f32; 1000 * 8], vec![None; 1000]);
    let mut seen = [false; 15];
    for _ in 0..200 {
        let c = sim.read(&mut buf, &mut labels).unwrap().unwrap();
        for l in labels[..c.frames].iter().flatten() {
            seen[*l as usize] = true;
        }
    }
    assert!(seen.iter().filter(|s| **s).count() >= 12, "{seen:?}");
}

#[test]
fn a_script_is_performed_step_by_step_and_then_the_stream_ends() {
    let steps = vec![(None, 0.5), (Some(4u8), 1.0), (None, 0.25), (Some(9), 0.75)];
    let cfg = SimConfig { schedule: Schedule::Script(steps), ..SimConfig::default() };
    assert_eq!(Simulator::new(cfg.clone()).unwrap().total_frames(), Some(5000));
    let (data, labels) = run(cfg);
    assert_eq!(labels.len(), 5000);
    assert_eq!(data.len(), 5000 * 8);
    assert!(labels[..1000].iter().all(|l| l.is_none()));
    assert!(labels[1000..3000].iter().all(|l| *l == Some(4)));
    assert!(labels[3000..3500].iter().all(|l| l.is_none()));
    assert!(labels[3500..].iter().all(|l| *l == Some(9)));
    // Nonsense steps are refused, naming the step.
    for bad in [vec![], vec![(Some(15u8), 1.0)], vec![(None, 0.0)], vec![(Some(1), f64::NAN)]] {
        let e = Simulator::new(SimConfig { schedule: Schedule::Script(bad.clone()), ..SimConfig::default() }).unwrap_err();
        assert!(e.to_string().contains("schedule"), "{bad:?}: {e}");
    }
}
