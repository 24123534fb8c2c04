//! # emg_daemon
//!
//! The real-time pipeline of emg-hand: source -> windowing -> CNN -> voter -> look-up table ->
//! limiter -> hand. Each stage runs in its own thread and publishes its output on an iceoryx2
//! publish-subscribe service ([`payload`] lists them), so any other process (a recorder, a
//! monitor, Python) can subscribe without the daemon changing. Stages are generic over the
//! iceoryx2 service type: `local::Service` in one-process tests, `ipc::Service` in the binary.
//!
//! Nothing received over IPC commands the hand: the hand stage listens only to the decision
//! stage's command service of its own instance, and external commands are not supported.
//!
//! The source is the simulated subject or the paper's EMG board over I2C ([`emg_source`]); the
//! hand is the simulated hand or the paper's boards over I2C ([`hal`]); both I2C paths also run
//! on register models of the chips (`bus = "sim"`), with the real drivers.
//!
//! ```
//! use emg_daemon::config::Config;
//!
//! // The I2C hand on a rewired DAC, from a TOML file's text; bad values are named.
//! let cfg = Config::parse(
//!     "[hal]\nkind = \"i2c\"\nbus = \"/dev/i2c-1\"\n[hal.dac]\nchannels = [\"E\", \"D\", \"C\", \"B\", \"A\"]\n",
//!     "hand.toml",
//! )?;
//! assert_eq!(cfg.hal.dac.channels[0], "E");
//! let err = Config::parse("[voter]\nfifo = 4\n", "hand.toml").unwrap_err();
//! assert_eq!(err.to_string(), "hand.toml: field `voter.fifo`: must be an odd number >= 1, found 4");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! [`run_pipeline`] runs the whole pipeline with such a configuration (`tests/pipeline.rs` runs
//! it in one process over `local` services and across processes over `ipc` ones).

#![warn(missing_docs)]

pub mod config;
pub mod decide;
pub mod emg_source;
pub mod hal;
pub mod monitor;
pub mod payload;
pub mod stages;

static RELOAD: AtomicBool = AtomicBool::new(false);

thread_local! {
    static STAGE_THREAD: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Whether the calling thread is a pipeline stage past its start-up (ports created, buffers
/// allocated). Reading it never allocates, so a counting allocator can use it to prove that the
/// steady state allocates nothing (`tests/steady_state_alloc.rs`).
pub fn on_stage_thread() -> bool {
    STAGE_THREAD.with(|s| s.get())
}

pub(crate) fn mark_stage_thread() {
    STAGE_THREAD.with(|s| s.set(true));
}

extern "C" fn on_sighup(_: libc::c_int) {
    RELOAD.store(true, Ordering::SeqCst); // async-signal-safe: one atomic store
}

/// Makes SIGHUP request a model reload (instead of ending the process).
pub fn install_sighup() {
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGHUP, on_sighup as *const () as libc::sighandler_t);
    }
}

/// Asks the running pipeline to reload its model file (what SIGHUP does).
pub fn request_reload() {
    RELOAD.store(true, Ordering::SeqCst);
}

/// Applies the real-time options to the calling thread; returns one warning per option the
/// system refused.
pub fn apply_realtime(rt: &config::RealtimeConfig, pin: bool) -> Vec<String> {
    let mut warnings = Vec::new();
    if rt.sched_fifo {
        let param = libc::sched_param { sched_priority: rt.priority };
        // SAFETY: plain syscall on the calling thread (pid 0) with a valid parameter struct.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
            warnings.push(format!("SCHED_FIFO priority {} not permitted ({}); running with normal scheduling (needs root or CAP_SYS_NICE)", rt.priority, std::io::Error::last_os_error()));
        }
    }
    if pin && !rt.cpus.is_empty() {
        // SAFETY: cpu_set_t is plain data; CPU_SET indexes within it (cpus < 1024 is validated).
        let rc = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            for &c in &rt.cpus {
                libc::CPU_SET(c, &mut set);
            }
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if rc != 0 {
            warnings.push(format!("pinning to CPUs {:?} refused ({})", rt.cpus, std::io::Error::last_os_error()));
        }
    }
    warnings
}

/// Tells systemd (if it started us with `Type=notify`) something: `READY=1`, `WATCHDOG=1`.
pub fn sd_notify(state: &str) {
    let Some(path) = std::env::var_os("NOTIFY_SOCKET") else { return };
    let Ok(sock) = std::os::unix::net::UnixDatagram::unbound() else { return };
    let _ = sock.send_to(state.as_bytes(), path);
}

/// `CLOCK_MONOTONIC` in nanoseconds.
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes the struct we pass; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

pub mod replay;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use iceoryx2::prelude::*;

/// How to run the pipeline.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Stop after this long (None: until Ctrl-C).
    pub duration: Option<Duration>,
    /// Record the session here.
    pub record: Option<PathBuf>,
    /// Terminal view.
    pub view: monitor::View,
    /// Inject a source fault.
    pub fault: Option<stages::InjectedFault>,
}

/// A short, stable fingerprint of a file (FNV-1a, 64 bit), for session metadata.
pub fn file_fingerprint(path: &std::path::Path) -> String {
    match std::fs::read(path) {
        Ok(bytes) => {
            let mut h: u64 = 0xcbf2_9ce4_8422_2325;
            for b in bytes {
                h ^= u64::from(b);
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
            format!("fnv1a64:{h:016x}")
        }
        Err(e) => format!("unreadable: {e}"),
    }
}

/// Runs source, inference, decision and hand stages in their own threads, connected by `S`
/// services, and observes them from the calling thread.
pub fn run_pipeline<S: Service>(cfg: &config::Config, opts: &RunOptions) -> anyhow::Result<monitor::Report> {
    let model = Arc::new(emg_cnn::Model::load(&cfg.model.path).context("loading the model (set model.path or --model)")?);
    if model.spec().input.channels > payload::MAX_CHANNELS || model.num_classes() > payload::MAX_CLASSES {
        anyhow::bail!("the model's {} channels / {} classes exceed the payload limits", model.spec().input.channels, model.num_classes());
    }
    let node = NodeBuilder::new().create::<S>().map_err(|e| anyhow::anyhow!("iceoryx2 node: {e:?}"))?;
    // Resources left by a killed daemon are reclaimed here.
    let _ = node.try_cleanup_dead_nodes();
    let stop = Arc::new(AtomicBool::new(false));
    let counters = Arc::new(stages::Counters::default());
    install_sighup();
    RELOAD.store(false, Ordering::SeqCst);
    if cfg.realtime.mlockall {
        // SAFETY: plain syscall.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
            eprintln!("warning: mlockall not permitted ({}); memory is not locked", std::io::Error::last_os_error());
        }
    }
    // Model reload: validated and turned into a session here, off the hot path; the inference
    // stage only swaps it in between two windows. A bad file is refused and the old model runs on.
    let (reload_tx, reload_rx) = std::sync::mpsc::channel::<emg_cnn::Session>();
    let classes = model.num_classes();
    // The hand is opened (bus, chips, relaxed fingers) before anything runs: a missing bus or a
    // chip that does not answer stops the start with its name.
    let hand = hal::DaemonHand::open(&cfg.hal).context("opening the hand (see [hal] in the configuration)")?;
    let hand_name = hand.describe();
    let source = emg_source::LiveSource::open(cfg).context("opening the EMG source (see [source] in the configuration)")?;
    if source.info().channels != model.spec().input.channels {
        anyhow::bail!("the source has {} channels, the model expects {}", source.info().channels, model.spec().input.channels);
    }
    let source_name = source.describe();
    let mut handles = Vec::new();
    // A stage that fails stops the others (and the observer) instead of leaving them running.
    let guard = |stop: Arc<AtomicBool>, r: anyhow::Result<()>| {
        if r.is_err() {
            stop.store(true, Ordering::SeqCst);
        }
        r
    };
    {
        let (cfg, stop, counters) = (cfg.clone(), Arc::clone(&stop), Arc::clone(&counters));
        handles.push(("hand", std::thread::spawn(move || {
            for w in apply_realtime(&cfg.realtime, false) {
                eprintln!("warning: hand stage: {w}");
            }
            guard(Arc::clone(&stop), stages::hand_stage::<S>(&cfg, &stop, &counters, hand))
        })));
    }
    {
        let (cfg, stop, counters) = (cfg.clone(), Arc::clone(&stop), Arc::clone(&counters));
        handles.push(("decision", std::thread::spawn(move || {
            // Under SCHED_FIFO the engine's threads would starve a normal-priority decision
            // stage (measured: decision p99 13.5 ms, max 175 ms), so it runs real-time too.
            for w in apply_realtime(&cfg.realtime, false) {
                eprintln!("warning: decision stage: {w}");
            }
            guard(Arc::clone(&stop), stages::decision_stage::<S>(&cfg, classes, &stop, &counters))
        })));
    }
    {
        let (cfg, stop, counters, model, fault) = (cfg.clone(), Arc::clone(&stop), Arc::clone(&counters), Arc::clone(&model), opts.fault);
        handles.push(("inference", std::thread::spawn(move || {
            for w in apply_realtime(&cfg.realtime, true) {
                eprintln!("warning: inference stage: {w}");
            }
            guard(Arc::clone(&stop), stages::inference_stage::<S>(&cfg, model, &stop, &counters, &reload_rx, fault))
        })));
    }
    {
        let (cfg, stop, counters) = (cfg.clone(), Arc::clone(&stop), Arc::clone(&counters));
        let expected = (model.spec().input, model.num_classes());
        handles.push(("reload", std::thread::spawn(move || -> anyhow::Result<()> {
            // Control commands, when enabled, arrive here (off the hot path).
            let control = if cfg.ipc.control {
                let node = NodeBuilder::new().create::<S>().map_err(|e| anyhow::anyhow!("node: {e:?}"))?;
                let f = stages::open::<S, payload::Control>(&node, &cfg.ipc.instance, "control", 4)?;
                let sub = f.subscriber_builder().buffer_size(4).create().map_err(|e| anyhow::anyhow!("control subscriber: {e:?}"))?;
                Some((node, sub))
            } else {
                None
            };
            while !stop.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(20));
                if let Some((_, sub)) = &control {
                    while let Some(c) = sub.receive().map_err(|e| anyhow::anyhow!("control: {e:?}"))? {
                        if c.kind == payload::Control::RELOAD_MODEL {
                            RELOAD.store(true, Ordering::SeqCst);
                        } else {
                            eprintln!("control: unknown command {} ignored", c.kind);
                        }
                    }
                }
                if !RELOAD.swap(false, Ordering::SeqCst) {
                    continue;
                }
                let loaded = emg_cnn::Model::load(&cfg.model.path).map_err(anyhow::Error::from).and_then(|m| {
                    if (m.spec().input, m.num_classes()) != expected {
                        anyhow::bail!("{}: input {:?} / {} classes differ from the running model's", cfg.model.path.display(), m.spec().input, m.num_classes());
                    }
                    Ok(m)
                });
                match loaded {
                    Ok(m) => {
                        let session = emg_cnn::Session::new(Arc::new(m), emg_cnn::SessionConfig { threads: cfg.model.threads, max_batch: 1 });
                        if reload_tx.send(session).is_ok() {
                            counters.reloads.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    Err(e) => {
                        counters.reload_failures.fetch_add(1, Ordering::Relaxed);
                        eprintln!("model reload refused, the running model stays: {e:#}");
                    }
                }
            }
            Ok(())
        })));
    }
    // Give subscribers a moment to connect before samples flow.
    std::thread::sleep(Duration::from_millis(100));
    let meta = BTreeMap::from([
        ("software_version".to_string(), format!("emg-hand daemon {}", env!("CARGO_PKG_VERSION"))),
        ("config".to_string(), toml::to_string(cfg).unwrap_or_default()),
        ("model_path".to_string(), cfg.model.path.display().to_string()),
        ("model_fingerprint".to_string(), file_fingerprint(&cfg.model.path)),
        ("hand".to_string(), hand_name.to_string()),
        ("source".to_string(), source_name.to_string()),
    ]);
    {
        let (cfg, stop, counters, fault) = (cfg.clone(), Arc::clone(&stop), Arc::clone(&counters), opts.fault);
        handles.push(("source", std::thread::spawn(move || guard(Arc::clone(&stop), stages::source_stage::<S>(&cfg, &stop, &counters, fault, source)))));
    }
    sd_notify("READY=1");
    // The observer runs on this thread until the duration or Ctrl-C; then the stages stop.
    let report = monitor::observe::<S>(cfg, &node, opts.view, opts.record.as_deref(), meta, opts.duration, &stop, Some(Arc::clone(&counters)));
    stop.store(true, Ordering::Relaxed);
    let mut first_err = None;
    for (name, h) in handles {
        match h.join() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => first_err = first_err.or(Some(e.context(format!("{name} stage")))),
            Err(_) => first_err = first_err.or(Some(anyhow::anyhow!("{name} stage panicked"))),
        }
    }
    let mut report = report?;
    // The counters' final values, after every stage has stopped.
    report.dropped_windows = counters.dropped_windows.load(Ordering::Relaxed);
    report.dropped_chunks = counters.dropped_chunks.load(Ordering::Relaxed);
    report.reloads = (counters.reloads.load(Ordering::Relaxed), counters.reload_failures.load(Ordering::Relaxed));
    if let Some(e) = first_err {
        return Err(e);
    }
    Ok(report)
}

/// Sends a control command to a running daemon's instance; fails, naming the instance, when no
/// daemon with `ipc.control = true` listens there.
pub fn send_control<S: Service>(instance: &str, kind: u32) -> anyhow::Result<()> {
    let node = NodeBuilder::new().create::<S>().map_err(|e| anyhow::anyhow!("iceoryx2 node: {e:?}"))?;
    let f = stages::open::<S, payload::Control>(&node, instance, "control", 4)?;
    let p = f.publisher_builder().create().map_err(|e| anyhow::anyhow!("control publisher: {e:?}"))?;
    let s = p.loan_uninit().map_err(|e| anyhow::anyhow!("loan: {e:?}"))?;
    let delivered = s.write_payload(payload::Control { sent_ns: now_ns(), kind, _pad: 0 }).send().map_err(|e| anyhow::anyhow!("send: {e:?}"))?;
    if delivered == 0 {
        anyhow::bail!("no daemon listens for control commands on instance {instance:?} (start it with ipc.control = true)");
    }
    // The sample lives in this publisher's memory: a subscriber that has not taken it yet loses
    // it when the publisher goes. The daemon looks every 20 ms.
    std::thread::sleep(Duration::from_millis(200));
    Ok(())
}
