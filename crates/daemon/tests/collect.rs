//! `daemon collect`: a prompted recording with the simulated subject performing the prompts,
//! read back as a session, calibrated from, and refused when the protocol is nonsense.

use std::path::PathBuf;

use emg_daemon::collect::{collect, CollectArgs};
use emg_daemon::config::Config;
use emg_io::mcap_io::{read_session, SessionMessage};

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("emg-collect-{}-{name}", std::process::id()))
}

fn args(out: PathBuf) -> CollectArgs {
    CollectArgs { out, gestures: vec!["Thumb".into(), "Index-Middle".into(), "Hand Close".into()], reps: 2, hold: 1.5, rest: 0.5, ready: 0.5, reaction: 0.5, in_order: false, seed: 7, quiet: true }
}

#[test]
fn a_prompted_session_is_labelled_by_the_prompts_and_feeds_calibration() {
    let out = tmp("prompted.mcap");
    let mut cfg = Config::default();
    cfg.source.realtime = false; // as fast as the simulator runs: the prompts follow the data
    let a = args(out.clone());
    let r = collect(&cfg, &a).unwrap();
    assert!(r.complete, "{r:?}");
    // 0.5 s ready + 2 reps x 3 gestures x (1.5 s hold + 0.5 s rest) at 2 kHz; each hold labelled
    // past its 0.5 s reaction.
    assert_eq!(r.written.frames, 1000 + 6 * 4000, "{r:?}");
    assert_eq!(r.written.labelled, 6 * 2000, "{r:?}");
    assert_eq!(r.written.trials, 2, "one trial per repetition: {r:?}");
    assert_eq!(r.lost_frames, 0);
    // The simulated subject followed the prompts 0.25 s late: every labelled frame is what it did.
    assert_eq!(r.agreement, Some(1.0), "{r:?}");

    let s = read_session(&out).unwrap();
    let events: Vec<(String, String, Option<i32>)> = s
        .messages
        .iter()
        .filter_map(|(_, m)| match m {
            SessionMessage::Event(e) => Some((e.kind.clone(), e.detail.clone(), e.label)),
            _ => None,
        })
        .collect();
    let count = |k: &str| events.iter().filter(|e| e.0 == k).count();
    assert_eq!(count("prompt"), 1 + 12, "{events:?}");
    assert_eq!(count("transition"), 12);
    assert_eq!(count("trial"), 2);
    let holds: Vec<&(String, String, Option<i32>)> = events.iter().filter(|e| e.0 == "prompt" && e.2.is_some()).collect();
    assert_eq!(holds.len(), 6);
    assert!(holds[0].1.starts_with("repetition 1 of 2, gesture 1 of 3: "), "{holds:?}");
    assert!(events.iter().any(|e| e.1.contains("Hand Close (flex thumb, index, middle, ring, little)")), "the fingers from the look-up table: {events:?}");
    // The labels in the file are the prompted classes only (Thumb, Index-Middle, Hand Close).
    let mut classes: Vec<u8> = s.raw().flat_map(|c| c.labels.iter().filter_map(|l| u8::try_from(*l).ok())).collect();
    classes.sort();
    classes.dedup();
    assert_eq!(classes.len(), 3, "{classes:?}");
    assert_eq!(s.metadata["session"]["prompted"], "true");

    // The session is what calibration reads.
    let cal = emg_daemon::calibrate::calibrate(&cfg, &out, 9).unwrap();
    assert_eq!(cal.recommended % 2, 1, "{}", cal.table());
    let _ = std::fs::remove_file(&out);
}

#[test]
fn a_nonsense_protocol_is_refused_before_a_file_exists() {
    let out = tmp("refused.mcap");
    let mut cfg = Config::default();
    cfg.source.realtime = false;
    let e = collect(&cfg, &CollectArgs { gestures: vec!["Fist".into()], ..args(out.clone()) }).unwrap_err();
    assert!(e.to_string().starts_with("--gestures: \"Fist\" is not a gesture"), "{e}");
    assert!(!out.exists());
}
