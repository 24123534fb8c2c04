//! The whole pipeline: in one process over `local` iceoryx2 services (accuracy, faults, replay)
//! and across processes over `ipc` services (daemon + separate recorder).

// A test fails by panicking: unwrap, expect and panic are its asserts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::PathBuf;
use std::time::Duration;

use emg_daemon::config::{Bus, Config, DacChannel, HandKind, SourceKind};
use emg_daemon::monitor::View;
use emg_daemon::payload::{FaultKind, Health, Stage};
use emg_daemon::stage::InjectedFault;
use emg_daemon::{replay, run_pipeline, RunOptions};
use iceoryx2::prelude::*;

/// Voted accuracy the shipped model must reach on a training subject's new session, over whole
/// gesture holds including the switching delay after each change (chance is 1/15 = 0.067).
/// Measured with the default model of session 13 on a 2-core Xeon (Skylake-SP): 0.596, 0.608,
/// 0.611 (beside a CPU hog) on the 20 s below, 0.640 on the I2C test's 24 s, 0.650 over LSL;
/// the figure moves with the switching delay, which is timing (a floor of 0.6 failed CI at
/// 0.596). What the floor must catch is a pipeline that garbles the signal: the same model on
/// this session's windows (Python `Model.predict`, window accuracy 0.659 as delivered) scores
/// 0.458 with the signal 10 x too large, 0.411 at half gain, 0.338 with channels 0 and 1
/// swapped, 0.224 with the channels rotated by one: all below 0.5.
const VOTED_ACCURACY_FLOOR: f64 = 0.5;

/// The pipeline tests share two cores: one at a time, so that none starves another.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// The paper's real-time loop (100 ms hop, one engine thread), which leaves CPU to spare on a
/// shared 2-core machine; the 10 ms hop is exercised by `ten_ms_hop_runs` and the benchmark.
fn cfg(instance: &str) -> Config {
    let mut c = Config::default();
    c.window.hop = emg_daemon::config::Hop::Samples(200);
    c.model.threads = 1.into();
    c.ipc.instance = format!("{instance}_{}", std::process::id());
    c.source.subject_seed = 1; // a training subject
    c.source.session_seed = 11; // a session the model has not seen
    c.source.hold_s = [1.5, 2.5];
    c
}

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("emg-daemon-{}-{name}", std::process::id()))
}

/// Waits, at most `limit`, for a report of the inference stage on `instance`'s health service
/// that satisfies `want` (the service is looked for until it exists): the tests act when the
/// daemon says it is ready, not after a sleep that a busy machine outlasts.
/// The details of a recording's events of one kind, in order.
fn events<'a>(session: &'a emg_io::mcap_io::Session, kind: &str) -> Vec<&'a str> {
    session
        .messages
        .iter()
        .filter_map(|(_, m)| match m {
            emg_io::mcap_io::SessionMessage::Event(e) if e.kind == kind => Some(e.detail.as_str()),
            _ => None,
        })
        .collect()
}

fn wait_for_health<S: Service>(instance: &str, limit: Duration, what: &str, want: impl Fn(&Health) -> bool) -> Health {
    let node = emg_daemon::ipc::node::<S>().unwrap();
    let t0 = std::time::Instant::now();
    let health = loop {
        if let Ok(f) = emg_daemon::ipc::open::<S, Health>(&node, instance, "health", 16, emg_daemon::ipc::Open::Existing) {
            break emg_daemon::ipc::subscriber(&f, 16).unwrap();
        }
        assert!(t0.elapsed() < limit, "no health service on {instance} within {limit:?} (waiting for {what})");
        std::thread::sleep(Duration::from_millis(20));
    };
    loop {
        while let Some(h) = health.receive().unwrap() {
            if h.stage == Stage::Inference as u32 && want(&h) {
                return *h;
            }
        }
        assert!(t0.elapsed() < limit, "the daemon on {instance} did not report {what} within {limit:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn simulated_session_in_one_process_is_classified_and_replays_bit_for_bit() {
    let _g = serial();
    let c = cfg("acc");
    let rec = tmp("session.mcap");
    let opts = RunOptions { duration: Some(Duration::from_secs(20)), record: Some(rec.clone()), overwrite: true, view: View::Silent, fault: None, slow_engine: None };
    let r = run_pipeline::<local::Service>(&c, &opts).unwrap();
    assert!(r.predictions > 100, "{} windows in 20 s at a 100 ms hop (200 due)", r.predictions);
    eprintln!("voted accuracy {:.3} (window {:.3}) over {} windows, {} dropped", r.voted_accuracy(), r.accuracy(), r.predictions, r.dropped_windows);
    assert!(r.voted_accuracy() >= VOTED_ACCURACY_FLOOR, "voted accuracy {:.3} (window {:.3})", r.voted_accuracy(), r.accuracy());
    assert!(r.latency.count() > 100);
    // Every stage's latency is measured: the inference stage per window, the decision stage
    // per command, the hand stage once per control period that applied a new command.
    assert!(r.inference_stage.count() > 100 && r.decision_stage.count() > 100, "{} {}", r.inference_stage.count(), r.decision_stage.count());
    assert!(r.hand_stage.count() > 50 && r.to_hand.count() == r.hand_stage.count());
    assert!(r.decision_stage.quantile_ms(0.5) < r.inference_stage.quantile_ms(0.5), "the voter is cheaper than the CNN");
    // No signal fault on a clean signal. A stage stall is not one: on a loaded machine the
    // engine can miss the watchdog, which the report counts and the hand answers correctly.
    for kind in [FaultKind::FlatLine, FaultKind::Saturation, FaultKind::NotANumber, FaultKind::SourceError] {
        assert!(!r.faults.contains_key(kind.name()), "no signal faults on a clean signal: {:?}", r.faults);
    }
    if !r.faults.is_empty() {
        eprintln!("stalls on this machine (not a failure): faults {:?}, stalls {:?}", r.faults, r.stalls);
    }
    // Deadlines are accounted per minute: one (incomplete) minute here, holding every window
    // classified, and its line is in the recording.
    assert_eq!(r.minutes.len(), 1, "{:?}", r.minutes);
    assert!(r.minutes[0].counts.windows >= r.predictions, "{:?} against {} predictions", r.minutes, r.predictions);
    assert_eq!(r.minutes[0].counts, r.totals, "the minute holds the run's final totals");
    assert_eq!((r.totals.dropped, r.totals.late), (r.dropped_windows, r.late_commands));
    assert!(r.late_commands <= r.totals.windows, "{} late commands of {} windows classified", r.late_commands, r.totals.windows);
    let session = emg_io::mcap_io::read_session(&rec).unwrap();
    let deadlines = events(&session, "deadlines");
    assert_eq!(deadlines.len(), 1, "{deadlines:?}");
    assert!(deadlines[0].starts_with("minute 1 (the last, ") && deadlines[0].contains("windows classified"), "{deadlines:?}");
    assert!(session.metadata["session"]["realtime"].contains("SCHED_FIFO"), "{:?}", session.metadata["session"].get("realtime"));
    // The recording names its classes and units, so every consumer can check them.
    let desc = emg_io::session_desc::SessionDesc::of(&session).unwrap();
    assert_eq!((desc.class_names, desc.units.as_str()), (Some(emg_cnn::ModelSpec::table1().class_names), "mV"));
    // The recording replays to the same decisions.
    let rep = replay::replay(&c, &rec).unwrap();
    assert!(rep.predictions > 100 && rep.votes > 100, "{rep:?}");
    assert_eq!(rep.first_mismatch, None);
}

fn with_fault(kind: FaultKind, name: &str) -> emg_daemon::monitor::Report {
    let _g = serial();
    let c = cfg(name);
    let fault = InjectedFault { kind, channel: 3, from_s: 2.0, to_s: 3.0 };
    let opts = RunOptions { duration: Some(Duration::from_secs(5)), record: None, overwrite: false, view: View::Silent, fault: Some(fault), slow_engine: None };
    run_pipeline::<local::Service>(&c, &opts).unwrap()
}

#[test]
fn flat_line_saturation_and_nan_put_the_hand_in_its_safe_state_and_recover() {
    for (kind, name) in [(FaultKind::FlatLine, "flat"), (FaultKind::Saturation, "sat"), (FaultKind::NotANumber, "nan")] {
        let r = with_fault(kind, name);
        assert_eq!(r.faults.get(kind.name()).copied().unwrap_or(0), 1, "{kind:?}: {:?}", r.faults);
        assert!(r.safe_samples > 20, "{kind:?}: {} safe samples", r.safe_samples);
        assert!(r.safe_samples < r.hand_samples / 2, "{kind:?}: recovered after the fault");
    }
}

#[test]
fn source_stall_trips_the_watchdog() {
    let r = with_fault(FaultKind::SourceStall, "stall");
    // About 1 s of the 5 s without samples: the hand sat in its safe state for it.
    assert!(r.safe_samples > 100, "{} of {} hand samples safe", r.safe_samples, r.hand_samples);
    assert!(r.safe_samples < r.hand_samples * 3 / 5);
    // ... and the health service said why.
    assert_eq!(r.faults.get("source stall"), Some(&1), "{:?}", r.faults);
    assert_eq!(r.stalls.get("source"), Some(&1), "{:?}", r.stalls);
}

#[test]
fn a_stalled_inference_stage_trips_the_watchdog_and_is_named() {
    // The source keeps producing; the inference stage freezes for 1 s.
    let r = with_fault(FaultKind::StageStall, "stage");
    assert_eq!(r.stalls.get("inference"), Some(&1), "faults {:?}, stalls {:?}", r.faults, r.stalls);
    assert!(r.safe_samples > 100, "{} of {} hand samples safe", r.safe_samples, r.hand_samples);
    assert!(r.safe_samples < r.hand_samples * 3 / 5, "control resumed after the stall");
    assert!(r.dropped_chunks > 0, "the raw chunks lost while it was frozen are counted");
}

#[test]
fn the_whole_i2c_path_on_simulated_buses_classifies_the_subject() {
    // EMG board (8 x ADS112C04) and hand (LTC2605 + 5 x ADS112C04), real drivers, chip models.
    let _g = serial();
    let mut c = cfg("i2cboth");
    c.source.kind = SourceKind::I2c;
    c.source.i2c.bus = Bus::Sim;
    c.hal.kind = HandKind::I2c;
    c.hal.bus = Bus::Sim;
    // 24 s: about a dozen holds of 1.5-2.5 s. Over 12 s (five or six holds) one gesture more
    // or less decided the figure: 0.597 with the default model of session 13 against 0.723
    // with the one before; over 24 s 0.640 against 0.707 (over whole sessions 11-13 of
    // subjects 1-4 the newer file scores 67.0 % of windows against 65.9 %, and 65.9 against
    // 67.6 on this subject's session 11).
    let opts = RunOptions { duration: Some(Duration::from_secs(24)), record: None, overwrite: false, view: View::Silent, fault: None, slow_engine: None };
    let r = run_pipeline::<local::Service>(&c, &opts).unwrap();
    assert!(r.predictions > 160, "{} windows", r.predictions);
    assert!(r.voted_accuracy() >= VOTED_ACCURACY_FLOOR, "voted accuracy {:.3} through the converters", r.voted_accuracy());
    eprintln!("voted accuracy through the converters: {:.3}", r.voted_accuracy());
    assert!(r.faults.is_empty(), "{:?}", r.faults);
    assert!(r.peak_position > 0.5 && r.hand_errors == 0);
    // A converter address that is not on the bus stops the start, named.
    c.source.i2c.bus = Bus::Device("/dev/i2c-emg-board-missing".into());
    let e = run_pipeline::<local::Service>(&c, &opts).unwrap_err();
    assert!(format!("{e:#}").contains("/dev/i2c-emg-board-missing"), "{e:#}");
}

#[test]
fn an_emg_bus_error_is_reported_puts_the_hand_safe_and_control_resumes() {
    let _g = serial();
    let mut c = cfg("i2cerr");
    c.source.kind = SourceKind::I2c;
    c.source.i2c.bus = Bus::Sim;
    let fault = InjectedFault { kind: FaultKind::SourceError, channel: 0, from_s: 2.0, to_s: 3.0 };
    let opts = RunOptions { duration: Some(Duration::from_secs(6)), record: None, overwrite: false, view: View::Silent, fault: Some(fault), slow_engine: None };
    let r = run_pipeline::<local::Service>(&c, &opts).unwrap();
    assert_eq!(r.faults.get("source error"), Some(&1), "{:?}", r.faults);
    assert!(r.dropped_chunks > 0, "the lost frames are a gap in the stream, not glued together");
    assert!(r.safe_samples > 100, "{} of {} hand samples safe", r.safe_samples, r.hand_samples);
    assert!(r.safe_samples < r.hand_samples * 3 / 5, "control resumed");
}

#[test]
fn the_i2c_hand_on_a_simulated_bus_is_driven_through_the_real_drivers() {
    let _g = serial();
    let mut c = cfg("i2c");
    c.hal.kind = HandKind::I2c;
    c.hal.bus = Bus::Sim;
    c.hal.dac.channels = [DacChannel::E, DacChannel::D, DacChannel::C, DacChannel::B, DacChannel::A]; // a rewired board
    let opts = RunOptions { duration: Some(Duration::from_secs(8)), record: None, overwrite: false, view: View::Silent, fault: None, slow_engine: None };
    let r = run_pipeline::<local::Service>(&c, &opts).unwrap();
    assert_eq!(r.hand_errors, 0);
    assert!(r.peak_position > 0.5, "the flex sensors read the fingers moving: peak {}", r.peak_position);
    assert!(r.safe_samples < r.hand_samples / 4, "{} of {} safe", r.safe_samples, r.hand_samples);
    // A bus that does not exist stops the start and is named.
    c.hal.bus = Bus::Device("/dev/i2c-emg-hand-missing".into());
    let e = run_pipeline::<local::Service>(&c, &opts).unwrap_err();
    assert!(format!("{e:#}").contains("/dev/i2c-emg-hand-missing"), "{e:#}");
}

#[test]
fn ten_ms_hop_runs() {
    let _g = serial();
    let mut c = cfg("hop10");
    c.window.hop = emg_daemon::config::Hop::Samples(20);
    c.model.threads = 2.into();
    let opts = RunOptions { duration: Some(Duration::from_secs(4)), record: None, overwrite: false, view: View::Silent, fault: None, slow_engine: None };
    let r = run_pipeline::<local::Service>(&c, &opts).unwrap();
    // Skipped windows are counted, never hidden: every due window (about 390 in 4 s) is
    // classified or dropped. How many are classified depends on the machine (a debug build
    // beside a CPU hog classified 82 and dropped 308), so only a floor that any machine meets.
    assert!(r.predictions >= 20, "{} windows classified in 4 s ({} dropped)", r.predictions, r.dropped_windows);
    assert!(r.predictions + r.dropped_windows >= 200, "{} classified + {} dropped of about 390 due", r.predictions, r.dropped_windows);
    // Two engine threads: the first one's sleep for the second lies inside its time off the CPU
    // (up to the microseconds of going to sleep, a few times a window).
    let off = r.totals.off_cpu;
    assert!(off.asleep_ns <= off.ns + r.totals.windows * 100_000, "{off:?} over {} windows", r.totals.windows);
}

#[test]
fn late_commands_and_dropped_windows_are_counted() {
    // A hop of one sample (0.5 ms at 2 kHz) that no engine meets: 19 of every chunk's 20 windows
    // are superseded (dropped), and every command reaches the hand after the next window was
    // due (late). Both are counted, per minute too, and none is hidden.
    let _g = serial();
    let mut c = cfg("late");
    c.window.hop = emg_daemon::config::Hop::Samples(1);
    let opts = RunOptions { duration: Some(Duration::from_secs(3)), record: None, overwrite: false, view: View::Silent, fault: None, slow_engine: None };
    let r = run_pipeline::<local::Service>(&c, &opts).unwrap();
    assert!(r.predictions >= 10, "{} windows classified", r.predictions);
    assert!(r.dropped_windows >= 10 * r.predictions, "{} dropped, {} classified", r.dropped_windows, r.predictions);
    // Every late command is a classified window's (the observer may have missed predictions on a
    // busy core, so the bound is the inference stage's own count).
    assert!(r.late_commands >= r.predictions / 2 && r.late_commands <= r.totals.windows, "{} late of {} classified ({} seen)", r.late_commands, r.totals.windows, r.predictions);
    let m = r.worst_minute().expect("a minute with misses");
    assert_eq!((m.index, r.minutes.len()), (0, 1), "{:?}", r.minutes);
    assert!(m.counts.late > 0 && m.counts.dropped > 0, "{m:?}");
}

/// A `daemon --sim` process on `instance` for `seconds` at the paper's 100 ms hop, returned
/// once its health service reports classified windows.
fn sim_daemon_classifying(instance: &str, seconds: u32) -> std::process::Child {
    let daemon = std::process::Command::new(env!("CARGO_BIN_EXE_daemon"))
        .args(["--sim", "--quiet", "--duration", &seconds.to_string(), "--hop", "200", "--threads", "1", "--instance", instance])
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    wait_for_health::<ipc::Service>(instance, Duration::from_secs(30), "classified windows", |h| h.windows > 0);
    daemon
}

#[test]
fn daemon_and_a_separate_recorder_process() {
    let _g = serial();
    let inst = format!("mp_{}", std::process::id());
    let out = tmp("mp.mcap");
    let exe = env!("CARGO_BIN_EXE_daemon");
    // Joins a running daemon once it has classified windows.
    let mut daemon = sim_daemon_classifying(&inst, 10);
    let rec = std::process::Command::new(exe).args(["record", "--out", out.to_str().unwrap(), "--duration", "3", "--instance", &inst]).output().unwrap();
    assert!(rec.status.success(), "{}", String::from_utf8_lossy(&rec.stderr));
    assert!(daemon.wait().unwrap().success());
    let s = emg_io::mcap_io::read_session(&out).unwrap();
    assert!(s.recovery.complete);
    let raw = s.raw().count();
    let preds = s.messages.iter().filter(|(_, m)| matches!(m, emg_io::mcap_io::SessionMessage::Prediction(_))).count();
    assert!(raw > 100 && preds > 15, "{raw} raw chunks, {preds} predictions recorded from the other process");
    // One time base: hand positions (stamped with monotonic time in the daemon) land inside the
    // stream time of the raw EMG recorded next to them.
    let raw_ts: Vec<u64> = s.raw().map(|r| r.timestamp_ns).collect();
    let (lo, hi) = (raw_ts[0], *raw_ts.last().unwrap());
    let pos: Vec<u64> = s.messages.iter().filter_map(|(_, m)| if let emg_io::mcap_io::SessionMessage::Position(p) = m { Some(p.timestamp_ns) } else { None }).collect();
    assert!(pos.len() > 100, "{} positions", pos.len());
    let outside = pos.iter().filter(|t| **t + 200_000_000 < lo || **t > hi + 200_000_000).count();
    assert_eq!(outside, 0, "positions outside the raw stream's time [{lo}, {hi}] ns: {outside} of {}", pos.len());
    // The recorder joined a running daemon: its session still replays decision for decision.
    // It holds no configuration: with the default `hop = "auto"` replay and calibrate take the
    // hop of its predictions (100 ms), not the 10 ms base hop.
    let mut c = Config::default();
    c.model.threads = 1.into();
    let rep = replay::replay(&c, &out).unwrap();
    assert_eq!(rep.first_mismatch, None, "{rep:?}");
    assert!(rep.predictions > 15 && rep.votes > 10, "{rep:?}");
    assert!(rep.hop == 200 && rep.hop_from_predictions && !rep.settings_from_recording, "{rep:?}");
    assert!(rep.skipped_live < 3, "windows the live run did classify read as skipped: {rep:?}");
    let cal = emg_daemon::calibrate::calibrate(&c, &out, 9).unwrap();
    assert_eq!(cal.hop_ms, 100.0, "calibrated at the hop the session ran at");
}

#[test]
fn a_recorder_stopped_for_a_second_loses_no_frame() {
    // The recorder runs at normal priority; on a machine whose real-time stages fill the cores it
    // waits for long stretches. Stopped outright for 1.2 s (SIGSTOP), it must still record every
    // raw chunk: the services buffer about 2.5 s for it (the first version's 640 ms lost some).
    let _g = serial();
    let inst = format!("stop_{}", std::process::id());
    let out = tmp("stopped-recorder.mcap");
    let _ = std::fs::remove_file(&out);
    let exe = env!("CARGO_BIN_EXE_daemon");
    let mut daemon = sim_daemon_classifying(&inst, 12);
    let mut rec = std::process::Command::new(exe).args(["record", "--out", out.to_str().unwrap(), "--duration", "5", "--instance", &inst]).stdout(std::process::Stdio::null()).spawn().unwrap();
    // The recorder subscribes before it creates its file.
    let t0 = std::time::Instant::now();
    while !out.exists() && t0.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(out.exists(), "the recorder did not start within 20 s");
    std::thread::sleep(Duration::from_millis(300));
    assert!(rec.try_wait().unwrap().is_none(), "the recorder ended before it could be stopped");
    let pid = rec.id() as libc::pid_t;
    assert_eq!(unsafe { libc::kill(pid, libc::SIGSTOP) }, 0);
    std::thread::sleep(Duration::from_millis(1200));
    let continued = unsafe { libc::kill(pid, libc::SIGCONT) };
    let daemon_ran_through = daemon.try_wait().unwrap().is_none();
    assert_eq!(continued, 0);
    assert!(rec.wait().unwrap().success());
    assert!(daemon.wait().unwrap().success());
    assert!(daemon_ran_through, "the daemon ended while the recorder was stopped: nothing was tested");
    let s = emg_io::mcap_io::read_session(&out).unwrap();
    let chunks: Vec<(u64, u64)> = s.raw().map(|r| (r.seq, r.frames as u64)).collect();
    // The recording spans the stop: at least the 0.3 s before it, the 1.2 s and some after.
    let span = chunks.last().map_or(0, |l| l.0 + l.1) - chunks.first().map_or(0, |f| f.0);
    assert!(span > 2 * 2000, "the recording spans {span} frames, not the 1.2 s stop and around it");
    let gaps: Vec<String> = chunks.windows(2).filter(|w| w[0].0 + w[0].1 != w[1].0).map(|w| format!("{} -> {}", w[0].0 + w[0].1, w[1].0)).collect();
    assert!(gaps.is_empty(), "frames lost from the recording (expected seq -> recorded): {gaps:?}");
}

#[test]
fn hot_reload_refuses_a_bad_file_and_swaps_a_good_one() {
    let _g = serial();
    let mut c = cfg("reload");
    let path = tmp("reload-model.safetensors");
    std::fs::copy(&c.model.path, &path).unwrap();
    c.model.path = path.clone();
    // Long enough for both reloads on a stalled machine; each step waits for the daemon's report.
    let opts = RunOptions { duration: Some(Duration::from_secs(15)), record: None, overwrite: false, view: View::Silent, fault: None, slow_engine: None };
    let good = std::fs::read(&path).unwrap();
    let p2 = path.clone();
    let inst = c.ipc.instance.clone();
    let t = std::thread::spawn(move || {
        let limit = Duration::from_secs(12);
        wait_for_health::<local::Service>(&inst, limit, "classified windows", |h| h.windows > 0);
        std::fs::write(&p2, &good[..good.len() / 2]).unwrap(); // truncated: must be refused
        emg_daemon::request_reload();
        let h = wait_for_health::<local::Service>(&inst, limit, "the refused reload", |h| h.reload_failures > 0);
        assert_eq!((h.reloads, h.reload_failures), (0, 1), "the truncated file was refused, nothing swapped in");
        std::fs::write(&p2, &good).unwrap();
        // SIGHUP does what request_reload does.
        unsafe { libc::raise(libc::SIGHUP) };
        let h = wait_for_health::<local::Service>(&inst, limit, "the good reload", |h| h.reloads > 0);
        (h.reloads, h.reload_failures)
    });
    let r = run_pipeline::<local::Service>(&c, &opts).unwrap();
    let seen = t.join().unwrap();
    let _ = std::fs::remove_file(&path); // 32 MB per run otherwise
    assert_eq!(seen, (1, 1), "the health service reported one refused, one swapped in");
    assert_eq!(r.reloads, (1, 1), "one refused, one swapped in");
    // 15 s at a 100 ms hop is at most 150 windows; the loop kept going through both reloads.
    assert!(r.predictions > 40, "kept classifying through both: {}", r.predictions);
}

#[test]
fn a_control_command_reloads_the_model_only_when_enabled() {
    let _g = serial();
    for enabled in [false, true] {
        let mut c = cfg(if enabled { "ctl_on" } else { "ctl_off" });
        c.ipc.control = enabled;
        let path = tmp(if enabled { "ctl-on.safetensors" } else { "ctl-off.safetensors" });
        std::fs::copy(&c.model.path, &path).unwrap();
        c.model.path = path.clone();
        let opts = RunOptions { duration: Some(Duration::from_secs(15)), record: None, overwrite: false, view: View::Silent, fault: None, slow_engine: None };
        let inst = c.ipc.instance.clone();
        let p2 = path.clone();
        let t = std::thread::spawn(move || {
            wait_for_health::<local::Service>(&inst, Duration::from_secs(10), "classified windows", |h| h.windows > 0);
            // A request stamped in the future would answer every later request at once (with
            // the outcome of a reload that read the file before it changed): ignored. Its
            // publisher lives until the next request was answered, which the daemon takes after it.
            let forged = if enabled {
                let node = emg_daemon::ipc::node::<local::Service>()?;
                let f = emg_daemon::ipc::open::<local::Service, emg_daemon::payload::Control>(&node, &inst, "control", 4, emg_daemon::ipc::Open::Existing)?;
                let p = f.publisher_builder().create().map_err(|e| anyhow::anyhow!("{e:?}"))?;
                let s = p.loan_uninit().map_err(|e| anyhow::anyhow!("{e:?}"))?;
                let delivered =
                    s.write_payload(emg_daemon::payload::Control { sent_ns: u64::MAX, kind: emg_daemon::payload::Control::RELOAD_MODEL, _pad: 0 }).send().map_err(|e| anyhow::anyhow!("{e:?}"))?;
                assert_eq!(delivered, 1, "the daemon's control subscriber took the forged request");
                Some((node, f, p))
            } else {
                None
            };
            let first = emg_daemon::reload_model::<local::Service>(&inst, Duration::from_secs(8))?;
            drop(forged);
            // A damaged file: the command says it was refused.
            let good = std::fs::read(&p2).unwrap();
            std::fs::write(&p2, &good[..good.len() / 3]).unwrap();
            let second = emg_daemon::reload_model::<local::Service>(&inst, Duration::from_secs(8))?;
            anyhow::Ok((first, second))
        });
        let r = run_pipeline::<local::Service>(&c, &opts).unwrap();
        let sent = t.join().unwrap();
        let _ = std::fs::remove_file(&path);
        if enabled {
            let (first, second) = sent.unwrap();
            assert_eq!(first, emg_daemon::ReloadOutcome::SwappedIn, "the command reports the reload done");
            assert_eq!(second, emg_daemon::ReloadOutcome::Refused, "the command reports the damaged file refused");
            assert_eq!(r.reloads, (1, 1), "one swapped in, one refused");
        } else {
            let e = sent.unwrap_err().to_string();
            assert!(e.contains("no daemon listens for control commands"), "{e}");
            assert_eq!(r.reloads, (0, 0), "a daemon without ipc.control ignores the service");
        }
    }
}

#[test]
fn a_killed_daemon_leaves_nothing_that_blocks_the_next_start() {
    let _g = serial();
    let inst = format!("kill_{}", std::process::id());
    let exe = env!("CARGO_BIN_EXE_daemon");
    let args = ["--sim", "--quiet", "--hop", "200", "--threads", "1", "--instance", &inst];
    // More SIGKILLs than the services have publisher slots (4; `command` has two publishers per
    // daemon): without dead-node cleanup the third start could not create its ports.
    for round in 0..4 {
        let mut d = std::process::Command::new(exe).args(args).stdout(std::process::Stdio::piped()).spawn().unwrap();
        // (A subscriber here could hold a killed daemon's stale service: a plain wait instead.)
        std::thread::sleep(Duration::from_millis(2500));
        assert!(d.try_wait().unwrap().is_none(), "round {round}: the daemon exited early");
        d.kill().unwrap(); // SIGKILL: no destructor runs, the iceoryx2 resources stay behind
        d.wait().unwrap();
    }
    let out = std::process::Command::new(exe).args(args).args(["--duration", "6"]).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}\n{}", text, String::from_utf8_lossy(&out.stderr));
    let windows: u64 = text.split("stopped: ").nth(1).and_then(|t| t.split(' ').next()).and_then(|n| n.parse().ok()).unwrap_or(0);
    assert!(windows > 15, "the fifth daemon classified {windows} windows:\n{text}");
}

#[test]
fn a_session_with_a_gap_replays_as_it_ran_live() {
    // A source stall loses about a second of raw EMG: live, the gap resets the window history,
    // and so must replay, window for window (no window "skipped live" around the gap).
    let _g = serial();
    let c = cfg("gapreplay");
    let rec = tmp("gap.mcap");
    let fault = InjectedFault { kind: FaultKind::SourceStall, channel: 0, from_s: 2.0, to_s: 3.0 };
    let opts = RunOptions { duration: Some(Duration::from_secs(6)), record: Some(rec.clone()), overwrite: true, view: View::Silent, fault: Some(fault), slow_engine: None };
    let r = run_pipeline::<local::Service>(&c, &opts).unwrap();
    assert!(r.dropped_chunks > 0, "the stall is a gap");
    let rep = replay::replay(&c, &rec).unwrap();
    assert_eq!(rep.first_mismatch, None, "{rep:?}");
    assert!(rep.predictions > 20, "{rep:?}");
    assert_eq!(rep.skipped_live, r.dropped_windows as usize, "replay sees exactly the windows live skipped: {rep:?}");
}

#[test]
fn a_recording_replays_at_its_own_hop_and_voter_whatever_the_configuration_given() {
    // Recorded at a 100 ms hop with a FIFO of 5; replayed with the defaults' 10 ms hop and a
    // FIFO of 7: the windows and votes compared are the recording's, none reads as skipped.
    let _g = serial();
    let c = cfg("ownhop");
    let rec = tmp("ownhop.mcap");
    let opts = RunOptions { duration: Some(Duration::from_secs(4)), record: Some(rec.clone()), overwrite: true, view: View::Silent, fault: None, slow_engine: None };
    let r = run_pipeline::<local::Service>(&c, &opts).unwrap();
    let mut other = c.clone();
    other.window.hop = emg_daemon::config::Hop::Samples(20);
    other.voter.fifo = 7;
    let rep = replay::replay(&other, &rec).unwrap();
    assert_eq!(rep.first_mismatch, None, "{rep:?}");
    assert!(rep.settings_from_recording && rep.hop == 200, "{rep:?}");
    assert!(rep.predictions > 10 && rep.votes > 0, "{rep:?}");
    assert_eq!(rep.skipped_live, r.dropped_windows as usize, "only the windows live skipped: {rep:?}");
    let _ = std::fs::remove_file(&rec);
}

#[test]
fn the_default_hop_is_chosen_at_start_said_first_recorded_and_replayed_and_a_set_one_is_exact() {
    let _g = serial();
    let exe = env!("CARGO_BIN_EXE_daemon");
    let run = |inst: &str, extra: &[&str], out: &std::path::Path| {
        let mut args = vec!["--sim", "--quiet", "--duration", "4", "--threads", "1", "--overwrite", "--record", out.to_str().unwrap(), "--instance", inst];
        args.extend_from_slice(extra);
        let o = std::process::Command::new(exe).args(&args).stdout(std::process::Stdio::null()).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        assert!(o.status.success(), "{err}");
        // Before it any line is a refused real-time setting (SCHED_FIFO, pinning, mlockall).
        let first = err.lines().find(|l| !l.starts_with("real time:")).unwrap_or_default().to_string();
        (first, emg_io::mcap_io::read_session(out).unwrap())
    };
    let out = tmp("autohop.mcap");
    let (first, session) = run(&format!("autohop_{}", std::process::id()), &[], &out);
    assert!(first.starts_with("hop ") && first.contains("chosen at start (window.hop = \"auto\")") && first.contains("a window here"), "{first}");
    // The hop chosen is in the recording's configuration: a multiple of the 10 ms base hop.
    let meta = &session.metadata["session"];
    let recorded = Config::parse(&meta["config"], "recorded").unwrap().window.hop;
    let emg_daemon::config::Hop::Samples(n) = recorded else { panic!("the recording holds the hop chosen, not \"auto\": {recorded:?}") };
    assert!(n % 20 == 0 && first.contains(&format!("({n} samples)")), "{n} samples; {first}");
    assert_eq!(meta["hop_choice"], first);
    // The stages ran at it: every window classified ends on a multiple of it, and there are no
    // more of them than 4 s at that hop gives.
    let seqs: Vec<u64> = session.messages.iter().filter_map(|(_, m)| if let emg_io::mcap_io::SessionMessage::Prediction(p) = m { Some(p.window_seq) } else { None }).collect();
    assert!(seqs.iter().all(|s| (s + 1) % n as u64 == 0), "windows off the {n}-sample grid: {:?}", &seqs[..seqs.len().min(10)]);
    assert!(seqs.len() > 10 && seqs.len() as u64 <= 4 * 2000 / n as u64 + 2, "{} windows in 4 s at a hop of {n}", seqs.len());
    // Replayed at that hop, decision for decision, whatever hop the replaying configuration has.
    let mut other = Config::default();
    other.model.threads = 1.into();
    other.window.hop = emg_daemon::config::Hop::Samples(200);
    let rep = replay::replay(&other, &out).unwrap();
    assert_eq!(rep.first_mismatch, None, "{rep:?}");
    assert!(rep.hop == n && rep.predictions > 10, "{rep:?}");
    // A set hop is taken exactly, and the line says so.
    let (first, session) = run(&format!("sethop_{}", std::process::id()), &["--hop", "200"], &out);
    assert!(first.starts_with("hop 100.0 ms (200 samples), as set"), "{first}");
    assert_eq!(Config::parse(&session.metadata["session"]["config"], "recorded").unwrap().window.hop, emg_daemon::config::Hop::Samples(200));
    let _ = std::fs::remove_file(&out);
}

#[test]
fn the_automatic_hop_lengthens_when_the_engine_slows_the_recording_says_where_and_replay_follows() {
    // The engine gets 60 ms slower a window for 7 s, as on a host that other programs take
    // over: under "auto" the hop lengthens within a span (to 3 x the engine's time, within the
    // watchdog's bound), the recording holds the change, and replay makes it at the same sample.
    let _g = serial();
    let mut c = cfg("autohop");
    c.window.hop = emg_daemon::config::Hop::Auto;
    let rec = tmp("autohop.mcap");
    // The start-up timing is pinned (5 ms: a 20 ms hop): timed on a loaded host it could start
    // at the bound already, with no room to lengthen.
    let slow = emg_daemon::stage::SlowEngine { extra: Duration::from_millis(60), from_s: 1.0, to_s: 8.0, start_median: Some(Duration::from_millis(5)) };
    let opts = RunOptions { duration: Some(Duration::from_secs(12)), record: Some(rec.clone()), overwrite: true, view: View::Silent, fault: None, slow_engine: Some(slow) };
    let r = run_pipeline::<local::Service>(&c, &opts).unwrap();
    assert!(r.hop_changes >= 1 && r.hop_last.as_deref().is_some_and(|l| l.contains("lengthened")), "{:?} {:?}", r.hop_changes, r.hop_last);
    let session = emg_io::mcap_io::read_session(&rec).unwrap();
    let recorded = emg_daemon::config::Config::parse(&session.metadata["session"]["config"], "recorded").unwrap().window.hop;
    assert_eq!(recorded, emg_daemon::config::Hop::Samples(40), "the pinned start-up timing chose the start hop");
    let steps = replay::hop_steps(&session);
    assert_eq!(steps.len() as u64, r.hop_changes, "{steps:?}");
    let first = steps[0];
    // 3 x (60 ms + the engine) would be over 180 ms; the automatic watchdog's bound (250 ms:
    // two hops and 5 ms under it) stops it at 120 ms.
    assert_eq!(steps.iter().map(|s| s.samples).max(), Some(240), "{steps:?}");
    // The windows classified from the change on (to the next one) are on the new grid.
    let until = steps.get(1).map_or(u64::MAX, |s| s.from);
    let after: Vec<u64> =
        session.messages.iter().filter_map(|(_, m)| if let emg_io::mcap_io::SessionMessage::Prediction(p) = m { Some(p.window_seq) } else { None }).filter(|&w| w >= first.from && w < until).collect();
    assert!(!after.is_empty() && after.iter().all(|w| (w + 1) % first.samples as u64 == 0), "{first:?}: {after:?}");
    // The slowed windows slept: their time went off the engine's CPU, and the ledger says so
    // (the run and the recording's last minute), where a slow engine on its CPU would not count.
    let (slowest, w) = r.slowest_window;
    assert!(slowest >= 60_000_000 && w.off_ns >= 55_000_000, "slowest window {slowest} ns, {w:?}");
    // Asleep is not preempted: the ledger does not blame other threads for the engine's sleep
    // (the sum: the slowest window is the one most likely to have waited for its wake-up).
    assert!(r.totals.off_cpu.preempted_ns.is_none_or(|p| p < r.totals.off_cpu.ns / 2), "{:?}", r.totals.off_cpu);
    // Nor the engine's other threads (it has none here: one engine thread sleeps for nobody).
    assert!(r.totals.off_cpu.asleep_ns == 0 && w.asleep_ns == 0, "{:?}, slowest {w:?}", r.totals.off_cpu);
    // 7 s of 60 ms sleeps at hops of at most 120 ms: far more than 10 windows slept.
    let off = r.totals.off_cpu;
    assert!(off.windows >= 10 && off.ns >= 10 * 55_000_000, "{off:?}");
    let deadlines = events(&session, "deadlines");
    assert!(deadlines.len() == 1 && deadlines[0].contains("off its CPU while classifying") && deadlines[0].contains("window(s) 1 ms or more"), "{deadlines:?}");
    let rep = replay::replay(&c, &rec).unwrap();
    assert_eq!(rep.first_mismatch, None, "{rep:?}");
    assert_eq!(rep.hop_changes, steps.len(), "{rep:?}");
    assert_eq!(rep.skipped_live, r.dropped_windows as usize, "replay sees exactly the windows live skipped: {rep:?}");
    let _ = std::fs::remove_file(&rec);
}
