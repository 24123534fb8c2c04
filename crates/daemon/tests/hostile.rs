//! The daemon as a hostile neighbour would try it: other processes publishing into its
//! services, a second daemon on its instance, signals, a failing stage, other OS users at its
//! shared memory. Each test runs the real binary (or the real pipeline) and asserts what a
//! person wearing the hand relies on.

// A test fails by panicking: unwrap, expect and panic are its asserts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::Read;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use emg_daemon::config::Config;
use emg_daemon::ipc::{self, Open};
use emg_daemon::monitor::View;
use emg_daemon::payload::*;
use emg_daemon::stage::InjectedFault;
use emg_daemon::{run_pipeline, RunOptions};
use iceoryx2::prelude::*;

type Ipc = iceoryx2::prelude::ipc::Service;

/// The daemons of these tests share two cores: one at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn instance(name: &str) -> String {
    format!("{name}_{}", std::process::id())
}

fn daemon(inst: &str, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_daemon"))
        .args(["--sim", "--quiet", "--hop", "200", "--threads", "1", "--instance", inst])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the daemon binary starts")
}

/// Waits until the daemon runs: its services are claimed and raw EMG flows (the source stage,
/// the last to start, has its publisher), at most `limit`.
fn wait_until_up(inst: &str, limit: Duration) {
    let node = ipc::node::<Ipc>().unwrap();
    let t0 = Instant::now();
    let raw = loop {
        if let Ok(f) = ipc::open::<Ipc, RawFrames>(&node, inst, "raw", 64, Open::Existing) {
            break f;
        }
        assert!(t0.elapsed() < limit, "the daemon on {inst} did not come up within {limit:?}");
        std::thread::sleep(Duration::from_millis(50));
    };
    let sub = ipc::subscriber(&raw, 64).unwrap();
    while sub.receive().unwrap().is_none() {
        assert!(t0.elapsed() < limit, "no raw EMG from the daemon on {inst} within {limit:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn finish(mut d: Child) -> (std::process::ExitStatus, String, String) {
    let status = d.wait().unwrap();
    let (mut out, mut err) = (String::new(), String::new());
    d.stdout.take().unwrap().read_to_string(&mut out).unwrap();
    d.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    (status, out, err)
}

fn signal(d: &Child, sig: libc::c_int) {
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(d.id() as libc::pid_t, sig) }, 0);
}

#[test]
fn no_other_process_can_publish_into_the_pipeline_and_a_second_daemon_is_refused() {
    let _g = serial();
    let inst = instance("forge");
    let d = daemon(&inst, &["--duration", "8"]);
    wait_until_up(&inst, Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(500));
    let node = ipc::node::<Ipc>().unwrap();
    // Every service that feeds a stage, or that observers believe, has one publisher: the
    // daemon's own. A forger cannot get a port on any of them.
    fn forge<T: std::fmt::Debug + ZeroCopySend + 'static>(node: &Node<Ipc>, inst: &str, leaf: &str, buffer: usize) -> Result<(), String> {
        let f = ipc::open::<Ipc, T>(node, inst, leaf, buffer, Open::Existing).map_err(|e| e.to_string())?;
        match f.publisher_builder().create() {
            Ok(_) => Err(format!("a foreign publisher on {leaf} was created")),
            Err(e) => {
                assert!(format!("{e:?}").contains("ExceedsMaxSupportedPublishers"), "{leaf}: {e:?}");
                Ok(())
            }
        }
    }
    forge::<RawFrames>(&node, &inst, "raw", 64).unwrap();
    forge::<Prediction>(&node, &inst, "prediction", 16).unwrap();
    forge::<Vote>(&node, &inst, "vote", 16).unwrap();
    forge::<emg_daemon::payload::Command>(&node, &inst, "command", 16).unwrap();
    forge::<HandState>(&node, &inst, "hand", 16).unwrap();
    forge::<Health>(&node, &inst, "health", 16).unwrap();
    // Nor a notifier on the wake-up events: each has its one, the publishing stage's.
    for leaf in ["raw", "prediction", "command"] {
        let ev = ipc::open_event::<Ipc>(&node, &inst, leaf, Open::Existing).unwrap();
        match ev.notifier_builder().create() {
            Ok(_) => panic!("a foreign notifier on {leaf}_ready was created"),
            Err(e) => assert!(format!("{e:?}").contains("ExceedsMaxSupportedNotifiers"), "{leaf}_ready: {e:?}"),
        }
    }
    // A second daemon on the same instance is refused, saying why.
    let second = Command::new(env!("CARGO_BIN_EXE_daemon")).args(["--sim", "--quiet", "--hop", "200", "--threads", "1", "--duration", "2", "--instance", &inst]).output().unwrap();
    assert!(!second.status.success());
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(err.contains("another daemon holds instance"), "{err}");
    // The first one ran on undisturbed and stopped cleanly.
    let (status, out, err) = finish(d);
    assert!(status.success(), "{out}\n{err}");
    assert!(out.contains("0 rejected IPC messages"), "{out}");
}

#[test]
fn a_recorder_or_control_without_a_daemon_fails_naming_the_instance() {
    let inst = instance("nobody_home");
    let exe = env!("CARGO_BIN_EXE_daemon");
    let out = std::env::temp_dir().join(format!("emg-hostile-{}.mcap", std::process::id()));
    let r = Command::new(exe).args(["record", "--out", out.to_str().unwrap(), "--duration", "1", "--instance", &inst]).output().unwrap();
    assert!(!r.status.success(), "daemon record with no daemon must fail");
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains(&inst), "{err}");
    let c = Command::new(exe).args(["control", "reload", "--instance", &inst]).output().unwrap();
    assert!(!c.status.success());
    assert!(String::from_utf8_lossy(&c.stderr).contains(&inst));
}

fn field(out: &str, after: &str) -> u64 {
    out.split(after).nth(1).and_then(|t| t.split(|c: char| !c.is_ascii_digit()).next()).and_then(|n| n.parse().ok()).unwrap_or(u64::MAX)
}

#[test]
fn sighup_reloads_sigstop_sigcont_resumes_sigterm_stops_cleanly_with_the_hand_safe() {
    let _g = serial();
    let inst = instance("signals");
    let d = daemon(&inst, &[]);
    wait_until_up(&inst, Duration::from_secs(20));
    // Ten reloads, each seen done in the health service before the next is asked for (requests
    // that arrive while one is loading merge into one, so a busy machine would count fewer).
    let node = ipc::node::<Ipc>().unwrap();
    let health = ipc::subscriber(&ipc::open::<Ipc, Health>(&node, &inst, "health", 16, Open::Existing).unwrap(), 16).unwrap();
    let mut reloads = 0;
    for i in 0..10 {
        signal(&d, libc::SIGHUP);
        let t0 = Instant::now();
        while reloads < i + 1 {
            assert!(signal_alive(&d), "the daemon ended after SIGHUP number {}", i + 1);
            assert!(t0.elapsed() < Duration::from_secs(60), "reload {} not done within 60 s (health says {reloads})", i + 1);
            while let Some(h) = health.receive().unwrap() {
                if h.stage == Stage::Inference as u32 {
                    assert_eq!(h.reload_failures, 0, "a reload of the same file was refused");
                    reloads = reloads.max(h.reloads);
                }
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        assert_eq!(reloads, i + 1, "one SIGHUP, one reload");
    }
    signal(&d, libc::SIGSTOP);
    std::thread::sleep(Duration::from_secs(3));
    signal(&d, libc::SIGCONT);
    std::thread::sleep(Duration::from_secs(3));
    assert!(signal_alive(&d), "the daemon ended after SIGSTOP / SIGCONT");
    signal(&d, libc::SIGTERM);
    let (status, out, err) = finish(d);
    assert!(status.success(), "SIGTERM: rc {status:?}\n{out}\n{err}");
    assert!(out.contains("stopped: "), "the summary line is printed: {out}");
    assert_eq!(field(&out, "model reloads "), 10, "{out}");
    assert!(out.contains("hand left in its safe state (relax)"), "{out}");
    // After the stop and resume the hand was driven again: the watchdog tripped and control
    // returned with the next good windows.
    assert!(out.contains("source stall") || field(&out, "stopped: ") > 30, "{out}");
}

fn signal_alive(d: &Child) -> bool {
    let mut st = 0;
    // SAFETY: non-blocking waitpid on our own child: 0 while it runs (or is stopped).
    let r = unsafe { libc::waitpid(d.id() as libc::pid_t, &mut st, libc::WNOHANG) };
    r == 0
}

#[test]
fn a_stage_that_fails_stops_the_daemon_naming_it_with_the_hand_safe() {
    let _g = serial();
    let mut c = Config::default();
    c.window.hop = emg_daemon::config::Hop::Samples(200);
    c.model.threads = 1.into();
    c.ipc.instance = instance("stagefail");
    // A bus error injected into a source that has no bus makes the source stage fail 2 s in.
    let fault = InjectedFault { kind: FaultKind::SourceError, channel: 0, from_s: 2.0, to_s: 3.0 };
    let opts = RunOptions { duration: Some(Duration::from_secs(30)), record: None, overwrite: false, view: View::Silent, fault: Some(fault), slow_engine: None };
    let t0 = Instant::now();
    let e = run_pipeline::<local::Service>(&c, &opts).expect_err("a failed stage is a failed daemon");
    let msg = format!("{e:#}");
    assert!(msg.contains("source stage failed") && msg.contains("safe state"), "{msg}");
    assert!(t0.elapsed() < Duration::from_secs(20), "stopped long before --duration: {:?}", t0.elapsed());
}

#[test]
fn a_voter_fifo_that_would_overflow_is_refused_at_start_naming_the_field() {
    let e = Config::parse("[voter]\nfifo = 9223372036854775807\n", "huge.toml").unwrap_err();
    assert!(e.to_string().contains("voter.fifo"), "{e}");
    // Built in code rather than read from a file: refused by the pipeline before any thread runs.
    let mut c = Config::default();
    c.voter.fifo = 9_223_372_036_854_775_807;
    c.ipc.instance = instance("hugefifo");
    let e = run_pipeline::<local::Service>(&c, &RunOptions { duration: Some(Duration::from_secs(2)), record: None, overwrite: false, view: View::Silent, fault: None, slow_engine: None }).unwrap_err();
    assert!(format!("{e:#}").contains("voter.fifo"), "{e:#}");
}

/// Every shared-memory file and directory the daemon creates is this user's alone; when the
/// tests run as root, the `nobody` user is shown unable to read or write any of them.
#[test]
fn shared_memory_belongs_to_the_daemons_user_only() {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let _g = serial();
    let inst = instance("shm");
    let d = daemon(&inst, &["--duration", "5"]);
    wait_until_up(&inst, Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(500));
    let uid = unsafe { libc::getuid() };
    let prefix = format!("iox2_emg{uid}_");
    let shm: Vec<_> = std::fs::read_dir("/dev/shm").unwrap().flatten().filter(|e| e.file_name().to_string_lossy().starts_with(&prefix)).map(|e| e.path()).collect();
    assert!(!shm.is_empty(), "the daemon's shared memory carries the per-user prefix {prefix}");
    for p in &shm {
        let m = std::fs::metadata(p).unwrap();
        assert_eq!(m.uid(), uid, "{}", p.display());
        assert_eq!(m.permissions().mode() & 0o077, 0, "{} has mode {:o}", p.display(), m.permissions().mode() & 0o777);
    }
    let root = emg_daemon::os::private_runtime_dir().unwrap();
    assert_eq!(std::fs::metadata(&root).unwrap().permissions().mode() & 0o777, 0o700, "{}", root.display());
    if uid == 0 && Command::new("runuser").arg("--help").output().is_ok() {
        for p in &shm {
            let tries = format!("cat {0} > /dev/null || exit 1; printf 'xxxxxxxxxxxxxxxx' >> {0} && exit 2; exit 0", p.display());
            let r = Command::new("runuser").args(["-u", "nobody", "--", "sh", "-c", &tries]).output().unwrap();
            assert_eq!(r.status.code(), Some(1), "user nobody could read {}: {:?}", p.display(), r);
        }
        let r = Command::new("runuser").args(["-u", "nobody", "--", "ls", root.to_str().unwrap()]).output().unwrap();
        assert!(!r.status.success(), "user nobody could list {}", root.display());
    } else {
        eprintln!("not root (or no runuser): the other-user part of this test is skipped; modes were checked");
    }
    let (status, out, err) = finish(d);
    assert!(status.success(), "{out}\n{err}");
}

#[test]
fn daemon_replay_of_a_damaged_recording_fails_and_never_says_it_matches() {
    let _g = serial();
    let mut c = Config::default();
    c.window.hop = emg_daemon::config::Hop::Samples(200);
    c.model.threads = 1.into();
    c.ipc.instance = instance("damaged");
    let rec = std::env::temp_dir().join(format!("emg-hostile-damaged-{}.mcap", std::process::id()));
    run_pipeline::<local::Service>(&c, &RunOptions { duration: Some(Duration::from_secs(4)), record: Some(rec.clone()), overwrite: true, view: View::Silent, fault: None, slow_engine: None }).unwrap();
    let exe = env!("CARGO_BIN_EXE_daemon");
    let ok = Command::new(exe).args(["replay", rec.to_str().unwrap(), "--hop", "200"]).output().unwrap();
    let out = String::from_utf8_lossy(&ok.stdout);
    assert!(ok.status.success() && out.contains("every decision matches"), "the intact file replays: {out}{}", String::from_utf8_lossy(&ok.stderr));
    // One byte in the middle of the file (inside a compressed chunk) flipped.
    let mut bytes = std::fs::read(&rec).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    std::fs::write(&rec, &bytes).unwrap();
    let bad = Command::new(exe).args(["replay", rec.to_str().unwrap(), "--hop", "200"]).output().unwrap();
    let (out, err) = (String::from_utf8_lossy(&bad.stdout), String::from_utf8_lossy(&bad.stderr));
    assert!(!bad.status.success(), "a damaged file must fail: {out}{err}");
    assert!(!out.contains("matches"), "{out}");
    assert!(err.contains("damaged"), "{err}");
}

/// Ctrl-\ (SIGQUIT) in a terminal stops the daemon as Ctrl-C does: its default, a core dump,
/// ended the process with the hand where its last command left it.
#[test]
fn sigquit_stops_the_daemon_with_the_hand_in_its_safe_state() {
    let _g = serial();
    let inst = instance("quit");
    let d = daemon(&inst, &["--duration", "30"]);
    wait_until_up(&inst, Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(500));
    signal(&d, libc::SIGQUIT);
    let (status, out, err) = finish(d);
    assert!(status.success(), "SIGQUIT: {status:?}\n{out}\n{err}");
    assert!(out.contains("stopped: ") && out.contains("hand left in its safe state (relax)"), "{out}\n{err}");
}

/// Standard output closed under the running daemon (`daemon | head`, a terminal gone with its
/// ssh session): the log lines are lost, nothing else. The daemon runs its whole duration and the
/// hand ends in its safe state. Before, the first log line after the close panicked on the
/// observer's (main) thread and the process ended past the stages, the hand where it was.
#[test]
fn a_closed_standard_output_loses_log_lines_not_the_safe_state() {
    let _g = serial();
    let inst = instance("stdout_gone");
    let t0 = Instant::now();
    let mut d = daemon(&inst, &["--duration", "6"]);
    wait_until_up(&inst, Duration::from_secs(20));
    let node = ipc::node::<Ipc>().unwrap();
    let hand = ipc::subscriber(&ipc::open::<Ipc, HandState>(&node, &inst, "hand", 16, Open::Existing).unwrap(), 64).unwrap();
    drop(d.stdout.take()); // the reading end is gone: every later write fails with EPIPE
    let up = t0.elapsed();
    let (mut last, mut seen) = (None, 0u32);
    let status = loop {
        while let Ok(Some(s)) = hand.receive() {
            last = Some(s.safe);
            seen += 1;
        }
        if let Some(s) = d.try_wait().unwrap() {
            break s;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "the daemon did not stop");
        std::thread::sleep(Duration::from_millis(5));
    };
    while let Ok(Some(s)) = hand.receive() {
        last = Some(s.safe);
        seen += 1;
    }
    let mut err = String::new();
    d.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    assert!(status.success(), "{status:?}\n{err}");
    assert!(!err.contains("panicked"), "{err}");
    // It ran to its duration (6 s from its start; it was up after `up`), not one log line past the close.
    assert!(t0.elapsed() >= Duration::from_secs(6) && t0.elapsed() > up + Duration::from_secs(2), "stopped after {:?} (up after {up:?})\n{err}", t0.elapsed());
    assert!(seen > 100, "{seen} hand states received");
    assert_eq!(last, Some(4), "the last hand state says stopped in the safe state");
}

/// After a death the daemon cannot answer (SIGKILL, an abort, the OOM killer) an LTC2605 keeps
/// its last output: `daemon safe-state`, the unit's ExecStopPost, relaxes the configured hand
/// from outside and says so, reading only `[hal]`, the safe state and the instance (a field the
/// rest of the file gets wrong does not stop it); it fails naming the bus where it cannot reach
/// it, touches nothing for `hold`, and refuses while a live daemon drives the hand, not once
/// that daemon was killed. (Which actuators get the 0 when a chip does not answer: hal.rs.)
#[test]
fn safe_state_relaxes_the_hand_a_dead_daemon_left_and_names_a_bus_it_cannot_reach() {
    let _g = serial();
    let dir = std::env::temp_dir().join(format!("emg-safe-state-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let run = |name: &str, toml: &str, extra: &[&str]| {
        let path = dir.join(name);
        std::fs::write(&path, toml).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_daemon")).arg("--config").arg(&path).args(extra).arg("safe-state").output().unwrap();
        (out.status.success(), String::from_utf8_lossy(&out.stdout).into_owned(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let (ok, out, err) = run("sim-bus.toml", "[hal]\nkind = \"i2c\"\nbus = \"sim\"\n[limiter]\nmax_rate = 1e9\n", &[]);
    assert!(ok && out.starts_with("hand relaxed: 0 written to every actuator; the flex sensors now read [0.00, 0.00, 0.00, 0.00, 0.00]"), "{out}{err}");
    let (ok, out, err) = run("no-bus.toml", "[hal]\nkind = \"i2c\"\nbus = \"/dev/i2c-emg-none\"\n", &[]);
    assert!(!ok && err.contains("safe-state") && err.contains("/dev/i2c-emg-none"), "{out}{err}");
    let (ok, out, err) = run("hold.toml", "[hal]\nkind = \"i2c\"\nbus = \"/dev/i2c-emg-none\"\n[safety]\nsafe_state = \"hold\"\n", &[]);
    assert!(ok && out.contains("nothing written"), "{out}{err}");
    let (ok, out, err) = run("bad-hal.toml", "[hal]\nkind = \"i2c\"\nperiod = 5\n", &[]);
    assert!(!ok && err.contains("bad-hal.toml: field `hal`") && err.contains("period"), "{out}{err}");
    // A live daemon on the instance: refused; the same daemon SIGKILLed: its services do not count.
    let inst = instance("safestate");
    let mut d = daemon(&inst, &[]);
    wait_until_up(&inst, Duration::from_secs(60));
    let (ok, out, err) = run("sim.toml", "", &["--instance", &inst]);
    assert!(!ok && err.contains(&format!("a daemon runs on instance {inst:?}")), "{out}{err}");
    d.kill().unwrap();
    d.wait().unwrap();
    let (ok, out, err) = run("sim.toml", "", &["--instance", &inst]);
    assert!(ok && out.contains("nothing to drive"), "{out}{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The daemon with a model file it can damage, its standard streams as given.
fn daemon_with(inst: &str, model: &std::path::Path, stdout: Stdio, stderr: Stdio, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_daemon"))
        .args(["--sim", "--quiet", "--hop", "200", "--threads", "1", "--instance", inst, "--model"])
        .arg(model)
        .args(extra)
        .stdout(stdout)
        .stderr(stderr)
        .spawn()
        .expect("the daemon binary starts")
}

fn model_copy(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("emg-hostile-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::copy(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/table1-sim.safetensors"), &p).unwrap();
    p
}

fn dev_full() -> Stdio {
    Stdio::from(std::fs::OpenOptions::new().write(true).open("/dev/full").expect("/dev/full"))
}

/// Waits for the inference stage to report one refused reload, the daemon alive throughout.
fn wait_refused_reload(d: &mut Child, inst: &str) {
    let node = ipc::node::<Ipc>().unwrap();
    let health = ipc::subscriber(&ipc::open::<Ipc, Health>(&node, inst, "health", 16, Open::Existing).unwrap(), 16).unwrap();
    signal(d, libc::SIGHUP);
    let t0 = Instant::now();
    loop {
        assert!(d.try_wait().unwrap().is_none(), "the daemon ended after a refused reload");
        assert!(t0.elapsed() < Duration::from_secs(60), "no refused reload reported within 60 s");
        if std::iter::from_fn(|| health.receive().unwrap()).any(|h| h.stage == Stage::Inference as u32 && h.reload_failures == 1) {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Standard error unwritable (/dev/full; a pipe whose reader left; both streams gone): a reload
/// of a damaged file is refused and survived, the run goes to its end with the hand safe, and
/// the closing summary reaches whichever stream still works. Before, the refusal's `eprintln!`
/// panicked and the daemon ended with rc 101 and no closing line.
#[test]
fn an_unwritable_stderr_or_stdout_loses_lines_never_the_run_or_the_safe_state() {
    let _g = serial();
    // stderr on /dev/full: the summary on stdout says the reload was refused.
    let inst = instance("stderr_full");
    let model = model_copy("stderr-full.safetensors");
    let mut d = daemon_with(&inst, &model, Stdio::piped(), dev_full(), &["--duration", "8"]);
    wait_until_up(&inst, Duration::from_secs(20));
    std::fs::OpenOptions::new().write(true).open(&model).unwrap().set_len(1000).unwrap();
    wait_refused_reload(&mut d, &inst);
    let status = d.wait().unwrap();
    let mut out = String::new();
    d.stdout.take().unwrap().read_to_string(&mut out).unwrap();
    assert!(status.success(), "stderr on /dev/full: {status:?}\n{out}");
    assert!(out.contains("model reloads 0 (refused 1)"), "{out}");
    assert!(out.contains("hand left in its safe state (relax)"), "{out}");

    // stdout on /dev/full: the refusal and the closing summary both reach stderr.
    let inst = instance("stdout_full");
    let model = model_copy("stdout-full.safetensors");
    let mut d = daemon_with(&inst, &model, dev_full(), Stdio::piped(), &["--duration", "8"]);
    wait_until_up(&inst, Duration::from_secs(20));
    std::fs::OpenOptions::new().write(true).open(&model).unwrap().set_len(1000).unwrap();
    wait_refused_reload(&mut d, &inst);
    let status = d.wait().unwrap();
    let mut err = String::new();
    d.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    assert!(status.success(), "stdout on /dev/full: {status:?}\n{err}");
    assert!(err.contains("model reload refused, the running model stays"), "{err}");
    assert!(err.contains("stopped: ") && err.contains("hand left in its safe state (relax)"), "{err}");

    // Both streams pipes whose readers left: the run still ends on its own, rc 0, hand safe.
    let inst = instance("stdio_gone");
    let model = model_copy("stdio-gone.safetensors");
    let mut d = daemon_with(&inst, &model, Stdio::piped(), Stdio::piped(), &["--duration", "8"]);
    wait_until_up(&inst, Duration::from_secs(20));
    let node = ipc::node::<Ipc>().unwrap();
    let hand = ipc::subscriber(&ipc::open::<Ipc, HandState>(&node, &inst, "hand", 16, Open::Existing).unwrap(), 64).unwrap();
    drop(d.stdout.take());
    drop(d.stderr.take());
    std::fs::OpenOptions::new().write(true).open(&model).unwrap().set_len(1000).unwrap();
    wait_refused_reload(&mut d, &inst);
    let mut last = None;
    let status = loop {
        while let Ok(Some(s)) = hand.receive() {
            last = Some(s.safe);
        }
        if let Some(s) = d.try_wait().unwrap() {
            break s;
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    while let Ok(Some(s)) = hand.receive() {
        last = Some(s.safe);
    }
    assert!(status.success(), "both streams gone: {status:?}");
    assert_eq!(last, Some(4), "the last hand state says stopped in the safe state");

    // Both streams closed outright (`>&- 2>&-`): descriptors 1 and 2 would go to the next files
    // opened (the recording); they are /dev/null instead, and the recording reads intact.
    let inst = instance("stdio_closed");
    let model = model_copy("stdio-closed.safetensors");
    let rec = std::env::temp_dir().join(format!("emg-hostile-closed-{}.mcap", std::process::id()));
    let _ = std::fs::remove_file(&rec);
    let status = Command::new("sh")
        .args(["-c", r#"exec "$0" --sim --quiet --hop 200 --threads 1 --duration 4 --instance "$1" --model "$2" --record "$3" >&- 2>&-"#, env!("CARGO_BIN_EXE_daemon"), &inst])
        .arg(&model)
        .arg(&rec)
        .status()
        .unwrap();
    assert!(status.success(), "both streams closed: {status:?}");
    let s = emg_io::mcap_io::read_session(&rec).unwrap();
    assert!(s.recovery.complete && s.raw().count() > 0, "{:?}", s.recovery);
    let _ = std::fs::remove_file(&rec);
}

/// `--record` paths are checked before the hand is opened: an existing file is refused unless
/// `--overwrite`, the model in use always, a directory, a device and a missing folder are named;
/// and a disk that fills during the run stops the recording, never the run (a 300 KiB tmpfs
/// in a private mount namespace). Before, the recording silently overwrote any file, the model
/// included, bad paths were found after the hand was opened, and a full disk ended the run
/// after ~3 s with rc 1.
#[test]
fn record_paths_are_refused_before_the_hand_and_a_full_disk_stops_only_the_recording() {
    let _g = serial();
    let exe = env!("CARGO_BIN_EXE_daemon");
    let dir = std::env::temp_dir().join(format!("emg-hostile-record-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let model = model_copy("record-model.safetensors");
    let model_bytes = std::fs::read(&model).unwrap();
    let existing = dir.join("existing.mcap");
    std::fs::write(&existing, b"keep me").unwrap();
    let run = |record: &std::path::Path, extra: &[&str]| {
        let inst = instance("record_paths");
        let out = Command::new(exe)
            .args(["--sim", "--quiet", "--hop", "200", "--threads", "1", "--duration", "2", "--instance", &inst, "--model"])
            .arg(&model)
            .arg("--record")
            .arg(record)
            .args(extra)
            .output()
            .unwrap();
        (out.status, String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let (st, err) = run(&existing, &[]);
    assert!(!st.success() && err.contains("the file exists; pass --overwrite"), "{err}");
    assert_eq!(std::fs::read(&existing).unwrap(), b"keep me");
    let (st, err) = run(&model, &["--overwrite"]);
    assert!(!st.success() && err.contains("which this run reads"), "{err}");
    assert_eq!(std::fs::read(&model).unwrap(), model_bytes, "the model file was touched");
    let (st, err) = run(&dir, &[]);
    assert!(!st.success() && err.contains("it is a directory"), "{err}");
    let (st, err) = run(std::path::Path::new("/dev/full"), &["--overwrite"]);
    assert!(!st.success() && err.contains("/dev/full") && err.contains("not a regular file"), "{err}");
    let missing = dir.join("no-such-folder/r.mcap");
    let (st, err) = run(&missing, &[]);
    assert!(!st.success() && err.contains(missing.to_str().unwrap()), "{err}");
    // None of these reached the hand: each stopped before the line that opens it.
    let (st, err) = run(&existing, &["--overwrite"]);
    assert!(st.success(), "--overwrite replaces the file: {err}");
    assert!(emg_io::mcap_io::read_session(&existing).unwrap().raw().count() > 0);

    // A disk that fills: a private tmpfs of 300 KiB holds about 3 s of the recording.
    let small = dir.join("small");
    std::fs::create_dir_all(&small).unwrap();
    let copy = dir.join("filled.mcap");
    let inst = instance("record_full");
    let script = r#"mount -t tmpfs -o size=300k tmpfs "$0" || exit 77; "$@"; rc=$?; cp "$0/r.mcap" "$COPY"; exit $rc"#;
    let out = Command::new("unshare")
        .args(["-m", "sh", "-c", script])
        .arg(&small)
        .arg(exe)
        .args(["--sim", "--quiet", "--hop", "200", "--threads", "1", "--duration", "10", "--instance", &inst, "--model"])
        .arg(&model)
        .arg("--record")
        .arg(small.join("r.mcap"))
        .env("COPY", &copy)
        .output()
        .unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    if out.status.code() == Some(77) || stderr.contains("unshare failed") || stderr.contains("Operation not permitted") {
        println!("skipped the full-disk half: no private mount namespace here ({stderr})");
        return;
    }
    assert!(out.status.success(), "a full disk ended the run: {:?}\n{stdout}\n{stderr}", out.status);
    assert!(stderr.contains("r.mcap stopped: ") && stderr.contains("the hand stays under control"), "{stderr}");
    assert!(stdout.contains("stopped early") && stdout.contains("hand left in its safe state (relax)"), "{stdout}");
    // It ran its whole duration, not to the full disk: 10 s at a 100 ms hop is ~100 windows.
    assert!(field(&stdout, "stopped: ") > 60, "{stdout}");
    let s = emg_io::mcap_io::read_session(&copy).unwrap();
    assert!(s.recovery.damaged.is_empty() && s.raw().count() > 0, "{:?}", s.recovery);
}

/// Runs `script` with `sh` in a private mount namespace (so that it may mount its own
/// /dev/shm), `$DAEMON` naming the binary; `None` where this machine gives no such namespace.
fn in_private_mounts(script: &str) -> Option<std::process::Output> {
    let out = Command::new("unshare").args(["-m", "sh", "-c", script]).env("DAEMON", env!("CARGO_BIN_EXE_daemon")).output().ok()?;
    if out.status.code() == Some(77) {
        println!("skipped: no private mount namespace here ({})", String::from_utf8_lossy(&out.stderr));
        return None;
    }
    Some(out)
}

/// A full /dev/shm (any local user can fill it: mode 1777) refuses the start naming /dev/shm
/// and the figures, and one that fills while the daemon starts ends it with a line that says
/// so and rc 1, never a silent SIGBUS (rc 135, 7 of 7 before). A daemon that got its ports
/// runs on.
#[test]
fn a_full_dev_shm_refuses_the_start_naming_it_never_a_silent_sigbus() {
    let _g = serial();
    let run = r#"mount -t tmpfs -o size=1m tmpfs /dev/shm || exit 77
"$DAEMON" --sim --quiet --hop 200 --threads 1 --duration 2 --instance full_shm; echo "rc=$?""#;
    let Some(out) = in_private_mounts(run) else { return };
    let (so, se) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(so.contains("rc=1"), "{so}\n{se}");
    assert!(se.contains("/dev/shm has ") && se.contains("MB free of 1.0 MB") && se.contains("needs about 8.4 MB"), "{se}");
    // Filled while it starts, at seven moments: a start that is refused says why (rc 1), before
    // the hand is opened (every port is made first); one that got its ports runs to its end
    // (rc 0). Never a signal, never a SIGBUS with the hand open (fills at 300-700 ms did that
    // while stages made their ports after the hand was opened).
    for delay_ms in [0, 150, 300, 400, 500, 700, 1500] {
        let fill = format!(
            r#"mount -t tmpfs -o size=12m tmpfs /dev/shm || exit 77
"$DAEMON" --sim --quiet --hop 200 --threads 1 --duration 3 --instance filling & d=$!
sleep {}; dd if=/dev/zero of=/dev/shm/fill bs=64k 2>/dev/null
wait $d; echo "rc=$?""#,
            delay_ms as f64 / 1000.0
        );
        let Some(out) = in_private_mounts(&fill) else { return };
        let (so, se) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        let said = se.contains("/dev/shm") && (se.contains("SIGBUS: /dev/shm filled up") || se.contains("MB free of"));
        assert!(so.contains("rc=0") || (so.contains("rc=1") && said), "filled after {delay_ms} ms: {so}\n{se}");
        assert!(!se.contains("after the hand was opened"), "filled after {delay_ms} ms: {se}");
    }
}

/// iceoryx2's node-id segment has the same name for every user and boot: one created first by
/// another user (here uid 65534, mode 666, garbage inside) is named with its owner, not left
/// to fail as `UnableToGenerateUniqueNodeId` (which named neither).
#[test]
fn a_node_id_segment_another_user_made_is_named_with_its_owner() {
    let _g = serial();
    let script = r#"mount -t tmpfs -o size=64m tmpfs /dev/shm || exit 77
"$DAEMON" --sim --quiet --hop 200 --threads 1 --duration 4 --instance mgmt >/dev/null 2>&1 & d=$!
n=""; i=0
while [ -z "$n" ] && [ $i -lt 400 ]; do n=$(ls /dev/shm | grep 'global_mgmt$' | head -1); i=$((i+1)); sleep 0.05; done
wait $d
[ -n "$n" ] || { echo "no global_mgmt segment seen"; exit 1; }
rm -f "/dev/shm/$n"; head -c 4096 /dev/urandom > "/dev/shm/$n"; chown 65534 "/dev/shm/$n"; chmod 666 "/dev/shm/$n"
"$DAEMON" --sim --quiet --hop 200 --threads 1 --duration 2 --instance mgmt; echo "rc=$?"; echo "name=$n""#;
    let Some(out) = in_private_mounts(script) else { return };
    let (so, se) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(so.contains("rc=1"), "{so}\n{se}");
    let name = so.split("name=").nth(1).unwrap_or("").trim();
    assert!(!name.is_empty() && se.contains(name) && se.contains("belongs to uid 65534 (mode 666)"), "{so}\n{se}");
}
