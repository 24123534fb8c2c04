//! # emg_daemon
//!
//! The real-time pipeline of emg-hand: source -> windowing -> CNN -> voter -> look-up table ->
//! limiter -> hand. Each stage runs in its own thread and publishes its output on an iceoryx2
//! publish-subscribe service ([`payload`] lists them), so any other process (a recorder, a
//! monitor, Python) can subscribe without the daemon changing. Stages are generic over the
//! iceoryx2 service type: `local::Service` in one-process tests, `ipc::Service` in the binary.
//!
//! Nothing received over IPC commands the hand: each stage accepts samples only from the one
//! publisher of this daemon that feeds it ([`ipc::Trust`]), validates every payload before use,
//! and other processes can only observe (and, with `ipc.control = true`, ask for a model
//! reload). Any stage that fails stops the daemon with the hand in its safe state.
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
//! assert_eq!(cfg.hal.dac.channels[0], emg_daemon::config::DacChannel::E);
//! let err = Config::parse("[voter]\nfifo = 4\n", "hand.toml").unwrap_err();
//! assert_eq!(err.to_string(), "hand.toml: field `voter.fifo`: must be an odd number >= 1, found 4");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! [`run_pipeline`] runs the whole pipeline with such a configuration (`tests/pipeline.rs` runs
//! it in one process over `local` services and across processes over `ipc` ones).

#![warn(missing_docs)]

pub mod calibrate;
pub mod collect;
pub mod compare;
pub mod config;
pub mod decide;
pub mod diag;
pub mod emg_source;
pub mod file_source;
pub mod fit;
pub mod hal;
pub mod import_csv;
pub mod ipc;
pub mod latency;
pub mod model;
pub mod monitor;
pub mod os;
pub mod payload;
pub mod recording;
pub mod replay;
pub mod shm;
pub mod stage;
pub mod tui;

pub use os::{now_ns, request_reload, request_shutdown, sd_notify, shutdown_requested};

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context;
use iceoryx2::prelude::*;

use emg_io::Source as _;
use ipc::Open;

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

/// How to run the pipeline.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Stop after this long (None: until Ctrl-C).
    pub duration: Option<Duration>,
    /// Record the session here.
    pub record: Option<PathBuf>,
    /// Replace an existing file at `record` (never the model or look-up table in use).
    pub overwrite: bool,
    /// Terminal view.
    pub view: monitor::View,
    /// Inject a source fault.
    pub fault: Option<stage::InjectedFault>,
}

/// A short, stable fingerprint of a file (FNV-1a, 64 bit), for session metadata.
/// Read in blocks: the file is not held a second time beside the model loaded from it.
pub fn file_fingerprint(path: &std::path::Path) -> String {
    use std::io::Read;
    let hash = || -> std::io::Result<u64> {
        let mut f = std::fs::File::open(path)?;
        let mut block = vec![0u8; 1 << 16];
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        loop {
            let n = match f.read(&mut block) {
                Ok(0) => return Ok(h),
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e),
            };
            for &b in &block[..n] {
                h ^= u64::from(b);
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        }
    };
    match hash() {
        Ok(h) => format!("fnv1a64:{h:016x}"),
        Err(e) => format!("unreadable: {e}"),
    }
}

/// The data services of one instance with their largest subscriber buffers and publisher
/// counts: every internal edge has exactly one publisher (its stage), `health` one per
/// publishing stage, `control` room for a few `daemon control` senders.
///
/// The stages subscribe with small buffers of their own, which bound how stale their input can
/// get (a real-time stage that fell that far behind is answered by the watchdog, not by a
/// backlog). The buffers here are the observer's (live view, in-process or separate recorder,
/// LSL outlets): at normal priority, beside real-time stages that fill the cores of a machine
/// that cannot keep up, it was measured waiting 640 ms, the whole of a 64-chunk raw buffer, in
/// every run on a 2-core AVX2 EPYC, and the recording lost chunks and up to a third of the
/// predictions. So each holds about 2.5 s at the default rates (full 20-frame raw chunks and
/// predictions every 10 ms, hand states every 5 ms; shorter chunks, as an LSL source's short
/// pushes give, or a shorter hand period hold less); a longer wait still loses the oldest, and
/// the closing line counts the frames and predictions the observer missed.
const SERVICES: [(&str, usize, usize); 7] = [("raw", 256, 1), ("prediction", 256, 1), ("vote", 256, 1), ("command", 256, 1), ("hand", 512, 1), ("health", 64, 3), ("control", 4, 4)];

/// The observer's buffer for `leaf` (one of `SERVICES`).
pub(crate) fn observer_buffer(leaf: &str) -> usize {
    SERVICES.iter().find(|s| s.0 == leaf).map_or(16, |s| s.1)
}

/// Everything the daemon created for its instance, held for as long as it runs: while it
/// exists no other daemon can start on the same instance.
struct Claim<S: Service> {
    _pubsub: Vec<Box<dyn std::any::Any>>,
    _events: Vec<ipc::EventFactory<S>>,
}

fn claim<S: Service + 'static>(node: &Node<S>, instance: &str) -> anyhow::Result<Claim<S>> {
    use payload::*;
    fn one<S: Service + 'static, T: std::fmt::Debug + ZeroCopySend + 'static>(node: &Node<S>, inst: &str, leaf: &str, buffer: usize, publishers: usize) -> anyhow::Result<Box<dyn std::any::Any>> {
        Ok(Box::new(ipc::create::<S, T>(node, inst, leaf, buffer, publishers)?))
    }
    let mut pubsub = Vec::new();
    for (leaf, buffer, publishers) in SERVICES {
        pubsub.push(match leaf {
            "raw" => one::<S, RawFrames>(node, instance, leaf, buffer, publishers)?,
            "prediction" => one::<S, Prediction>(node, instance, leaf, buffer, publishers)?,
            "vote" => one::<S, Vote>(node, instance, leaf, buffer, publishers)?,
            "command" => one::<S, Command>(node, instance, leaf, buffer, publishers)?,
            "hand" => one::<S, HandState>(node, instance, leaf, buffer, publishers)?,
            "health" => one::<S, Health>(node, instance, leaf, buffer, publishers)?,
            _ => one::<S, Control>(node, instance, leaf, buffer, publishers)?,
        });
    }
    let mut events = Vec::new();
    for leaf in ["raw", "prediction", "command"] {
        events.push(ipc::open_event(node, instance, leaf, Open::Create)?);
    }
    Ok(Claim { _pubsub: pubsub, _events: events })
}

/// The first failure of any stage, and the flag that stops the others.
#[derive(Debug, Default)]
struct Supervision {
    stop: AtomicBool,
    failure: Mutex<Option<String>>,
}

impl Supervision {
    fn fail(&self, what: String) {
        if let Ok(mut f) = self.failure.lock() {
            f.get_or_insert(what);
        }
        self.stop.store(true, Ordering::SeqCst);
    }
}

fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>().map(|s| s.to_string()).or_else(|| p.downcast_ref::<String>().cloned()).unwrap_or_else(|| "(no message)".into())
}

/// Runs `body` as stage `name` on its own thread: an error or a panic is the daemon's failure,
/// named, and stops every other stage.
fn spawn_stage(name: &'static str, sup: &Arc<Supervision>, body: impl FnOnce(&AtomicBool) -> anyhow::Result<()> + Send + 'static) -> anyhow::Result<std::thread::JoinHandle<()>> {
    let sup = Arc::clone(sup);
    std::thread::Builder::new()
        .name(format!("emg-{name}"))
        .spawn(move || match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| body(&sup.stop))) {
            Ok(Ok(())) => {}
            Ok(Err(e)) => sup.fail(format!("{name} stage failed: {e:#}")),
            Err(p) => sup.fail(format!("{name} stage panicked: {}", panic_message(&*p))),
        })
        .with_context(|| format!("starting the {name} stage thread"))
}

/// Runs source, inference, decision and hand stages in their own threads, connected by `S`
/// services, and observes them from the calling thread. Everything that could fail later is
/// built and checked first (model, classifier, voter, table, hand, source); a stage that fails
/// or panics afterwards stops the pipeline with the hand in its safe state, and the error names
/// the stage.
pub fn run_pipeline<S: Service + 'static>(cfg: &config::Config, opts: &RunOptions) -> anyhow::Result<monitor::Report> {
    os::install_signal_handlers();
    cfg.validate("<configuration>")?;
    let cfg = &{
        let mut c = cfg.clone();
        c.model.fix_threads();
        c
    };
    let model = model::AnyModel::load(&cfg.model.path).context("loading the model (set model.path or --model)")?;
    let desc = model.desc();
    if desc.channels > payload::MAX_CHANNELS || desc.class_names.len() > payload::MAX_CLASSES {
        anyhow::bail!("the model's {} channels / {} classes exceed the payload limits ({} / {})", desc.channels, desc.class_names.len(), payload::MAX_CHANNELS, payload::MAX_CLASSES);
    }
    // Threads, cores and priorities (DESIGN.md, "Real time on two cores"); the engine's worker
    // threads start where the layout puts them.
    let layout = Arc::new(os::Layout::plan(&cfg.realtime));
    let mut classifier = layout.build_for_engine(|| decide::Classifier::new(cfg, &model)).context("starting the engine's threads")?.context("the classifier (model and [window])")?;
    cfg.validate_for_rate(desc.sample_rate_hz, "<configuration>")?;
    let decision = decide::Decision::new(cfg, &desc.class_names).context("the decision stage ([voter] and [table])")?;
    let engine = classifier.engine();
    // Room in /dev/shm before iceoryx2 writes into it; a SIGBUS there (filled meanwhile, under
    // a port created later) is said in a line, never a silent rc 135.
    shm::check_room("the daemon")?;
    let _sigbus = shm::SigbusGuard::install();
    let node = ipc::node::<S>()?;
    // Resources left by a killed daemon are reclaimed here.
    let _ = node.try_cleanup_dead_nodes();
    let _claim = claim::<S>(&node, &cfg.ipc.instance)?;
    shm::check_shared_memory()?;
    let sup = Arc::new(Supervision::default());
    let counters = Arc::new(stage::Counters::default());
    let trust = Arc::new(ipc::Trust::default());
    os::clear_reload();
    // Model reload: validated and turned into a session here, off the hot path; the inference
    // stage only swaps it in between two windows. A bad file is refused and the old model runs on.
    let (reload_tx, reload_rx) = std::sync::mpsc::channel::<Box<dyn model::WindowClassifier>>();
    // The recording is opened before the hand: a path that cannot be written stops the start.
    let recording = match &opts.record {
        Some(p) => {
            let mut keep = vec![cfg.model.path.as_path()];
            keep.extend(cfg.table.path.as_deref());
            Some(recording::Recording::create(p, opts.overwrite, &keep, recording::OnFailure::StopRecording)?)
        }
        None => None,
    };
    // The source and the LSL outlets are opened first: a missing device or liblsl stops the
    // start, naming it, before the hand is opened.
    let source = emg_source::LiveSource::open_for_model(cfg, Some(&desc)).context("opening the EMG source (see [source] in the configuration)")?;
    if source.info().channels != desc.channels {
        anyhow::bail!("the source has {} channels, the model expects {}", source.info().channels, desc.channels);
    }
    if source.info().sample_rate_hz != desc.sample_rate_hz {
        anyhow::bail!("the source delivers {} samples/s, the model {} expects {}", source.info().sample_rate_hz, cfg.model.path.display(), desc.sample_rate_hz);
    }
    if source.info().units != desc.units {
        anyhow::bail!("the source delivers {}, the model {} takes {}", source.info().units, cfg.model.path.display(), desc.units);
    }
    let source_name = source.describe();
    let lsl_source = source.lsl();
    let outlets = if cfg.lsl.outlets.is_empty() {
        None
    } else {
        let lsl = emg_source::load_lsl(cfg).context("loading liblsl for the outlets (see [lsl] in the configuration)")?;
        Some(stage::lsl_out::Outlets::open(cfg, lsl, &desc.class_names, desc.sample_rate_hz, lsl_source.as_ref().map(|(c, _)| Arc::clone(c)))?)
    };
    let outlet_counts = outlets.as_ref().map(|o| (Arc::clone(&o.pushed), Arc::clone(&o.refused)));
    // Locked once the source (a session file is read whole) and the outlets are open: under
    // MCL_FUTURE an allocation the kernel cannot lock would abort the process, and those are
    // sized by what the files hold.
    let memory_lock = layout.lock_memory();
    let hop = cfg.hop(desc.sample_rate_hz);
    // Where the engine cannot keep up with the hop, the automatic watchdog follows the gaps
    // between commands that this CPU gives, instead of flapping the hand (Config::watchdog_for).
    let engine_time = classifier.time_per_window(9);
    let watchdog = cfg.watchdog_for(desc.sample_rate_hz, engine_time);
    if watchdog != cfg.watchdog(desc.sample_rate_hz) {
        log::warn!(
            "engine: a window takes {:.1} ms here in a tight loop ({engine}), taken as {}x that in the running daemon: more than the {:.1} ms hop allows for, so commands reach the hand only every few hops; the automatic watchdog is {:.0} ms instead of {:.0} ([safety] watchdog_ms sets it; the live view names a hop that fits)",
            engine_time.as_secs_f64() * 1e3,
            config::Config::ENGINE_GAP_FACTOR,
            hop.as_secs_f64() * 1e3,
            watchdog.as_secs_f64() * 1e3,
            cfg.watchdog(desc.sample_rate_hz).as_secs_f64() * 1e3,
        );
    }
    // Every port (the observer's and each stage's) is made before the hand is opened; the
    // stages wait at the gate until it is (stage::Gate).
    let ports = monitor::Ports::open(&node, &cfg.ipc.instance)?;
    let gate = Arc::new(stage::Gate::default());
    let (hand_tx, hand_rx) = std::sync::mpsc::sync_channel::<hal::DaemonHand>(1);
    let mut handles = Vec::new();
    let mut hand_name = "";
    let started = (|| -> anyhow::Result<()> {
        {
            let (cfg, counters, trust, layout, gate) = (cfg.clone(), Arc::clone(&counters), Arc::clone(&trust), Arc::clone(&layout), Arc::clone(&gate));
            handles.push(spawn_stage("hand", &sup, move |stop| {
                layout.apply(os::Role::Hand);
                let mut hand = None;
                let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| stage::hand_stage::<S>(&cfg, watchdog, hop, stop, &gate, &counters, &trust, &hand_rx, &mut hand)));
                if let (false, Some(hand)) = (matches!(r, Ok(Ok(()))), hand.as_mut()) {
                    // The supervisor is gone with the failed stage: the safe output, directly.
                    stage::force_safe(&cfg, hand);
                }
                match r {
                    Ok(r) => r,
                    Err(p) => std::panic::resume_unwind(p),
                }
            })?);
        }
        {
            let (cfg, counters, trust, layout, gate) = (cfg.clone(), Arc::clone(&counters), Arc::clone(&trust), Arc::clone(&layout), Arc::clone(&gate));
            handles.push(spawn_stage("decision", &sup, move |stop| {
                layout.apply(os::Role::Decision);
                stage::decision_stage::<S>(&cfg, decision, stop, &gate, &counters, &trust)
            })?);
        }
        {
            let (cfg, counters, trust, fault, layout, gate) = (cfg.clone(), Arc::clone(&counters), Arc::clone(&trust), opts.fault, Arc::clone(&layout), Arc::clone(&gate));
            handles.push(spawn_stage("inference", &sup, move |stop| {
                layout.apply(os::Role::Inference);
                stage::inference_stage::<S>(&cfg, classifier, stop, &gate, &counters, &trust, &reload_rx, fault)
            })?);
        }
        {
            let (cfg, counters, layout, gate) = (cfg.clone(), Arc::clone(&counters), Arc::clone(&layout), Arc::clone(&gate));
            let running = Running { desc: desc.clone(), family: model.family(), ops: model.ops_per_window(), footprint: model.footprint_bytes(), engine: engine_time, watchdog };
            handles.push(spawn_stage("reload", &sup, move |stop| {
                layout.apply(os::Role::Observer);
                reload_loop::<S>(&cfg, stop, &gate, &counters, &layout, &running, &reload_tx)
            })?);
        }
        if let Some(outlets) = outlets {
            let (cfg, trust, layout, gate) = (cfg.clone(), Arc::clone(&trust), Arc::clone(&layout), Arc::clone(&gate));
            handles.push(spawn_stage("lsl-outlet", &sup, move |stop| {
                layout.apply(os::Role::Observer);
                stage::lsl_out::lsl_outlet_stage::<S>(&cfg, outlets, stop, &gate, &trust)
            })?);
        }
        {
            let (cfg, counters, trust, layout, gate) = (cfg.clone(), Arc::clone(&counters), Arc::clone(&trust), Arc::clone(&layout), Arc::clone(&gate));
            // An injected source fault wraps the real source; the source loop itself has no test code.
            let mut source: Box<dyn emg_io::Source<Error = emg_source::ReadError> + Send> = match opts.fault {
                Some(f) if f.kind != payload::FaultKind::StageStall => Box::new(stage::fault::Faulty::new(source, f)),
                _ => Box::new(source),
            };
            handles.push(spawn_stage("source", &sup, move |stop| {
                layout.apply(os::Role::Source);
                stage::source_stage::<S>(&cfg, stop, &gate, &counters, &trust, &mut *source)?;
                // The stream ended (a session file played to its end): the run ends, the hand goes
                // to its safe state and the summary is printed, as on SIGTERM.
                stop.store(true, Ordering::SeqCst);
                Ok(())
            })?);
        }
        let failure = || sup.failure.lock().ok().and_then(|f| f.clone());
        gate.wait_ready(handles.len(), failure, Duration::from_secs(10)).context("making the stages' ports")?;
        // The hand is opened (bus, chips, relaxed fingers) once every port exists: a missing bus
        // or a chip that does not answer stops the start with its name.
        shm::hand_opening();
        let hand = hal::DaemonHand::open(&cfg.hal).context("opening the hand (see [hal] in the configuration)")?;
        hand_name = hand.describe();
        hand_tx.send(hand).map_err(|_| anyhow::anyhow!("the hand stage ended before it was given the hand"))?;
        Ok(())
    })();
    if let Err(e) = started {
        sup.stop.store(true, Ordering::SeqCst);
        for h in handles {
            let _ = h.join();
        }
        return Err(e);
    }
    // Under a finite memlock limit: what the model, the engine and the stages have mapped by now.
    memory_lock.after_start();
    gate.open();
    let meta = BTreeMap::from([
        ("software_version".to_string(), format!("emg-hand daemon {}", env!("CARGO_PKG_VERSION"))),
        ("config".to_string(), toml::to_string(cfg).unwrap_or_default()),
        ("model_path".to_string(), cfg.model.path.display().to_string()),
        ("model_fingerprint".to_string(), file_fingerprint(&cfg.model.path)),
        ("class_names".to_string(), serde_json::to_string(&desc.class_names).unwrap_or_default()),
        ("hand".to_string(), hand_name.to_string()),
        ("engine".to_string(), engine.clone()),
        ("source".to_string(), source_name.to_string()),
        ("realtime".to_string(), layout.describe()),
        ("watchdog_ms".to_string(), format!("{:.3}", watchdog.as_secs_f64() * 1e3)),
        ("engine_ms_at_start".to_string(), format!("{:.3}", engine_time.as_secs_f64() * 1e3)),
    ]);
    sd_notify("READY=1");
    let observer_cpus = layout.observe_here();
    // The observer runs on this thread until the duration, SIGINT / SIGTERM or a stage failure;
    // then the stages stop (the hand stage last brings the hand to its safe state).
    // A panic here must not end the process past the stages (the hand would stay where it was):
    // it is the observer's failure, and the stages stop as for any other.
    let report = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        monitor::observe::<S>(cfg, &desc.class_names, ports, opts.view, recording, meta, opts.duration, &sup.stop, Some((&counters, &trust)))
    }))
    .unwrap_or_else(|p| Err(anyhow::anyhow!("panicked: {}", panic_message(&*p))));
    if let Err(e) = &report {
        sup.fail(format!("observer (monitor and recorder) failed: {e:#}"));
    }
    sup.stop.store(true, Ordering::SeqCst);
    for h in handles {
        let _ = h.join(); // stage bodies catch their own panics
    }
    drop(observer_cpus);
    if let Some(f) = sup.failure.lock().ok().and_then(|mut f| f.take()) {
        anyhow::bail!("{f}; the hand was put in its safe state and the pipeline stopped");
    }
    let mut report = report?;
    // The counters' final values, after every stage has stopped: the last minute and the
    // totals take what was classified, dropped and late while the observer finished.
    report.close_minutes(counters.totals());
    report.dropped_chunks = counters.dropped_chunks.load(Ordering::Relaxed);
    report.reloads = (counters.reloads.load(Ordering::Relaxed), counters.reload_failures.load(Ordering::Relaxed));
    report.rejected += trust.rejected();
    report.stopped_safe = counters.stopped_safe.load(Ordering::SeqCst);
    report.lsl = lsl_source.map(|(_, stats)| stats);
    report.lsl_outlets = outlet_counts.map(|(p, r)| (p.load(Ordering::Relaxed), r.load(Ordering::Relaxed)));
    Ok(report)
}

/// The model the daemon started with, as a reload is judged against it.
struct Running {
    /// Its description: what the source, the voter, the look-up table and the monitor were set
    /// up for.
    desc: model::ModelDesc,
    /// Its family: a reload to the other one is timed, not scaled.
    family: model::Family,
    /// Its multiply-adds per window.
    ops: u64,
    /// Its parameters and scratch, bytes.
    footprint: Option<u64>,
    /// The engine's start-up median per window.
    engine: Duration,
    /// The watchdog that was computed from it.
    watchdog: Duration,
}

/// What a reloaded model must keep from the running one: the window it reads (shape, sample
/// rate, units) and its classes, name for name in order, because the look-up table maps a class
/// index to fingers; with other classes the fingers would follow other gestures. The weights,
/// the hidden layers and the family (network or classical) may change; anything else needs a
/// restart with its table.
fn check_reload(path: &Path, running: &model::ModelDesc, new: &model::ModelDesc) -> anyhow::Result<()> {
    let f = path.display();
    if (new.window, new.channels) != (running.window, running.channels) {
        anyhow::bail!("{f}: a window of {} frames x {} channels differs from the running model's {} x {}", new.window, new.channels, running.window, running.channels);
    }
    if new.sample_rate_hz != running.sample_rate_hz {
        anyhow::bail!("{f}: sample_rate_hz {} differs from the running model's {} (the stream's rate)", new.sample_rate_hz, running.sample_rate_hz);
    }
    if new.units != running.units {
        anyhow::bail!("{f}: units {:?} differ from the running model's {:?}", new.units, running.units);
    }
    if new.class_names.len() != running.class_names.len() {
        anyhow::bail!("{f}: {} classes, the running model has {}", new.class_names.len(), running.class_names.len());
    }
    if let Some((i, (a, b))) = new.class_names.iter().zip(&running.class_names).enumerate().find(|(_, (a, b))| a != b) {
        anyhow::bail!(
            "{f}: class {i} is {a:?} where the running model's is {b:?}; the look-up table maps classes by index, so the fingers would follow other gestures (restart the daemon with this model and its table instead)"
        );
    }
    Ok(())
}

/// The engine's time per window for a reloaded model: the start-up median scaled by the
/// window's work (`new_ops` multiply-adds; the same kernel, precision and threads, so the time
/// follows the work). Timing the new engine on the loader thread instead would measure it
/// against the running one.
fn engine_time_after_reload(running: &Running, new_ops: u64) -> Duration {
    if running.ops == 0 || new_ops == 0 {
        return running.engine;
    }
    Duration::try_from_secs_f64(running.engine.as_secs_f64() * (new_ops as f64 / running.ops as f64)).unwrap_or(Duration::MAX)
}

/// What a reloaded model may cost, and where the bound comes from. The daemon drives a hand
/// while the file loads, and an allocation the kernel refuses ends the process (at once where
/// `mlockall` locks every new mapping), so the model must fit in the memory free now: its
/// parameters and scratch at most a quarter of `MemAvailable` (loading holds the file's bytes
/// and the kernels' packed weights beside the parameters for a moment), and never above the
/// start-up limit. Where /proc says nothing, twice the model the daemon started with.
fn reload_limits(mem_available: Option<u64>, running_footprint: Option<u64>) -> (emg_cnn::LoadLimits, String) {
    let start = emg_cnn::LoadLimits::DEFAULT;
    let mb = |b: u64| format!("{:.1} MB", b as f64 / 1e6);
    let known = running_footprint.unwrap_or(start.max_bytes);
    let (room, why) = match mem_available {
        Some(m) => (m / 4, format!("a model loaded while the hand runs may take at most a quarter of the memory free now ({} of {} available)", mb(m / 4), mb(m))),
        None => (
            known.saturating_mul(2),
            format!("the free memory is unknown (/proc/meminfo): a model loaded while the hand runs may take at most twice the running one ({})", mb(known.saturating_mul(2))),
        ),
    };
    if room >= start.max_bytes {
        return (start, format!("above the start-up limit ({}): no daemon loads it", mb(start.max_bytes)));
    }
    (emg_cnn::LoadLimits { max_bytes: room, ..start }, format!("{why}; restart the daemon with it to load it under the start-up limits"))
}

/// `Model::load_with_limits` for a reload, its size refusals saying where the limit comes from.
/// How long a reloaded file must have been left alone before it is read: a copy or an
/// in-place write still in progress (paused between blocks) would be read half old, half new.
const RELOAD_QUIET: Duration = Duration::from_millis(300);

/// Waits until `path` has not been modified for [`RELOAD_QUIET`], at most 5 s.
fn wait_until_quiet(path: &Path) -> anyhow::Result<()> {
    let t0 = std::time::Instant::now();
    loop {
        let modified = std::fs::metadata(path).and_then(|m| m.modified()).with_context(|| format!("{}", path.display()))?;
        let age = modified.elapsed().unwrap_or(Duration::ZERO);
        if age >= RELOAD_QUIET {
            return Ok(());
        }
        if t0.elapsed() > Duration::from_secs(5) {
            anyhow::bail!("{}: the file is still being written (modified {} ms ago, after 5 s of waiting); reload once it is complete", path.display(), age.as_millis());
        }
        std::thread::sleep(RELOAD_QUIET - age);
    }
}

fn load_for_reload(path: &Path, (limits, why): &(emg_cnn::LoadLimits, String)) -> anyhow::Result<model::AnyModel> {
    wait_until_quiet(path)?;
    model::AnyModel::load_with_limits(path, limits).map_err(|r| if r.size { r.error.context(why.clone()) } else { r.error })
}

/// Model reloads (SIGHUP, `daemon control reload`), off the hot path: the new file is loaded,
/// checked against the running model (`check_reload`) and turned into a session here. Where
/// its work per window differs, the automatic watchdog follows it (`Config::watchdog_for`):
/// lengthened before the slower model runs, shortened once the faster one is in.
fn reload_loop<S: Service>(
    cfg: &config::Config,
    stop: &AtomicBool,
    gate: &stage::Gate,
    counters: &stage::Counters,
    layout: &os::Layout,
    running: &Running,
    reload_tx: &std::sync::mpsc::Sender<Box<dyn model::WindowClassifier>>,
) -> anyhow::Result<()> {
    let rate = running.desc.sample_rate_hz;
    let mut watchdog = running.watchdog;
    // Control commands, when enabled, arrive here.
    let control = if cfg.ipc.control {
        let node = ipc::node::<S>()?;
        let f = ipc::open::<S, payload::Control>(&node, &cfg.ipc.instance, "control", 4, Open::Existing)?;
        let sub = ipc::subscriber(&f, 4)?;
        Some((node, sub))
    } else {
        None
    };
    if !gate.pass(stop) {
        return Ok(());
    }
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(20));
        // The latest control request taken now: the reload below (which reads the file after
        // it was taken) is its answer.
        let mut asked: Option<u64> = None;
        if let Some((_, sub)) = &control {
            while let Some(c) = sub.receive().map_err(|e| anyhow::anyhow!("control: {e:?}"))? {
                // The answer echoes the latest request's time and every client waits for an
                // echo at or past its own: a request stamped in the future (the clock is
                // CLOCK_MONOTONIC, shared by every process here) would answer requests not yet
                // made, so it is forged or broken, and ignored.
                let now = os::now_ns();
                if c.sent_ns > now {
                    log::warn!("control: a request stamped {} ns in the future ignored (forged or broken; sent_ns {})", c.sent_ns - now, c.sent_ns);
                } else if c.kind == payload::Control::RELOAD_MODEL {
                    asked = Some(asked.map_or(c.sent_ns, |a| a.max(c.sent_ns)));
                    request_reload();
                } else {
                    log::warn!("control: unknown command {} ignored", c.kind);
                }
            }
        }
        if !os::take_reload() {
            continue;
        }
        // Loading checks the file's limits and probes its outputs (finite on a probe window).
        let limits = reload_limits(emg_io::memory::available_bytes(), running.footprint);
        let loaded = load_for_reload(&cfg.model.path, &limits).and_then(|m| {
            check_reload(&cfg.model.path, &running.desc, &m.desc())?;
            let mut engine = layout.build_for_engine(|| m.classifier(&cfg.model)).context("starting the engine's threads")??;
            // The same family: the start-up time scaled by the work. Another family: its own
            // time here, beside the running engine (an overestimate: a longer watchdog).
            let time = if m.family() == running.family { engine_time_after_reload(running, m.ops_per_window()) } else { model::time_engine(engine.as_mut(), &running.desc, 9) };
            Ok((engine, cfg.watchdog_for(rate, time)))
        });
        let refused = match loaded {
            Ok((session, next)) => {
                // A longer watchdog is in force before the slower model runs, a shorter one only
                // once the faster model is in.
                let set = |w: Duration| counters.watchdog_ns.store(w.as_nanos() as u64, Ordering::Relaxed);
                let longer = next > watchdog;
                if longer {
                    set(next);
                }
                let sent = reload_tx.send(session).is_ok();
                if sent {
                    counters.reloads.fetch_add(1, Ordering::Relaxed);
                    if next != watchdog {
                        if !longer {
                            set(next);
                        }
                        log::warn!(
                            "model reload: the new model's work per window differs from the one the daemon started with; the automatic watchdog is now {:.0} ms (was {:.0})",
                            next.as_secs_f64() * 1e3,
                            watchdog.as_secs_f64() * 1e3
                        );
                        watchdog = next;
                    }
                } else if longer {
                    set(watchdog);
                }
                !sent
            }
            Err(e) => {
                counters.reload_failures.fetch_add(1, Ordering::Relaxed);
                log::warn!("model reload refused, the running model stays: {e:#}");
                true
            }
        };
        // Never backwards: a request stamped long ago must not take back an answer given (this
        // loop is the only writer).
        if let Some(ns) = asked.filter(|ns| *ns >= counters.control_answered_ns.load(Ordering::Acquire)) {
            counters.control_refused.store(refused, Ordering::Relaxed);
            counters.control_answered_ns.store(ns, Ordering::Release);
        }
    }
    Ok(())
}

/// Whether a live daemon holds `instance` (its `hand` service exists once the services of dead
/// processes are cleaned up). `false` where iceoryx2 cannot tell: the caller is `daemon
/// safe-state`, for which doubt means putting the hand in its safe state.
pub fn daemon_running<S: Service>(instance: &str) -> bool {
    let Ok(node) = ipc::node::<S>() else { return false };
    let _ = node.try_cleanup_dead_nodes();
    ipc::open::<S, payload::HandState>(&node, instance, "hand", 16, Open::Existing).is_ok()
}

/// What `daemon control reload` came to, as the daemon's health service reported it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReloadOutcome {
    /// The new file passed its checks and the inference stage runs it.
    SwappedIn,
    /// The file failed its checks (the daemon's log says why); the running model stays.
    Refused,
}

/// Asks the daemon on `instance` to reload its model file and waits, at most `limit`, for its
/// health service to answer this request (the daemon echoes the request's time with the outcome
/// of the reload that read the file after taking it). Fails, naming the instance, when no daemon
/// with `ipc.control = true` listens there, when the daemon stops reporting, or after `limit`.
pub fn reload_model<S: Service>(instance: &str, limit: Duration) -> anyhow::Result<ReloadOutcome> {
    let node = ipc::node::<S>()?;
    let f = ipc::open::<S, payload::Control>(&node, instance, "control", 4, Open::Existing)
        .map_err(|_| anyhow::anyhow!("no daemon listens for control commands on instance {instance:?} (is one running?)"))?;
    // Subscribed before the request goes out: the answer cannot be missed.
    let health = ipc::subscriber(&ipc::open::<S, payload::Health>(&node, instance, "health", 16, Open::Existing)?, 16)?;
    let p = f.publisher_builder().create().map_err(|e| anyhow::anyhow!("control publisher: {e:?}"))?;
    let s = p.loan_uninit().map_err(|e| anyhow::anyhow!("loan: {e:?}"))?;
    let sent_ns = now_ns();
    let delivered = s.write_payload(payload::Control { sent_ns, kind: payload::Control::RELOAD_MODEL, _pad: 0 }).send().map_err(|e| anyhow::anyhow!("send: {e:?}"))?;
    if delivered == 0 {
        anyhow::bail!("no daemon listens for control commands on instance {instance:?} (start it with ipc.control = true)");
    }
    // The sample lives in this publisher's memory until the daemon takes it: the publisher stays
    // until the answer comes. The inference stage reports once a second.
    let t0 = std::time::Instant::now();
    let mut last_report = t0;
    loop {
        while let Some(h) = health.receive().map_err(|e| anyhow::anyhow!("health of instance {instance:?}: {e:?}"))? {
            if h.stage != payload::Stage::Inference as u32 {
                continue;
            }
            last_report = std::time::Instant::now();
            if h.control_answered_ns >= sent_ns {
                return Ok(if h.control_refused != 0 { ReloadOutcome::Refused } else { ReloadOutcome::SwappedIn });
            }
        }
        if last_report.elapsed() > Duration::from_secs(5) {
            anyhow::bail!("the daemon on instance {instance:?} stopped reporting its health (is it stopping?); the reload's outcome is unknown");
        }
        if t0.elapsed() > limit {
            anyhow::bail!("the daemon on instance {instance:?} took the reload request but did not answer it within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Read in blocks, the fingerprint is FNV-1a of the whole file (a known value, and a file
    /// across the block boundary against the definition).
    #[test]
    fn the_fingerprint_is_fnv1a_of_the_whole_file() {
        let p = std::env::temp_dir().join(format!("emg-daemon-fingerprint-{}", std::process::id()));
        std::fs::write(&p, b"a").unwrap();
        assert_eq!(file_fingerprint(&p), "fnv1a64:af63dc4c8601ec8c");
        let bytes: Vec<u8> = (0..200_003u32).map(|i| (i * 31 % 251) as u8).collect();
        std::fs::write(&p, &bytes).unwrap();
        let h = bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3));
        assert_eq!(file_fingerprint(&p), format!("fnv1a64:{h:016x}"));
        std::fs::remove_file(&p).unwrap();
        assert!(file_fingerprint(&p).starts_with("unreadable: "));
    }

    /// A reload while the file is written in place, by a writer that pauses between blocks
    /// (`rsync --inplace`, a copy over NFS): what is taken is the old file or the new one
    /// whole, never a mix. Before, the reload read whatever was on disk at that moment.
    #[test]
    fn a_reload_during_an_in_place_write_takes_one_whole_file_never_a_mix() {
        use std::io::{Seek, SeekFrom, Write};
        let tiny = emg_cnn::Model::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../emg-cnn/tests/fixtures/tiny.safetensors")).unwrap();
        let bytes = |seed| emg_cnn::Model::random(tiny.spec().clone(), seed).unwrap().to_safetensors_bytes(emg_cnn::StorageDtype::F32).unwrap();
        let (old, new) = (bytes(1), bytes(2));
        assert_eq!(old.len(), new.len());
        let names: Vec<String> = emg_cnn::expected_tensors(tiny.plan()).into_iter().map(|(n, _)| n).collect();
        let same = |a: &emg_cnn::Model, b: &[u8]| {
            let b = emg_cnn::Model::from_safetensors_bytes(b, "b").unwrap();
            names.iter().all(|n| a.tensor(n) == b.tensor(n))
        };
        let p = std::env::temp_dir().join(format!("emg-daemon-inplace-{}.safetensors", std::process::id()));
        let limits = reload_limits(Some(1 << 30), tiny.footprint().total_bytes(1));
        for round in 0..3 {
            std::fs::write(&p, &old).unwrap();
            std::thread::sleep(RELOAD_QUIET + Duration::from_millis(50));
            let writer = {
                let (p, new) = (p.clone(), new.clone());
                std::thread::spawn(move || {
                    let mut f = std::fs::OpenOptions::new().write(true).open(&p).unwrap();
                    f.seek(SeekFrom::Start(0)).unwrap();
                    for piece in new.chunks(new.len() / 8 + 1) {
                        f.write_all(piece).unwrap();
                        f.flush().unwrap();
                        std::thread::sleep(Duration::from_millis(60));
                    }
                })
            };
            std::thread::sleep(Duration::from_millis(90 + 40 * round));
            let got = load_for_reload(&p, &limits);
            writer.join().unwrap();
            match got {
                Ok(model::AnyModel::Network(m)) => assert!(same(&m, &new) || same(&m, &old), "round {round}: the reload took a mix of the two files"),
                Ok(other) => panic!("a network file loaded as {:?}", other.family()),
                Err(e) => assert!(format!("{e:#}").contains(&p.display().to_string()), "{e:#}"),
            }
        }
        let _ = std::fs::remove_file(&p);
    }

    fn running(engine_ms: u64) -> Running {
        let cfg = config::Config::default();
        let engine = Duration::from_millis(engine_ms);
        let spec = emg_cnn::ModelSpec::table1();
        Running {
            desc: model::ModelDesc::from(&spec),
            family: model::Family::Network,
            ops: ops(&spec),
            footprint: spec.footprint().ok().and_then(|f| f.total_bytes(1)),
            engine,
            watchdog: cfg.watchdog_for(2000.0, engine),
        }
    }

    fn ops(spec: &emg_cnn::ModelSpec) -> u64 {
        spec.flops().unwrap() / 2
    }

    #[test]
    fn a_reload_must_keep_the_window_and_the_classes_in_their_order() {
        let r = running(5);
        let p = Path::new("new.safetensors");
        assert!(check_reload(p, &r.desc, &r.desc).is_ok());
        // Other hidden layers are a model a person may fine-tune into: allowed.
        let mut narrower = emg_cnn::ModelSpec::table1();
        for l in &mut narrower.layers {
            if let emg_cnn::Layer::Conv1d { filters, .. } = l {
                *filters = 256;
            }
        }
        assert!(check_reload(p, &r.desc, &model::ModelDesc::from(&narrower)).is_ok());
        let mut window = r.desc.clone();
        window.window = 100;
        assert!(check_reload(p, &r.desc, &window).unwrap_err().to_string().contains("a window of 100 frames x 8 channels differs from the running model's 200 x 8"));
        // Two gestures swapped: the table would drive the other one's fingers.
        let mut swapped = r.desc.clone();
        swapped.class_names.swap(3, 5);
        let e = check_reload(p, &r.desc, &swapped).unwrap_err().to_string();
        assert!(e.starts_with("new.safetensors: class 3 is \"Thumb-Index\" where the running model's is \"Ring\""), "{e}");
        let mut rate = r.desc.clone();
        rate.sample_rate_hz = 1000.0;
        assert!(check_reload(p, &r.desc, &rate).unwrap_err().to_string().contains("sample_rate_hz 1000 differs from the running model's 2000"));
        let mut units = r.desc.clone();
        units.units = "uV".into();
        assert!(check_reload(p, &r.desc, &units).unwrap_err().to_string().contains("units \"uV\""));
        let mut fewer = r.desc.clone();
        fewer.class_names.pop();
        assert!(check_reload(p, &r.desc, &fewer).is_err());
    }

    /// A reload may not take the memory the running daemon needs: a quarter of what is free,
    /// at most the start-up limit; unknown, twice the running model.
    #[test]
    fn a_reload_must_fit_in_the_memory_free_now() {
        let spec = emg_cnn::ModelSpec::table1();
        let need = spec.footprint().unwrap().total_bytes(1).unwrap();
        let spec = Some(need);
        let big = reload_limits(Some(1 << 40), spec);
        assert_eq!(big.0.max_bytes, emg_cnn::LoadLimits::DEFAULT.max_bytes);
        assert!(big.1.starts_with("above the start-up limit (4295.0 MB)"), "{}", big.1);
        assert_eq!(reload_limits(Some(400_000_000), spec).0.max_bytes, 100_000_000);
        let unknown = reload_limits(None, spec);
        assert_eq!(unknown.0.max_bytes, 2 * need);
        assert!(unknown.1.starts_with("the free memory is unknown"), "{}", unknown.1);
        // The shipped model loads under the limit a 2 GB board with 600 MB free would set, and
        // is refused, naming the reason and the figures, where 100 MB are free.
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/table1-sim.safetensors");
        assert!(load_for_reload(&path, &reload_limits(Some(600_000_000), spec)).is_ok());
        let e = format!("{:#}", load_for_reload(&path, &reload_limits(Some(100_000_000), spec)).unwrap_err());
        assert!(
            e.starts_with("a model loaded while the hand runs may take at most a quarter of the memory free now (25.0 MB of 100.0 MB available); restart") && e.contains("table1-sim.safetensors"),
            "{e}"
        );
    }

    #[test]
    fn the_automatic_watchdog_follows_a_reloaded_model_s_work() {
        let cfg = config::Config::default();
        // An engine that cannot keep up (20 ms a window at a 10 ms hop): a long watchdog.
        let slow = running(20);
        assert!(slow.watchdog > cfg.watchdog(2000.0));
        // The same architecture again (a fine-tuned file): the same watchdog.
        assert_eq!(cfg.watchdog_for(2000.0, engine_time_after_reload(&slow, slow.ops)), slow.watchdog);
        // A narrower model (a quarter of the convolutions' work): its time per window falls
        // with its FLOPs, and so does the watchdog, to the keeping-up two hops + 5 ms.
        let mut narrower = emg_cnn::ModelSpec::table1();
        for l in &mut narrower.layers {
            if let emg_cnn::Layer::Conv1d { filters, .. } = l {
                *filters = 128;
            }
        }
        let t = engine_time_after_reload(&slow, ops(&narrower));
        assert!(t < Duration::from_millis(3), "{t:?}");
        assert_eq!(cfg.watchdog_for(2000.0, t), cfg.watchdog(2000.0));
        // A model on a fast engine that grows fourfold now needs the longer watchdog.
        let fast = running(2);
        let mut wider = emg_cnn::ModelSpec::table1();
        for l in &mut wider.layers {
            if let emg_cnn::Layer::Conv1d { filters, .. } = l {
                *filters = 1024;
            }
        }
        assert!(cfg.watchdog_for(2000.0, engine_time_after_reload(&fast, ops(&wider))) > fast.watchdog);
    }
}
