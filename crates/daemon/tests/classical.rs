//! A person's own classical model, end to end with the real binary: a prompted minute of a
//! simulated held-out person (`daemon collect`) -> `daemon fit` -> the person's next session
//! scored -> the live pipeline on it -> `daemon replay` bit for bit; and the reload that
//! switches a running daemon from the network to the classical model (same classes) and
//! refuses one whose classes differ, naming the first.

// A test fails by panicking: unwrap, expect and panic are its asserts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use emg_daemon::ipc::{self, Open};
use emg_daemon::payload::{Health, Stage};

type Ipc = iceoryx2::prelude::ipc::Service;

/// The daemons of these tests share two cores: one at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Share of the later session's windows the fitted LDA must classify right: measured 0.972
/// for person 101 (release and debug builds on the session's AMD EPYC); the target
/// is 0.97, kept a point below for other CPUs' rounding in the fit.
const LATER_SESSION_FLOOR: f64 = 0.96;

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("emg-daemon-classical-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn daemon(args: &[&str]) -> Output {
    let out = Command::new(env!("CARGO_BIN_EXE_daemon")).args(args).output().expect("the daemon binary runs");
    assert!(out.status.success(), "daemon {}: {:?}\n{}\n{}", args.join(" "), out.status, String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    out
}

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// A prompted recording of simulated person `person` in sitting `sitting`.
fn collect(d: &Path, person: u32, sitting: u32, reps: u32, hold: f64) -> PathBuf {
    let cfg = d.join(format!("c{person}-{sitting}.toml"));
    std::fs::write(&cfg, format!("[source]\nsubject_seed = {person}\nsession_seed = {sitting}\nrealtime = false\n")).unwrap();
    let out = d.join(format!("p{person}-{sitting}.mcap"));
    let (reps, hold) = (reps.to_string(), hold.to_string());
    daemon(&["collect", "--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "--reps", &reps, "--hold", &hold, "--rest", "0.5", "--ready", "0.5", "--quiet"]);
    out
}

/// The share in "PATH: 97.2 % of 7230 windows".
fn share(out: &str, path: &Path) -> f64 {
    let line = out.lines().find(|l| l.starts_with(&format!("{}: ", path.display()))).unwrap_or_else(|| panic!("no line for {}:\n{out}", path.display()));
    line.split(": ").nth(1).and_then(|t| t.split(' ').next()).and_then(|v| v.parse::<f64>().ok()).unwrap_or_else(|| panic!("{line}")) / 100.0
}

#[test]
fn a_person_s_minute_fits_in_seconds_drives_the_pipeline_and_replays_bit_for_bit() {
    let _g = serial();
    let d = dir();
    // The recording: 15 gestures x 2 holds of 2 s; the next sitting 2 x 3 s.
    let me = collect(&d, 101, 5, 2, 2.0);
    let later = collect(&d, 101, 9, 2, 3.0);
    let model = d.join("me.safetensors");
    let fit = text(&daemon(&["fit", me.to_str().unwrap(), "--out", model.to_str().unwrap(), "--eval-session", later.to_str().unwrap()]));
    assert!(fit.contains("fitted lda on log_td_cov (68 features) to 4230 windows of 15 classes"), "{fit}");
    assert!(fit.contains("held-out hold tails"), "{fit}");
    let acc = share(&fit, &later);
    assert!(acc >= LATER_SESSION_FLOOR, "the person's next session: {acc}\n{fit}");
    // Fitting again onto an existing file needs --overwrite; a session is never the output.
    let again = Command::new(env!("CARGO_BIN_EXE_daemon")).args(["fit", me.to_str().unwrap(), "--out", model.to_str().unwrap()]).output().unwrap();
    assert!(!again.status.success() && text(&again).contains("the file exists (give --overwrite"), "{}", text(&again));
    let onto = Command::new(env!("CARGO_BIN_EXE_daemon")).args(["fit", me.to_str().unwrap(), "--out", me.to_str().unwrap(), "--overwrite"]).output().unwrap();
    assert!(!onto.status.success() && text(&onto).contains("it would be overwritten"), "{}", text(&onto));
    // A later sitting that is the training session would score the training windows.
    let same =
        Command::new(env!("CARGO_BIN_EXE_daemon")).args(["fit", me.to_str().unwrap(), "--out", d.join("same.safetensors").to_str().unwrap(), "--eval-session", me.to_str().unwrap()]).output().unwrap();
    assert!(!same.status.success() && text(&same).contains("is also a training session"), "{}", text(&same));

    // Both families on the later sitting, one table (at the paper's 100 ms hop, to keep the
    // network's debug-build run short).
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/table1-sim.safetensors");
    let cmp = text(&daemon(&["compare", later.to_str().unwrap(), model.to_str().unwrap(), shipped.to_str().unwrap(), "--hop", "200", "--max-n", "5"]));
    let row = |what: &str| cmp.lines().find(|l| l.contains(what)).unwrap_or_else(|| panic!("no row for {what}:\n{cmp}")).to_string();
    let classical_row = row("(classical lda on log_td_cov");
    assert!(row("(network: ").contains("table1-sim.safetensors"), "{cmp}");
    let window_pct: f64 = classical_row.split_whitespace().next().unwrap().parse().unwrap();
    assert!(window_pct >= 100.0 * LATER_SESSION_FLOOR, "{cmp}");

    // Live, on the same person's next sitting, then replayed.
    let run_cfg = d.join("run.toml");
    std::fs::write(&run_cfg, "[source]\nsubject_seed = 101\nsession_seed = 9\n").unwrap();
    let rec = d.join("run.mcap");
    let inst = format!("classical_{}", std::process::id());
    let live =
        text(&daemon(&["--config", run_cfg.to_str().unwrap(), "--sim", "--quiet", "--model", model.to_str().unwrap(), "--duration", "4", "--instance", &inst, "--record", rec.to_str().unwrap()]));
    assert!(live.contains("engine: classical lda on log_td_cov (68 features), 1 thread"), "{live}");
    assert!(live.contains("hand left in its safe state"), "{live}");
    let replay = text(&daemon(&["--model", model.to_str().unwrap(), "replay", rec.to_str().unwrap()]));
    assert!(replay.contains("every decision matches the recording bit for bit"), "{replay}");
    let _ = std::fs::remove_dir_all(&d);
}

/// Waits until the daemon's inference stage reports `reloads` swapped in and `refused`
/// refused (on its health service), at most 60 s.
fn wait_reloads(inst: &str, d: &mut Child, reloads: u64, refused: u64) {
    let node = ipc::node::<Ipc>().unwrap();
    let t0 = Instant::now();
    let health = loop {
        if let Ok(f) = ipc::open::<Ipc, Health>(&node, inst, "health", 16, Open::Existing) {
            break ipc::subscriber(&f, 16).unwrap();
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "no daemon on {inst}");
        std::thread::sleep(Duration::from_millis(50));
    };
    loop {
        assert!(d.try_wait().unwrap().is_none(), "the daemon ended while reloading");
        while let Some(h) = health.receive().unwrap() {
            if h.stage == Stage::Inference as u32 && h.reloads >= reloads && h.reload_failures >= refused {
                return;
            }
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "reloads {reloads} / refused {refused} not seen within 60 s");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn sighup(d: &Child) {
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(d.id() as libc::pid_t, libc::SIGHUP) }, 0);
}

#[test]
fn a_reload_switches_families_when_the_classes_agree_and_names_the_first_that_differs() {
    let _g = serial();
    let d = dir();
    let me = collect(&d, 102, 5, 1, 1.0);
    let classical = d.join("classical.safetensors");
    daemon(&["fit", me.to_str().unwrap(), "--out", classical.to_str().unwrap()]);
    // The running file starts as the shipped network (same 15 classes, 2 kHz, 200 x 8).
    let live = d.join("live.safetensors");
    std::fs::copy(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/table1-sim.safetensors"), &live).unwrap();
    let inst = format!("switch_{}", std::process::id());
    let mut run = Command::new(env!("CARGO_BIN_EXE_daemon"))
        .args(["--sim", "--quiet", "--hop", "200", "--threads", "1", "--instance", &inst, "--duration", "60", "--model", live.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_reloads(&inst, &mut run, 0, 0);
    let replace = |from: &Path| {
        let tmp = d.join("next.safetensors");
        std::fs::copy(from, &tmp).unwrap();
        std::fs::rename(&tmp, &live).unwrap();
        std::thread::sleep(Duration::from_millis(400)); // past the reload's quiet time
    };
    replace(&classical);
    sighup(&run);
    wait_reloads(&inst, &mut run, 1, 0);
    // The same model with two classes swapped: the table would drive the other fingers.
    let mut m = emg_classical::ClassicalModel::load(&classical).unwrap();
    m.info.class_names.swap(0, 1);
    let swapped = d.join("swapped.safetensors");
    m.save(&swapped).unwrap();
    replace(&swapped);
    sighup(&run);
    wait_reloads(&inst, &mut run, 1, 1);
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(run.id() as libc::pid_t, libc::SIGTERM) }, 0);
    let out = run.wait_with_output().unwrap();
    let all = text(&out);
    assert!(out.status.success(), "{all}");
    assert!(all.contains("model reloads 1 (refused 1)"), "{all}");
    assert!(all.contains("class 0 is \"Index\" where the running model's is \"Thumb\""), "{all}");
    let _ = std::fs::remove_dir_all(&d);
}
