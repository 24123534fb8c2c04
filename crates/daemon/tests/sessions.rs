//! Sessions from any data, calibration and a session as the live source (issue 15, items 2, 4,
//! 5): a simulated session written through `emg_io::session_write` (the path
//! `emg_hand.write_session` takes) -> `daemon calibrate` -> `source.kind = "file"` through the
//! whole pipeline; CSV trials -> `daemon import-csv` -> calibrate and replay; bad input of each
//! kind refused with the file, field and value named, never a panic.
//!
//! Nothing here asserts a timing: runs are bounded by generous timeouts only, so a loaded
//! 2-core machine slows them down without failing them.

// A test fails by panicking: unwrap, expect and panic are its asserts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use emg_daemon::config::{Config, SourceKind};
use emg_daemon::monitor::View;
use emg_daemon::{calibrate, run_pipeline, RunOptions};
use emg_io::session_write::{write_session, WriteOptions};
use emg_io::sim::{Schedule, SimConfig, Simulator};
use emg_io::{Label, Source, StreamInfo};
use iceoryx2::prelude::*;

/// Voted accuracy the shipped model must reach on a training subject's new session played from
/// a file, over whole holds including the switching delay (chance is 1/15 = 0.067); the same
/// subject and session as `tests/pipeline.rs` (floor 0.5 there, on 20 s live, for the reason
/// given there); measured here 0.713 on 8.8 s.
const VOTED_ACCURACY_FLOOR: f64 = 0.55;

/// The pipeline runs share two cores: one at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("emg-daemon-sessions-{}-{name}", std::process::id()))
}

/// `count` random gestures of a training subject's new session, held 1.5-2.5 s each.
fn simulated(count: u32) -> (StreamInfo, Vec<f32>, Vec<Label>) {
    let cfg = SimConfig { subject_seed: 1, session_seed: 11, schedule: Schedule::Random { hold_s: (1.5, 2.5), rest_s: 0.0, count: Some(count) }, ..SimConfig::default() };
    let mut sim = Simulator::new(cfg).unwrap();
    let info = sim.info().clone();
    let (mut data, mut labels) = (Vec::new(), Vec::new());
    let (mut buf, mut lab) = (vec![0.0f32; 400 * info.channels], vec![None; 400]);
    while let Some(c) = sim.read(&mut buf, &mut lab).unwrap() {
        data.extend_from_slice(&buf[..c.frames * info.channels]);
        labels.extend_from_slice(&lab[..c.frames]);
    }
    (info, data, labels)
}

fn names() -> Vec<String> {
    emg_cnn::ModelSpec::table1().class_names
}

fn session(name: &str, count: u32) -> (PathBuf, usize) {
    let (info, data, labels) = simulated(count);
    let p = tmp(name);
    write_session(&p, &info, &data, &labels, None, &WriteOptions { class_names: names(), ..WriteOptions::default() }).unwrap();
    (p, labels.len())
}

/// The paper's real-time loop (100 ms hop, one engine thread), as `tests/pipeline.rs` runs it.
fn cfg(instance: &str, file: &Path) -> Config {
    let mut c = Config::default();
    c.window.hop = emg_daemon::config::Hop::Samples(200);
    c.model.threads = 1.into();
    c.ipc.instance = format!("{instance}_{}", std::process::id());
    c.source.kind = SourceKind::File;
    c.source.file.path = file.to_path_buf();
    c
}

#[test]
fn a_session_file_plays_through_the_pipeline_to_its_end_with_accuracy() {
    let (p, frames) = session("play.mcap", 4);
    let _g = serial();
    let c = cfg("file", &p);
    let t = Instant::now();
    // No duration: the end of the file ends the run (the bound is only against a hang).
    let rec = tmp("play-recorded.mcap");
    let opts = RunOptions { duration: Some(Duration::from_secs(120)), record: Some(rec.clone()), overwrite: true, view: View::Silent, fault: None, slow_engine: None };
    let r = run_pipeline::<local::Service>(&c, &opts).unwrap();
    let took = t.elapsed();
    let played_s = frames as f64 / 2000.0;
    let windows = frames / 200;
    eprintln!(
        "played {played_s:.1} s in {:.1} s: {} of {windows} windows, accuracy {:.3} (voted {:.3}), hand safe {}",
        took.as_secs_f64(),
        r.predictions,
        r.accuracy(),
        r.voted_accuracy(),
        r.stopped_safe
    );
    assert!(took < Duration::from_secs(100), "the end of the file ended the run ({took:?}), not the 120 s bound");
    assert!(took.as_secs_f64() >= 0.9 * played_s, "paced in real time: {played_s:.1} s of EMG took {took:?}");
    assert!(r.predictions as usize >= windows / 2, "{} of {windows} windows classified", r.predictions);
    assert_eq!(r.predictions_labelled, r.predictions, "every window of the session is labelled");
    assert!(r.voted_accuracy() >= VOTED_ACCURACY_FLOOR, "voted accuracy {:.3} (window {:.3})", r.voted_accuracy(), r.accuracy());
    assert!(r.stopped_safe, "the hand reached its safe state at the end of the file");
    // What the daemon recorded while playing the file replays to the same decisions.
    let rep = emg_daemon::replay::replay(&c, &rec).unwrap();
    assert!(rep.predictions as u64 + rep.skipped_live as u64 >= r.predictions / 2 && rep.predictions > 0, "{rep:?}");
    assert_eq!(rep.first_mismatch, None);
}

#[test]
fn a_looping_session_starts_again_after_a_gap() {
    let (p, frames) = session("loop.mcap", 1);
    let _g = serial();
    let mut c = cfg("loop", &p);
    c.source.file.repeat = true;
    let played_s = frames as f64 / 2000.0;
    let run_s = 2.5 * played_s + 1.0;
    let opts = RunOptions { duration: Some(Duration::from_secs_f64(run_s)), record: None, overwrite: false, view: View::Silent, fault: None, slow_engine: None };
    let r = run_pipeline::<local::Service>(&c, &opts).unwrap();
    eprintln!("{played_s:.1} s looped for {run_s:.1} s: {} windows, {} gaps", r.predictions, r.dropped_chunks);
    assert!(r.dropped_chunks >= 1, "each restart is a sequence gap: {}", r.dropped_chunks);
    assert!(r.predictions as f64 > 1.2 * (frames / 200) as f64, "{} windows: more than one pass", r.predictions);
    assert!(r.stopped_safe);
}

#[test]
fn a_session_that_does_not_fit_the_model_is_refused_naming_both_figures() {
    let _g = serial();
    for (name, channels, rate, want) in [("four.mcap", 4usize, 2000.0, ["four.mcap has 4 channels", "takes 8"]), ("rate.mcap", 8, 1000.0, ["rate.mcap was recorded at 1000 Hz", "expects 2000 Hz"])] {
        let p = tmp(name);
        let info = StreamInfo { channels, sample_rate_hz: rate, units: "mV".into() };
        let n = 2000;
        let data: Vec<f32> = (0..n * channels).map(|i| ((i * 7919) % 200) as f32 * 0.001).collect();
        write_session(&p, &info, &data, &vec![Some(1); n], None, &WriteOptions::default()).unwrap();
        let e = format!(
            "{:#}",
            run_pipeline::<local::Service>(
                &cfg(name.trim_end_matches(".mcap"), &p),
                &RunOptions { duration: Some(Duration::from_secs(30)), record: None, overwrite: false, view: View::Silent, fault: None, slow_engine: None }
            )
            .unwrap_err()
        );
        assert!(want.iter().all(|w| e.contains(w)), "{e}");
    }
    // A damaged file and a file that is not a session are refused, naming the file.
    let (p, _) = session("damaged.mcap", 1);
    let mut b = std::fs::read(&p).unwrap();
    let mid = b.len() / 2;
    b[mid] ^= 0xff;
    std::fs::write(&p, &b).unwrap();
    let e = format!(
        "{:#}",
        run_pipeline::<local::Service>(
            &cfg("damaged", &p),
            &RunOptions { duration: Some(Duration::from_secs(30)), record: None, overwrite: false, view: View::Silent, fault: None, slow_engine: None }
        )
        .unwrap_err()
    );
    assert!(e.contains("damaged.mcap: damaged, not played"), "{e}");
    let e = Config::parse("[source]\nkind = \"file\"\n", "f.toml").unwrap_err().to_string();
    assert_eq!(e, "f.toml: field `source.file.path`: must name the session to play (an MCAP file)");
    let ok = Config::parse("[source]\nkind = \"file\"\n[source.file]\npath = \"s.mcap\"\nloop = true\n", "f.toml").unwrap();
    assert!(ok.source.file.repeat && ok.source.file.path == Path::new("s.mcap"));
}

#[test]
fn calibrate_prints_a_table_and_recommends_an_odd_n() {
    let (p, _) = session("calibrate.mcap", 6);
    let mut c = Config::default();
    c.window.hop = emg_daemon::config::Hop::Samples(200);
    c.model.threads = 1.into();
    let r = calibrate::calibrate(&c, &p, 11).unwrap();
    let table = r.table();
    eprintln!("{table}");
    assert_eq!(r.calibration.sizes.iter().map(|s| s.n).collect::<Vec<_>>(), [1, 3, 5, 7, 9, 11]);
    assert_eq!(r.hop_ms, 100.0);
    assert_eq!((r.streams, r.calibration.segments), (1, 6), "one stream, six holds");
    assert!(r.windows > 40 && r.unlabelled == 0 && r.faults == 0, "{r:?}");
    assert!(r.recommended % 2 == 1 && r.recommended <= 11);
    assert!(r.window_correct * 2 > r.windows, "the model is right on most windows of a training subject: {} of {}", r.window_correct, r.windows);
    // The voter makes the output steadier: fewer changes inside holds at the recommended n than at 1.
    let at = |n: usize| r.calibration.sizes.iter().find(|s| s.n == n).unwrap();
    assert!(at(r.recommended).changes_inside_segments <= at(1).changes_inside_segments);
    for line in ["error %", "changes in holds", "holds never reached", "switching delay mean / worst ms", &format!("recommended: voter.fifo = {} (", r.recommended)] {
        assert!(table.contains(line), "{line:?} in\n{table}");
    }
    // Rest between the holds (unlabelled): voted on, not scored, and no new stream (the live
    // voter does not restart after a rest either).
    let cfg_rest = SimConfig { subject_seed: 1, session_seed: 11, schedule: Schedule::Random { hold_s: (1.5, 2.5), rest_s: 0.5, count: Some(4) }, ..SimConfig::default() };
    let mut sim = Simulator::new(cfg_rest).unwrap();
    let info = sim.info().clone();
    let (mut data, mut labels) = (Vec::new(), Vec::new());
    let (mut buf, mut lab) = (vec![0.0f32; 400 * info.channels], vec![None; 400]);
    while let Some(ch) = sim.read(&mut buf, &mut lab).unwrap() {
        data.extend_from_slice(&buf[..ch.frames * info.channels]);
        labels.extend_from_slice(&lab[..ch.frames]);
    }
    let q = tmp("rest.mcap");
    write_session(&q, &info, &data, &labels, None, &WriteOptions::default()).unwrap();
    let r = calibrate::calibrate(&c, &q, 5).unwrap();
    assert_eq!((r.streams, r.calibration.segments), (1, 4), "{r:?}");
    assert!(r.unlabelled >= 3 && r.calibration.unscored == r.unlabelled && r.table().contains("unlabelled windows voted on, not scored"), "{r:?}");
    // Bad bounds and unlabelled sessions are refused, naming what.
    assert!(calibrate::calibrate(&c, &p, 4).unwrap_err().to_string().starts_with("--max-n: "));
    let q = tmp("unlabelled.mcap");
    let (info, data, labels) = simulated(1);
    write_session(&q, &info, &data, &vec![None; labels.len()], None, &WriteOptions::default()).unwrap();
    let e = calibrate::calibrate(&c, &q, 5).unwrap_err().to_string();
    assert!(e.contains("unlabelled.mcap: no labelled window to calibrate on"), "{e}");
}

fn daemon(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_daemon")).args(args).output().unwrap()
}

fn text(o: &std::process::Output) -> (String, String) {
    (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

/// Simulated trials as CSV files (volts, `;`-separated, with a header), one per (gesture,
/// repetition), each held `hold_s`: repetition r is a session of the paper's schedule, cut by
/// its labels.
fn csv_trials(dir: &Path, gestures: &[u8], reps: u32, hold_s: f64) {
    let _ = std::fs::remove_dir_all(dir);
    std::fs::create_dir_all(dir).unwrap();
    for rep in 1..=reps {
        let cfg = SimConfig { subject_seed: 1, session_seed: 20 + u64::from(rep), schedule: Schedule::Paper { reps: 1, hold_s, rest_s: 0.0 }, ..SimConfig::default() };
        let mut sim = Simulator::new(cfg).unwrap();
        let c = sim.info().channels;
        let (mut buf, mut lab) = (vec![0.0f32; 200 * c], vec![None; 200]);
        let mut rows: Vec<String> = vec!["e1;e2;e3;e4;e5;e6;e7;e8\n".to_string(); 256];
        while let Some(ch) = sim.read(&mut buf, &mut lab).unwrap() {
            for i in 0..ch.frames {
                if let Some(g) = lab[i].filter(|g| gestures.contains(g)) {
                    let row: Vec<String> = buf[i * c..(i + 1) * c].iter().map(|v| format!("{}", v / 1000.0)).collect();
                    rows[usize::from(g)].push_str(&row.join(";"));
                    rows[usize::from(g)].push('\n');
                }
            }
        }
        for &g in gestures {
            std::fs::write(dir.join(format!("S1_G{g}_R{rep}.csv")), &rows[usize::from(g)]).unwrap();
        }
    }
    std::fs::write(dir.join("README.txt"), "not a trial").unwrap();
}

#[test]
fn csv_trials_import_calibrate_and_replay() {
    let dir = tmp("csv");
    csv_trials(&dir, &[0, 3, 7, 12], 2, 1.0);
    let out = tmp("imported.mcap");
    let gestures = names().join(",");
    let (o, e) = text(&daemon(&[
        "import-csv",
        dir.to_str().unwrap(),
        "--pattern",
        "S{subject}_G{class}_R{rep}.csv",
        "--rate",
        "2000",
        "--delimiter",
        ";",
        "--header",
        "--units",
        "V",
        "--gestures",
        &gestures,
        "--out",
        out.to_str().unwrap(),
    ]));
    assert!(o.contains("8 trials (4 classes, 2 repetitions), 16000 frames of 8 channels at 2000 Hz"), "{o}{e}");
    assert!(o.contains("ignored 1 file(s) that do not match the pattern: README.txt"), "{o}");
    let s = emg_io::mcap_io::read_session(&out).unwrap();
    assert!(s.recovery.complete);
    let raw: Vec<_> = s.raw().collect();
    assert!(raw.windows(2).filter(|w| w[1].seq != w[0].seq + u64::from(w[0].frames)).count() == 7, "a gap between each of the 8 trials");
    let o = daemon(&["calibrate", out.to_str().unwrap(), "--hop", "200", "--max-n", "7"]);
    let (so, se) = text(&o);
    assert!(o.status.success(), "{so}{se}");
    assert!(so.contains("in 8 stream(s), 8 holds") && so.contains("recommended: voter.fifo = "), "{so}");
    // Imported trials hold nothing classified live: replay says so and fails.
    let o = daemon(&["replay", out.to_str().unwrap(), "--hop", "200"]);
    let (so, se) = text(&o);
    assert!(!o.status.success() && se.contains("nothing to compare"), "{so}{se}");
    // --write-config: the rest of the file kept; a file that does not parse left alone.
    let cfg_file = tmp("hand.toml");
    std::fs::write(&cfg_file, "# my hand\n[window]\nhop = 200\n").unwrap();
    let o = daemon(&["calibrate", out.to_str().unwrap(), "--config", cfg_file.to_str().unwrap(), "--max-n", "7", "--write-config", cfg_file.to_str().unwrap()]);
    assert!(o.status.success(), "{:?}", text(&o));
    let written = std::fs::read_to_string(&cfg_file).unwrap();
    let n = Config::load(&cfg_file).unwrap().voter.fifo;
    assert!(written.starts_with("# my hand\n[window]\nhop = 200\n") && n % 2 == 1 && text(&o).0.contains(&format!("wrote voter.fifo = {n} to ")), "{written}");
    std::fs::write(&cfg_file, "[voter]\nfifo = 4\n").unwrap();
    let o = daemon(&["calibrate", out.to_str().unwrap(), "--hop", "200", "--max-n", "7", "--write-config", cfg_file.to_str().unwrap()]);
    let (_, se) = text(&o);
    assert!(!o.status.success() && se.contains("not overwriting a configuration that does not parse") && se.contains("voter.fifo"), "{se}");
    assert_eq!(std::fs::read_to_string(&cfg_file).unwrap(), "[voter]\nfifo = 4\n");
}

#[test]
fn bad_input_is_refused_naming_file_field_and_value_never_a_panic() {
    let dir = tmp("badcsv");
    let run = |files: &[(&str, &str)], extra: &[&str]| {
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        for (n, t) in files {
            std::fs::write(dir.join(n), t).unwrap();
        }
        let out = dir.join("s.mcap");
        let gestures = names().join(",");
        let mut args = vec!["import-csv", dir.to_str().unwrap(), "--rate", "2000", "--out", out.to_str().unwrap()];
        if !extra.contains(&"--pattern") {
            args.extend_from_slice(&["--pattern", "S{subject}_G{class}_R{rep}.csv"]);
        }
        if !extra.contains(&"--no-units") {
            args.extend_from_slice(&["--units", "mV"]);
        }
        if !extra.contains(&"--no-gestures") {
            args.extend_from_slice(&["--gestures", &gestures]);
        }
        args.extend(extra.iter().filter(|a| !a.starts_with("--no-")));
        let o = daemon(&args);
        let (so, se) = text(&o);
        assert!(!o.status.success() && !se.contains("panicked") && !out.exists(), "{so}{se}");
        se
    };
    let ok = "0.1,0.2\n0.3,0.4\n";
    let e = run(&[("S1_G1_R1.csv", ok), ("S1_G2_R1.csv", "0.1,0.2\n0.3,abc\n")], &[]);
    assert!(e.contains("S1_G2_R1.csv:2: column 2: \"abc\" is not a finite number"), "{e}");
    let e = run(&[("S1_G1_R1.csv", "0.1,0.2\ninf,0.2\n")], &[]);
    assert!(e.contains("S1_G1_R1.csv:2: column 1: \"inf\" is not a finite number"), "{e}");
    let e = run(&[("S1_G1_R1.csv", ok), ("S1_G1_Rx.csv", ok)], &[]);
    assert!(e.contains("S1_G1_Rx.csv: field {rep}: \"x\" is not a number"), "{e}");
    let e = run(&[("S1_G99_R1.csv", ok)], &[]);
    assert!(e.contains("S1_G99_R1.csv: field {class}: class 99 is out of range: there are 15 classes"), "{e}");
    let e = run(&[("S1_G1_R1.csv", "0.1,0.2\n0.3\n")], &[]);
    assert!(e.contains("S1_G1_R1.csv:2: 1 columns, expected 2"), "{e}");
    let e = run(&[("S1_G1_R1.csv", ok)], &["--columns", "0,5"]);
    assert!(e.contains("S1_G1_R1.csv:1: 2 columns, expected 6"), "{e}");
    let e = run(&[("S1_G1_R1.csv", ok)], &["--delimiter", "::"]);
    assert!(e.contains("--delimiter: one ASCII character or `tab`, found \"::\""), "{e}");
    let e = run(&[("S1_G1_R1.csv", ok)], &["--decimate", "0"]);
    assert!(e.contains("decimate must be >= 1, found 0"), "{e}");
    // Class names and units are stated, never assumed; whole numbers are counts, not mV.
    let e = run(&[("S1_G1_R1.csv", ok)], &["--no-gestures"]);
    assert!(e.contains("--gestures: name the classes in class order"), "{e}");
    let e = run(&[("S1_G1_R1.csv", ok)], &["--no-units"]);
    assert!(e.contains("--units: say what the samples are: mV, uV, V, or counts with --scale"), "{e}");
    let e = run(&[("S1_G1_R1.csv", ok)], &["--no-units", "--units", "counts"]);
    assert!(e.contains("--units counts: counts need the size of one count in mV"), "{e}");
    let e = run(&[("S1_G1_R1.csv", ok)], &["--scale", "1000"]);
    assert!(e.contains("--units mV: a scale (1000) is for counts only"), "{e}");
    let map = dir.with_extension("map.csv");
    std::fs::write(&map, format!("# file text,class name\nfist,{}\n", names()[3])).unwrap();
    let e = run(&[("S1_Gfist_R1.csv", ok), ("S1_Gopen_R1.csv", ok)], &["--pattern", "S{subject}_G{gesture}_R{rep}.csv", "--class-map", map.to_str().unwrap()]);
    assert!(e.contains("S1_Gopen_R1.csv: field {gesture}: \"open\" is not one of the gesture names") && e.contains("nor in the class map"), "{e}");
    std::fs::write(&map, "fist,Fist\n").unwrap();
    let e = run(&[("S1_Gfist_R1.csv", ok)], &["--pattern", "S{subject}_G{gesture}_R{rep}.csv", "--class-map", map.to_str().unwrap()]);
    assert!(e.contains("\"fist\" -> \"Fist\", which is not one of the gesture names"), "{e}");
    let e = run(&[("S1_G1_R1.csv", "12,-40\n7,3\n")], &[]);
    assert!(e.contains("S1_G1_R1.csv: the file: every sample is a whole number, as ADC counts are, but the units are mV"), "{e}");
    // A damaged session: calibrate and replay refuse it naming the file and the offset.
    let (p, _) = session("bad-calibrate.mcap", 1);
    let mut b = std::fs::read(&p).unwrap();
    let mid = b.len() / 2;
    b[mid] ^= 0xff;
    std::fs::write(&p, &b).unwrap();
    for cmd in ["calibrate", "replay"] {
        let o = daemon(&[cmd, p.to_str().unwrap()]);
        let (_, se) = text(&o);
        assert!(!o.status.success() && !se.contains("panicked") && se.contains("bad-calibrate.mcap: damaged, not ") && se.contains("offset"), "{cmd}: {se}");
    }
    let g = tmp("garbage.mcap");
    std::fs::write(&g, b"garbage").unwrap();
    let (_, se) = text(&daemon(&["calibrate", g.to_str().unwrap()]));
    assert!(se.contains("garbage.mcap: not an MCAP file"), "{se}");
}

/// `daemon replay` of a session with nothing classified live (written for training) has nothing
/// to compare: it says so and exits non-zero. Before, it printed "every decision matches the
/// recording bit for bit" with 0 compared and exit 0.
#[test]
fn replay_of_a_session_with_nothing_to_compare_fails_saying_so() {
    let (p, _) = session("nothing-to-compare.mcap", 2);
    let out = Command::new(env!("CARGO_BIN_EXE_daemon")).args(["replay", p.to_str().unwrap(), "--hop", "200"]).output().unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(!out.status.success(), "{stdout}\n{stderr}");
    assert!(!stdout.contains("matches the recording"), "{stdout}");
    assert!(stderr.contains("nothing to compare") && stderr.contains(p.to_str().unwrap()), "{stderr}");
    let _ = std::fs::remove_file(&p);
}

/// A session whose classes are not the model's, in name or order, is refused by every consumer
/// naming the first difference and both sides; before, a session imported with other gestures
/// (or none named, the paper's 15 assumed) was calibrated, replayed and played as the live
/// source as if its labels were the model's classes.
#[test]
fn a_session_naming_other_classes_is_refused_by_every_consumer_naming_both() {
    let (info, data, labels) = simulated(2);
    let p = tmp("other-classes.mcap");
    let mut other = names();
    other.swap(1, 2);
    write_session(&p, &info, &data, &labels, None, &WriteOptions { class_names: other, ..WriteOptions::default() }).unwrap();
    let want = format!("class 1 is \"{}\" in {}, \"{}\" in the model", names()[2], p.display(), names()[1]);
    for cmd in ["calibrate", "replay"] {
        let o = daemon(&[cmd, p.to_str().unwrap(), "--hop", "200"]);
        let (_, se) = text(&o);
        assert!(!o.status.success() && se.contains(&want), "{cmd}: {se}");
    }
    let mut cfg = Config::default();
    cfg.source.kind = SourceKind::File;
    cfg.source.file.path = p.clone();
    let e = emg_daemon::emg_source::LiveSource::open_for_model(&cfg, Some(&emg_daemon::model::ModelDesc::from(&emg_cnn::ModelSpec::table1()))).map(|_| ()).unwrap_err();
    assert!(format!("{e:#}").contains(&want), "{e:#}");
    let fewer: Vec<String> = names()[..7].to_vec();
    let labels7: Vec<Label> = labels.iter().map(|l| l.map(|c| c % 7)).collect();
    write_session(&p, &info, &data, &labels7, None, &WriteOptions { class_names: fewer, ..WriteOptions::default() }).unwrap();
    let (_, se) = text(&daemon(&["calibrate", p.to_str().unwrap(), "--hop", "200"]));
    assert!(se.contains(&format!("{} names 7 classes (", p.display())) && se.contains("has 15 ("), "{se}");
    let _ = std::fs::remove_file(&p);
}

/// The dataset: numbered raw binary trials (`classe_0.dat` .. `classe_27.dat`: int16
/// counts, 8 channels, 200 Hz, gesture = index % 7) imported with one command and no renaming,
/// then fitted; the same files said to be mV are refused as counts.
#[test]
fn numbered_binary_trials_import_with_one_command_and_fit() {
    let dir = tmp("classe");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let mut seed = 7u64;
    let mut noise = move || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((seed >> 33) as f64 / (1u64 << 31) as f64) - 0.5
    };
    for i in 0..28usize {
        let class = i % 7;
        let mut bytes = Vec::new();
        for _ in 0..400 {
            for ch in 0..8 {
                let amp = if ch == class { 3000.0 } else { 300.0 };
                bytes.extend_from_slice(&((noise() * amp) as i16).to_le_bytes());
            }
        }
        std::fs::write(dir.join(format!("classe_{i}.dat")), bytes).unwrap();
    }
    let out = tmp("classe.mcap");
    let gestures = "Neutral,Radial deviation,Wrist flexion,Ulnar deviation,Wrist extension,Hand close,Hand open";
    let base = [
        "import-csv",
        dir.to_str().unwrap(),
        "--pattern",
        "classe_{index}.dat",
        "--class",
        "index % 7",
        "--rep",
        "index / 7",
        "--format",
        "binary",
        "--dtype",
        "int16",
        "--channels",
        "8",
        "--gestures",
        gestures,
        "--rate",
        "200",
        "--out",
        out.to_str().unwrap(),
    ];
    let o = daemon(&[&base[..], &["--units", "mV"]].concat());
    assert!(!o.status.success() && text(&o).1.contains("classe_0.dat: the file: every sample is a whole number"), "{:?}", text(&o));
    let o = daemon(&[&base[..], &["--units", "counts", "--scale", "0.001"]].concat());
    let (so, se) = text(&o);
    assert!(o.status.success() && so.contains("28 trials (7 classes, 4 repetitions), 11200 frames of 8 channels at 200 Hz"), "{so}{se}");
    let s = emg_io::mcap_io::read_session(&out).unwrap();
    let d = emg_io::session_desc::SessionDesc::of(&s).unwrap();
    assert_eq!(d.class_names.unwrap().join(","), gestures);
    let model = tmp("classe.safetensors");
    let _ = std::fs::remove_file(&model);
    let o = daemon(&["fit", out.to_str().unwrap(), "--out", model.to_str().unwrap(), "--hop", "5"]);
    let (so, se) = text(&o);
    assert!(o.status.success() && model.exists(), "{so}{se}");
    let _ = (std::fs::remove_dir_all(&dir), std::fs::remove_file(&out), std::fs::remove_file(&model));
}
