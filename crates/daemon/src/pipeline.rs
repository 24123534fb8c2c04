//! The pipeline: the service claim, every stage spawned and supervised, the hand opened only
//! after every port exists, and the run to its end.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context;
use iceoryx2::prelude::*;

use crate::fingerprint::file_fingerprint;
use crate::ipc::{self, Open};
use crate::os::sd_notify;
use crate::reload::{reload_loop, Running};
use crate::{config, decide, emg_source, hal, hop, hop_adapt, model, monitor, os, payload, recording, shm, stage};
use emg_io::Source as _;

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
    /// Make the engine slower for a span (after its start-up timing).
    pub slow_engine: Option<stage::SlowEngine>,
}

/// Everything the daemon created for its instance, held for as long as it runs: while it
/// exists no other daemon can start on the same instance.
struct Claim<S: Service> {
    _pubsub: Vec<Box<dyn std::any::Any>>,
    _events: Vec<ipc::EventFactory<S>>,
}

fn claim<S: Service + 'static>(node: &Node<S>, instance: &str) -> anyhow::Result<Claim<S>> {
    use crate::topic::*;
    fn one<S: Service + 'static, T: Topic>(node: &Node<S>, inst: &str) -> anyhow::Result<Box<dyn std::any::Any>> {
        Ok(Box::new(ipc::create_topic::<S, T>(node, inst)?))
    }
    fn ready<S: Service, T: Topic>(node: &Node<S>, inst: &str) -> anyhow::Result<ipc::EventFactory<S>> {
        ipc::topic_ready::<S, T>(node, inst, Open::Create)
    }
    let pubsub = vec![
        one::<S, Raw>(node, instance)?,
        one::<S, Predictions>(node, instance)?,
        one::<S, Votes>(node, instance)?,
        one::<S, Commands>(node, instance)?,
        one::<S, HandStates>(node, instance)?,
        one::<S, HealthReports>(node, instance)?,
        one::<S, Controls>(node, instance)?,
    ];
    let events = vec![ready::<S, Raw>(node, instance)?, ready::<S, Predictions>(node, instance)?, ready::<S, Commands>(node, instance)?];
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
    // The hop: `"auto"` is chosen here from the engine's time on this CPU; from here on the
    // configuration (stages, view, recording) carries the hop in force.
    let mut engine_timing = classifier.timing(hop::TIMED_WINDOWS);
    if let Some(median) = opts.slow_engine.and_then(|s| s.start_median) {
        engine_timing.median = median;
    }
    let hop_choice = hop::HopChoice::new(cfg.window.hop, engine_timing, desc.sample_rate_hz);
    classifier.set_hop(hop_choice.samples);
    if let Some(slow) = opts.slow_engine {
        classifier.wrap_engine(|e| Box::new(stage::fault::Slowed::new(e, slow)));
    }
    let cfg = &{
        let mut c = cfg.clone();
        c.window.hop = hop::Hop::Samples(hop_choice.samples);
        c
    };
    log::info!("{}", hop_choice.describe(cfg.voter.fifo));
    cfg.validate_for_rate(desc.sample_rate_hz, "<configuration>").map_err(|e| match hop_choice.chosen_from {
        Some(_) => anyhow::anyhow!("{e}; window.hop = \"auto\" chose {:.1} ms on this CPU: set the hop (window.hop or --hop) or a longer safety.watchdog_ms", hop_choice.ms()),
        None => e.into(),
    })?;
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
        Some(stage::lsl_out::Outlets::open(cfg, lsl, &desc.class_names, desc.sample_rate_hz, lsl_source.as_ref().map(|(c, _)| Arc::clone(c)), hop_choice.chosen_from.is_some())?)
    };
    let outlet_counts = outlets.as_ref().map(|o| (Arc::clone(&o.pushed), Arc::clone(&o.refused)));
    // Locked once the source (a session file is read whole) and the outlets are open: under
    // MCL_FUTURE an allocation the kernel cannot lock would abort the process, and those are
    // sized by what the files hold.
    let memory_lock = layout.lock_memory();
    let hop = cfg.hop(desc.sample_rate_hz);
    // Where the engine cannot keep up with the hop, the automatic watchdog follows the gaps
    // between commands that this CPU gives, instead of flapping the hand (Config::watchdog_for).
    let engine_time = engine_timing.median;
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
            let (instance, settings, counters, trust, layout, gate) =
                (cfg.ipc.instance.clone(), stage::HandSettings::of(cfg), Arc::clone(&counters), Arc::clone(&trust), Arc::clone(&layout), Arc::clone(&gate));
            handles.push(spawn_stage("hand", &sup, move |stop| {
                layout.apply(os::Role::Hand);
                let mut hand = None;
                let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| stage::hand_stage::<S, _>(&instance, settings, watchdog, hop, stop, &gate, &counters, &trust, &hand_rx, &mut hand)));
                if let (false, Some(hand)) = (matches!(r, Ok(Ok(()))), hand.as_mut()) {
                    // The supervisor is gone with the failed stage: the safe output, directly.
                    stage::force_safe(settings.safe_state, hand);
                }
                match r {
                    Ok(r) => r,
                    Err(p) => std::panic::resume_unwind(p),
                }
            })?);
        }
        {
            let (instance, counters, trust, layout, gate) = (cfg.ipc.instance.clone(), Arc::clone(&counters), Arc::clone(&trust), Arc::clone(&layout), Arc::clone(&gate));
            handles.push(spawn_stage("decision", &sup, move |stop| {
                layout.apply(os::Role::Decision);
                stage::decision_stage::<S>(&instance, decision, stop, &gate, &counters, &trust)
            })?);
        }
        {
            // "auto" goes on choosing while running, with two hops and 5 ms under the watchdog:
            // a set one, or the automatic one's bound (a stalled pipeline must not leave the hand
            // on a stale command for seconds); never below the hop chosen at start.
            let governor = hop_choice.chosen_from.map(|_| {
                let rate = desc.sample_rate_hz;
                let watchdog_ms = if cfg.safety.watchdog_ms > 0.0 { cfg.safety.watchdog_ms } else { config::Config::AUTO_WATCHDOG_MAX_MS };
                let largest = ((watchdog_ms - 5.0) / 2000.0 * rate).floor().max(0.0) as usize;
                hop_adapt::HopGovernor::new(hop_choice.samples, rate, largest, Duration::ZERO, stage::deadlines::Totals::default())
            });
            let (instance, counters, trust, fault, layout, gate) = (cfg.ipc.instance.clone(), Arc::clone(&counters), Arc::clone(&trust), opts.fault, Arc::clone(&layout), Arc::clone(&gate));
            handles.push(spawn_stage("inference", &sup, move |stop| {
                layout.apply(os::Role::Inference);
                stage::inference_stage::<S>(&instance, governor, classifier, stop, &gate, &counters, &trust, &reload_rx, fault)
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
            let (instance, trust, layout, gate) = (cfg.ipc.instance.clone(), Arc::clone(&trust), Arc::clone(&layout), Arc::clone(&gate));
            handles.push(spawn_stage("lsl-outlet", &sup, move |stop| {
                layout.apply(os::Role::Observer);
                stage::lsl_out::lsl_outlet_stage::<S>(&instance, outlets, stop, &gate, &trust)
            })?);
        }
        {
            let (instance, counters, trust, layout, gate) = (cfg.ipc.instance.clone(), Arc::clone(&counters), Arc::clone(&trust), Arc::clone(&layout), Arc::clone(&gate));
            // An injected source fault wraps the real source; the source loop itself has no test code.
            let mut source: Box<dyn emg_io::Source<Error = emg_source::ReadError> + Send> = match opts.fault {
                Some(f) if f.kind != payload::FaultKind::StageStall => Box::new(stage::fault::Faulty::new(source, f)),
                _ => Box::new(source),
            };
            handles.push(spawn_stage("source", &sup, move |stop| {
                layout.apply(os::Role::Source);
                stage::source_stage::<S>(&instance, stop, &gate, &counters, &trust, &mut *source)?;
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
        ("hop_choice".to_string(), hop_choice.describe(cfg.voter.fifo)),
        ("hop_view".to_string(), hop_choice.view_line(cfg.voter.fifo)),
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
