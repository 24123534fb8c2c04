//! The pipeline's threads, generic over the iceoryx2 service type `S`.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use emg_cnn::Model;
use hand_hal::safety::{Limiter, LimiterConfig, SafeReason, SafeState, Supervisor};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use crate::config::Config;
use crate::decide::{Classified, Classifier, Decision};
use crate::emg_source::LiveSource;
use crate::hal::DaemonHand;
use crate::now_ns;
use crate::payload::*;

/// Service name `emg_hand/<instance>/<leaf>`.
pub fn service_name(instance: &str, leaf: &str) -> anyhow::Result<ServiceName> {
    let name = format!("emg_hand/{instance}/{leaf}");
    ServiceName::new(&name).map_err(|e| anyhow::anyhow!("service name {name}: {e:?}"))
}

/// Opens (or creates) a service with the daemon's settings: room for 4 publishers and 8
/// subscribers (recorders, monitors), a small buffer per subscriber.
pub fn open<S: Service, T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<S>,
    instance: &str,
    leaf: &str,
    buffer: usize,
) -> anyhow::Result<PortFactory<S, T, ()>> {
    node.service_builder(&service_name(instance, leaf)?)
        .publish_subscribe::<T>()
        .max_publishers(4)
        .max_subscribers(8)
        .subscriber_max_buffer_size(buffer)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| anyhow::anyhow!("service emg_hand/{instance}/{leaf}: {e:?}"))
}

/// The wake-up event paired with a data service, `emg_hand/<instance>/<leaf>_ready`: publishers
/// notify it after sending, so that a stage blocks until it has input instead of polling (a
/// polling thread wakes thousands of times a second and takes a core from the engine's workers).
pub fn open_event<S: Service>(node: &Node<S>, instance: &str, leaf: &str) -> anyhow::Result<EventFactory<S>> {
    node.service_builder(&service_name(instance, &format!("{leaf}_ready"))?)
        .event()
        .max_notifiers(4)
        .max_listeners(8)
        .open_or_create()
        .map_err(|e| anyhow::anyhow!("event service emg_hand/{instance}/{leaf}_ready: {e:?}"))
}

type EventFactory<S> = iceoryx2::service::port_factory::event::PortFactory<S>;

fn notifier<S: Service>(f: &EventFactory<S>) -> anyhow::Result<Notifier<S>> {
    f.notifier_builder().create().map_err(|e| anyhow::anyhow!("notifier: {e:?}"))
}

fn listener<S: Service>(f: &EventFactory<S>) -> anyhow::Result<Listener<S>> {
    f.listener_builder().create().map_err(|e| anyhow::anyhow!("listener: {e:?}"))
}

/// Blocks until the paired publisher notifies or `timeout` passes.
fn wait<S: Service>(l: &Listener<S>, timeout: Duration) -> anyhow::Result<()> {
    l.timed_wait(|_| {}, timeout).map_err(|e| anyhow::anyhow!("wait: {e:?}"))?;
    Ok(())
}

fn notify<S: Service>(n: &Notifier<S>) -> anyhow::Result<()> {
    n.notify().map_err(|e| anyhow::anyhow!("notify: {e:?}"))?;
    Ok(())
}

/// How long a stage waiting for input blocks before it looks at its stop flag again.
const IDLE_WAIT: Duration = Duration::from_millis(20);

fn publisher<S: Service, T: std::fmt::Debug + ZeroCopySend + 'static>(f: &PortFactory<S, T, ()>) -> anyhow::Result<Publisher<S, T, ()>> {
    f.publisher_builder().create().map_err(|e| anyhow::anyhow!("publisher: {e:?}"))
}

fn subscriber<S: Service, T: std::fmt::Debug + ZeroCopySend + 'static>(f: &PortFactory<S, T, ()>, buffer: usize) -> anyhow::Result<Subscriber<S, T, ()>> {
    f.subscriber_builder().buffer_size(buffer).create().map_err(|e| anyhow::anyhow!("subscriber: {e:?}"))
}

/// Samples loaned from iceoryx2 by all stages. iceoryx2 0.10's `loan_uninit` makes one heap
/// allocation per sample (its per-sample shared state; measured: 100 loans, 100 allocations,
/// for both `local` and `ipc` services); `tests/steady_state_alloc.rs` checks that the stages
/// add nothing beyond that.
pub static LOANS: AtomicU64 = AtomicU64::new(0);

fn send<S: Service, T: std::fmt::Debug + ZeroCopySend + 'static>(p: &Publisher<S, T, ()>, v: T) -> anyhow::Result<()> {
    LOANS.fetch_add(1, Ordering::Relaxed);
    let s = p.loan_uninit().map_err(|e| anyhow::anyhow!("loan: {e:?}"))?;
    s.write_payload(v).send().map_err(|e| anyhow::anyhow!("send: {e:?}"))?;
    Ok(())
}

/// Counters shared with the monitor (read off the hot path).
#[derive(Debug, Default)]
pub struct Counters {
    /// Windows classified.
    pub windows: AtomicU64,
    /// Windows skipped because a newer one was already due (inference fell behind).
    pub dropped_windows: AtomicU64,
    /// Raw chunks missing (sequence gaps).
    pub dropped_chunks: AtomicU64,
    /// Last inference time, ns.
    pub infer_ns: AtomicU64,
    /// Model reloads swapped in.
    pub reloads: AtomicU64,
    /// Model reloads refused (bad file).
    pub reload_failures: AtomicU64,
    /// When the source stage last published samples (monotonic ns), for stall detection.
    pub source_ns: AtomicU64,
    /// When the inference stage last finished a window.
    pub inference_ns: AtomicU64,
    /// When the decision stage last published a command.
    pub decision_ns: AtomicU64,
}

/// Simulated subject -> `raw`, until `stop`.
/// The source (simulator or EMG board) -> `raw`, until `stop`. A read error is published on
/// `health` (once, until reads succeed again) and reading goes on.
pub fn source_stage<S: Service>(cfg: &Config, stop: &AtomicBool, counters: &Counters, fault: Option<InjectedFault>, mut src: LiveSource) -> anyhow::Result<()> {
    let node = NodeBuilder::new().create::<S>().map_err(|e| anyhow::anyhow!("node: {e:?}"))?;
    let raw = publisher(&open::<S, RawFrames>(&node, &cfg.ipc.instance, "raw", 64)?)?;
    let raw_ready = notifier(&open_event(&node, &cfg.ipc.instance, "raw")?)?;
    let health = publisher(&open::<S, Health>(&node, &cfg.ipc.instance, "health", 16)?)?;
    let channels = src.info().channels;
    let rate = src.info().sample_rate_hz;
    if channels > MAX_CHANNELS {
        anyhow::bail!("{channels} channels, the raw payload holds {MAX_CHANNELS}");
    }
    let mut buf = vec![0.0f32; CHUNK_FRAMES * channels];
    let mut labels = vec![None; CHUNK_FRAMES];
    let mut failing = false;
    crate::mark_stage_thread();
    let mut stream_s = 0.0f64;
    while !stop.load(Ordering::Relaxed) {
        if let Some(f) = fault.filter(|f| f.kind == FaultKind::SourceError && stream_s >= f.from_s && stream_s < f.to_s) {
            if !src.inject_bus_error() {
                anyhow::bail!("fault injection: {:?} needs the simulated EMG bus (source.i2c.bus = \"sim\")", f.kind);
            }
            // Let the stream's clock run on through the outage, as a real converter's does.
            stream_s += CHUNK_FRAMES as f64 / rate;
        }
        let chunk = match src.read(&mut buf, &mut labels) {
            Ok(Some(c)) => c,
            Ok(None) => break,
            Err(e) => {
                if !failing {
                    failing = true;
                    eprintln!("source: {e}");
                    send(&health, Health::event(Stage::Source, FaultKind::SourceError, -1, None))?;
                }
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
        };
        stream_s = (chunk.first_seq + chunk.frames as u64) as f64 / rate;
        if failing {
            failing = false;
            send(&health, Health::event(Stage::Source, FaultKind::None, -1, None))?;
        }
        if let Some(f) = fault {
            let t = chunk.first_seq as f64 / rate;
            if t >= f.from_s && t < f.to_s {
                match f.kind {
                    FaultKind::SourceStall => continue,
                    FaultKind::FlatLine => buf.iter_mut().skip(f.channel).step_by(channels).for_each(|v| *v = 0.0),
                    FaultKind::Saturation => buf.iter_mut().skip(f.channel).step_by(channels).for_each(|v| *v = 5.0),
                    FaultKind::NotANumber => buf[f.channel] = f32::NAN,
                    _ => {}
                }
            }
        }
        let mut p = RawFrames {
            seq: chunk.first_seq,
            stream_ns: chunk.timestamp_ns,
            published_ns: 0,
            frames: chunk.frames as u32,
            channels: channels as u32,
            data: [0.0; CHUNK_FRAMES * MAX_CHANNELS],
            labels: [-1; CHUNK_FRAMES],
        };
        p.data[..chunk.frames * channels].copy_from_slice(&buf[..chunk.frames * channels]);
        for (d, l) in p.labels.iter_mut().zip(&labels[..chunk.frames]) {
            *d = l.map_or(-1, i16::from);
        }
        p.published_ns = now_ns();
        send(&raw, p)?;
        notify(&raw_ready)?;
        counters.source_ns.store(p.published_ns, Ordering::Relaxed);
    }
    Ok(())
}

/// A fault injected into the source (for tests and demonstrations).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InjectedFault {
    /// What.
    pub kind: FaultKind,
    /// Channel.
    pub channel: usize,
    /// From, seconds of stream time.
    pub from_s: f64,
    /// To.
    pub to_s: f64,
}

/// `raw` -> windowing, signal checks, CNN -> `prediction` (or a fault on `command`); metrics on
/// `health` once a second. An injected [`FaultKind::StageStall`] freezes this stage once.
pub fn inference_stage<S: Service>(
    cfg: &Config,
    model: Arc<Model>,
    stop: &AtomicBool,
    counters: &Counters,
    reload: &std::sync::mpsc::Receiver<emg_cnn::Session>,
    fault: Option<InjectedFault>,
) -> anyhow::Result<()> {
    let node = NodeBuilder::new().create::<S>().map_err(|e| anyhow::anyhow!("node: {e:?}"))?;
    let inst = &cfg.ipc.instance;
    let raw = subscriber(&open::<S, RawFrames>(&node, inst, "raw", 64)?, 64)?;
    let raw_ready = listener(&open_event(&node, inst, "raw")?)?;
    let pred = publisher(&open::<S, Prediction>(&node, inst, "prediction", 16)?)?;
    let pred_ready = notifier(&open_event(&node, inst, "prediction")?)?;
    let cmd = publisher(&open::<S, Command>(&node, inst, "command", 16)?)?;
    let cmd_ready = notifier(&open_event(&node, inst, "command")?)?;
    let health = publisher(&open::<S, Health>(&node, inst, "health", 16)?)?;
    let classes = model.num_classes();
    let rate = model.spec().sample_rate_hz;
    let mut clf = Classifier::new(cfg, model)?;
    let c = clf.channels();
    let mut next_seq: Option<u64> = None;
    let mut fault_active: Option<(FaultKind, usize)> = None;
    let mut stall = fault.filter(|f| f.kind == FaultKind::StageStall);
    let mut last_metrics = now_ns();
    let metrics = |fault_active: Option<(FaultKind, usize)>| {
        let mut h = Health::event(Stage::Inference, fault_active.map_or(FaultKind::None, |f| f.0), fault_active.map_or(-1, |f| f.1 as i32), None);
        h.windows = counters.windows.load(Ordering::Relaxed);
        h.dropped_windows = counters.dropped_windows.load(Ordering::Relaxed);
        h.dropped_chunks = counters.dropped_chunks.load(Ordering::Relaxed);
        h.infer_us = counters.infer_ns.load(Ordering::Relaxed) as f32 / 1000.0;
        h
    };
    crate::mark_stage_thread();
    while !stop.load(Ordering::Relaxed) {
        if let Ok(session) = reload.try_recv() {
            clf.set_session(session); // between two windows: none is dropped
        }
        if now_ns() - last_metrics >= 1_000_000_000 {
            last_metrics = now_ns();
            send(&health, metrics(fault_active))?;
        }
        let mut due: Option<(u64, u64, i32)> = None; // (window seq, ingest ns, truth)
        let mut got = false;
        while let Some(s) = raw.receive().map_err(|e| anyhow::anyhow!("receive raw: {e:?}"))? {
            got = true;
            let r = *s;
            if let Some(f) = stall.filter(|f| r.seq as f64 / rate >= f.from_s) {
                stall = None;
                std::thread::sleep(Duration::from_secs_f64(f.to_s - f.from_s));
            }
            if next_seq.is_some_and(|n| r.seq != n) {
                counters.dropped_chunks.fetch_add(1, Ordering::Relaxed);
                clf.reset();
            }
            next_seq = Some(r.seq + r.frames as u64);
            for i in 0..r.frames as usize {
                if let Some(wseq) = clf.push(r.seq + i as u64, &r.data[i * c..(i + 1) * c])? {
                    if due.is_some() {
                        counters.dropped_windows.fetch_add(1, Ordering::Relaxed);
                    }
                    due = Some((wseq, r.published_ns, r.labels[i] as i32));
                }
            }
        }
        let Some((wseq, ingest_ns, truth)) = due else {
            if !got {
                wait(&raw_ready, IDLE_WAIT)?;
            }
            continue;
        };
        let t0 = now_ns();
        match clf.classify() {
            Classified::Ok { class } => {
                let t1 = now_ns();
                counters.infer_ns.store(t1 - t0, Ordering::Relaxed);
                counters.windows.fetch_add(1, Ordering::Relaxed);
                counters.inference_ns.store(t1, Ordering::Relaxed);
                if fault_active.is_some() {
                    fault_active = None;
                    send(&health, metrics(None))?;
                }
                let mut p = Prediction { window_seq: wseq, stream_ns: 0, ingest_ns, published_ns: 0, class: class as u32, classes: classes as u32, truth, probabilities: [0.0; MAX_CLASSES] };
                p.probabilities[..classes].copy_from_slice(clf.probabilities());
                p.published_ns = now_ns();
                send(&pred, p)?;
                notify(&pred_ready)?;
            }
            Classified::Fault { kind, channel } => {
                counters.inference_ns.store(now_ns(), Ordering::Relaxed);
                send(&cmd, Command { window_seq: wseq, ingest_ns, published_ns: now_ns(), fingers: [0.0; 5], fault: kind as u32 })?;
                notify(&pred_ready)?; // the decision stage empties its FIFO now
                notify(&cmd_ready)?;
                if fault_active != Some((kind, channel)) {
                    fault_active = Some((kind, channel));
                    send(&health, metrics(fault_active))?;
                }
            }
        }
    }
    Ok(())
}

/// `prediction` -> voter, look-up table -> `vote`, `command`.
pub fn decision_stage<S: Service>(cfg: &Config, classes: usize, stop: &AtomicBool, counters: &Counters) -> anyhow::Result<()> {
    let node = NodeBuilder::new().create::<S>().map_err(|e| anyhow::anyhow!("node: {e:?}"))?;
    let inst = &cfg.ipc.instance;
    let pred = subscriber(&open::<S, Prediction>(&node, inst, "prediction", 16)?, 16)?;
    let pred_ready = listener(&open_event(&node, inst, "prediction")?)?;
    let vote = publisher(&open::<S, Vote>(&node, inst, "vote", 16)?)?;
    let cmd = publisher(&open::<S, Command>(&node, inst, "command", 16)?)?;
    let cmd_ready = notifier(&open_event(&node, inst, "command")?)?;
    let cmd_sub = subscriber(&open::<S, Command>(&node, inst, "command", 16)?, 16)?;
    let mut d = Decision::new(cfg, classes)?;
    crate::mark_stage_thread();
    while !stop.load(Ordering::Relaxed) {
        // A fault command from the inference stage empties the FIFO.
        while let Some(c) = cmd_sub.receive().map_err(|e| anyhow::anyhow!("receive command: {e:?}"))? {
            if c.fault != 0 {
                d.reset();
            }
        }
        let Some(s) = pred.receive().map_err(|e| anyhow::anyhow!("receive prediction: {e:?}"))? else {
            wait(&pred_ready, IDLE_WAIT)?;
            continue;
        };
        let p = *s;
        let (v, fingers) = d.decide(&p.probabilities[..p.classes as usize])?;
        send(&vote, Vote { window_seq: p.window_seq, stream_ns: p.stream_ns, ingest_ns: p.ingest_ns, class: v.class as u32, majority: u32::from(v.source == aggregator::VoteSource::Majority), truth: p.truth, _pad: 0 })?;
        let t = now_ns();
        send(&cmd, Command { window_seq: p.window_seq, ingest_ns: p.ingest_ns, published_ns: t, fingers, fault: 0 })?;
        notify(&cmd_ready)?;
        counters.decision_ns.store(t, Ordering::Relaxed);
    }
    Ok(())
}

/// Which stage stopped producing, judged from the progress stamps: the first one (upstream
/// first) whose last output is older than `watchdog_ns`.
pub fn stalled_stage(counters: &Counters, now: u64, watchdog_ns: u64) -> (FaultKind, Stage) {
    let stale = |a: &AtomicU64| now.saturating_sub(a.load(Ordering::Relaxed)) > watchdog_ns;
    if stale(&counters.source_ns) {
        (FaultKind::SourceStall, Stage::Source)
    } else if stale(&counters.inference_ns) {
        (FaultKind::StageStall, Stage::Inference)
    } else {
        (FaultKind::StageStall, Stage::Decision)
    }
}

/// `command` -> limiter, safe state, watchdog -> the hand -> `hand`. A watchdog trip (no command
/// in time) or a hand error is published on `health`, naming the stalled stage.
pub fn hand_stage<S: Service>(cfg: &Config, stop: &AtomicBool, counters: &Counters, mut hand: DaemonHand) -> anyhow::Result<()> {
    let node = NodeBuilder::new().create::<S>().map_err(|e| anyhow::anyhow!("node: {e:?}"))?;
    let inst = &cfg.ipc.instance;
    let cmd = subscriber(&open::<S, Command>(&node, inst, "command", 16)?, 16)?;
    let cmd_ready = listener(&open_event(&node, inst, "command")?)?;
    let state = publisher(&open::<S, HandState>(&node, inst, "hand", 16)?)?;
    let health = publisher(&open::<S, Health>(&node, inst, "health", 16)?)?;
    let limiter = Limiter::new(LimiterConfig { max_rate: cfg.limiter.max_rate, max_accel: cfg.limiter.max_accel }, [0.0; 5])?;
    let safe = if cfg.safety.safe_state == "hold" { SafeState::Hold } else { SafeState::Relax };
    let start = now_ns();
    let watchdog_ns = cfg.watchdog().as_nanos() as u64;
    let mut sup = Supervisor::new(limiter, safe, cfg.watchdog());
    let mut positions = [0.0f32; 5];
    let mut last_ingest = 0u64;
    let (mut pending, mut command_ns, mut applied_ns) = (None::<(u64, u64)>, 0u64, 0u64);
    let mut errors = 0u32;
    let mut hand_fault = false;
    let mut stall_reported = false;
    let period = Duration::from_secs_f64(cfg.hal.period_ms / 1000.0);
    let mut next_tick = now_ns();
    let mut last_advance = now_ns();
    crate::mark_stage_thread();
    while !stop.load(Ordering::Relaxed) {
        // Sleep until the next control period, or until a command arrives.
        let t = now_ns();
        if t < next_tick {
            wait(&cmd_ready, Duration::from_nanos(next_tick - t))?;
        }
        let t = now_ns();
        let on_tick = t >= next_tick;
        if on_tick {
            next_tick = (next_tick + period.as_nanos() as u64).max(t);
        }
        let now = Duration::from_nanos(t - start);
        while let Some(c) = cmd.receive().map_err(|e| anyhow::anyhow!("receive command: {e:?}"))? {
            if c.fault != 0 {
                sup.fault(now);
            } else if sup.command(c.fingers, now).is_ok() {
                pending = Some((c.ingest_ns, c.published_ns));
            }
        }
        let out = sup.tick(now);
        let watchdog = sup.safe() == Some(SafeReason::Watchdog);
        if watchdog && !stall_reported {
            stall_reported = true;
            let (kind, stage) = stalled_stage(counters, now_ns(), watchdog_ns);
            send(&health, Health::event(Stage::Hand, kind, -1, Some(stage)))?;
        } else if !watchdog && stall_reported {
            stall_reported = false;
            send(&health, Health::event(Stage::Hand, FaultKind::None, -1, None))?;
        }
        if hand.set_command(&out).is_ok() && hand.read_positions(&mut positions).is_ok() {
            if let Some((ingest, published)) = pending.take() {
                (last_ingest, command_ns, applied_ns) = (ingest, published, now_ns());
            }
            if hand_fault {
                hand_fault = false;
                send(&health, Health::event(Stage::Hand, FaultKind::None, -1, None))?;
            }
        } else {
            errors = errors.saturating_add(1);
            sup.fault(now);
            if !hand_fault {
                hand_fault = true;
                send(&health, Health::event(Stage::Hand, FaultKind::Hand, -1, None))?;
            }
        }
        hand.advance(Duration::from_nanos(t - last_advance));
        last_advance = t;
        if on_tick {
            let safe = match sup.safe() {
                None => 0,
                Some(SafeReason::Watchdog) => 1,
                Some(SafeReason::Fault) => 2,
                Some(SafeReason::Startup) => 3,
            };
            send(&state, HandState { time_ns: t, ingest_ns: last_ingest, command_ns, applied_ns, output: out, positions, safe, hand_errors: errors })?;
        }
    }
    Ok(())
}
