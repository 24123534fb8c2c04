//! The pipeline's threads, generic over the iceoryx2 service type `S`.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use hand_hal::safety::{Limiter, LimiterConfig, SafeReason, SafeState, Supervisor};
use iceoryx2::prelude::*;

use crate::config::Config;
use crate::decide::{Classified, Classifier, Decision};
use crate::emg_source::LiveSource;
use crate::hal::DaemonHand;
use crate::ipc::{listener, notifier, notify, open, open_event, publisher, send, subscriber, wait, Inbox, Open, Received, Trust};
pub use crate::ipc::LOANS;
use crate::now_ns;
use crate::payload::*;

/// How long a stage waiting for input blocks before it looks at its stop flag again.
const IDLE_WAIT: Duration = Duration::from_millis(20);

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
    /// Set by the hand stage once the hand is in its safe state after `stop`.
    pub stopped_safe: AtomicBool,
}

/// Simulated subject -> `raw`, until `stop`.
/// The source (simulator or EMG board) -> `raw`, until `stop`. A read error is published on
/// `health` (once, until reads succeed again) and reading goes on.
pub fn source_stage<S: Service>(cfg: &Config, stop: &AtomicBool, counters: &Counters, trust: &Trust, fault: Option<InjectedFault>, mut src: LiveSource) -> anyhow::Result<()> {
    let node = crate::ipc::node::<S>()?;
    let raw = publisher(&open::<S, RawFrames>(&node, &cfg.ipc.instance, "raw", 64, Open::Existing)?)?;
    let _ = trust.raw.set(raw.id());
    let raw_ready = notifier(&open_event(&node, &cfg.ipc.instance, "raw", Open::Existing)?)?;
    let health = publisher(&open::<S, Health>(&node, &cfg.ipc.instance, "health", 16, Open::Existing)?)?;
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
            sample_rate_hz: rate,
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

/// `raw` -> windowing, signal checks, CNN -> `prediction` (a classified window, or the signal
/// fault that kept it from being classified); metrics on `health` once a second. Only chunks of
/// this daemon's source stage are read ([`Trust`]); a malformed one is counted and handled as a
/// gap. An injected [`FaultKind::StageStall`] freezes this stage once.
#[allow(clippy::too_many_arguments)]
pub fn inference_stage<S: Service>(
    cfg: &Config,
    mut clf: Classifier,
    stop: &AtomicBool,
    counters: &Counters,
    trust: &Trust,
    reload: &std::sync::mpsc::Receiver<emg_cnn::Session>,
    fault: Option<InjectedFault>,
) -> anyhow::Result<()> {
    let node = crate::ipc::node::<S>()?;
    let inst = &cfg.ipc.instance;
    let raw = Inbox::new(subscriber(&open::<S, RawFrames>(&node, inst, "raw", 64, Open::Existing)?, 64)?, &trust.raw, trust);
    let raw_ready = listener(&open_event(&node, inst, "raw", Open::Existing)?)?;
    let pred = publisher(&open::<S, Prediction>(&node, inst, "prediction", 16, Open::Existing)?)?;
    let _ = trust.prediction.set(pred.id());
    let pred_ready = notifier(&open_event(&node, inst, "prediction", Open::Existing)?)?;
    let health = publisher(&open::<S, Health>(&node, inst, "health", 16, Open::Existing)?)?;
    let classes = clf.classes();
    let rate = clf.sample_rate_hz();
    let frame_ns = 1e9 / rate;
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
        h.rejected = trust.rejected();
        h.foreign_publisher = trust.last_foreign.load(Ordering::Relaxed);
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
        let mut due: Option<(u64, u64, u64, i32)> = None; // (window seq, stream ns, ingest ns, truth)
        let mut got = false;
        while let Some(received) = raw.receive(|r| r.check(c, rate))? {
            got = true;
            let r = match received {
                Received::Valid(r) => r,
                Received::Invalid(_) => {
                    // Never bridged: what follows is treated as after a gap.
                    clf.reset();
                    next_seq = None;
                    due = None;
                    continue;
                }
            };
            if next_seq.is_some_and(|n| r.seq < n) {
                trust.invalid.fetch_add(1, Ordering::Relaxed); // a chunk from the past
                continue;
            }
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
                    let stream_ns = r.stream_ns.saturating_add((i as f64 * frame_ns) as u64);
                    due = Some((wseq, stream_ns, r.published_ns, r.labels[i] as i32));
                }
            }
        }
        let Some((wseq, stream_ns, ingest_ns, truth)) = due else {
            if !got {
                wait(&raw_ready, IDLE_WAIT)?;
            }
            continue;
        };
        let t0 = now_ns();
        let mut p = Prediction { window_seq: wseq, stream_ns, ingest_ns, published_ns: 0, class: 0, classes: classes as u32, truth, fault: 0, fault_channel: -1, probabilities: [0.0; MAX_CLASSES] };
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
                p.class = class as u32;
                p.probabilities[..classes].copy_from_slice(clf.probabilities());
            }
            Classified::Fault { kind, channel } => {
                counters.inference_ns.store(now_ns(), Ordering::Relaxed);
                (p.fault, p.fault_channel) = (kind as u32, channel as i32);
                if fault_active != Some((kind, channel)) {
                    fault_active = Some((kind, channel));
                    send(&health, metrics(fault_active))?;
                }
            }
        }
        p.published_ns = now_ns();
        send(&pred, p)?;
        notify(&pred_ready)?;
    }
    Ok(())
}

/// `prediction` -> voter, look-up table -> `vote`, `command`; a signal fault in a prediction
/// empties the FIFO and commands the safe state. Only the inference stage's predictions are
/// read ([`Trust`]); a malformed one is counted and treated as a fault.
pub fn decision_stage<S: Service>(cfg: &Config, mut d: Decision, stop: &AtomicBool, counters: &Counters, trust: &Trust) -> anyhow::Result<()> {
    let node = crate::ipc::node::<S>()?;
    let inst = &cfg.ipc.instance;
    let classes = d.classes();
    let pred = Inbox::new(subscriber(&open::<S, Prediction>(&node, inst, "prediction", 16, Open::Existing)?, 16)?, &trust.prediction, trust);
    let pred_ready = listener(&open_event(&node, inst, "prediction", Open::Existing)?)?;
    let vote = publisher(&open::<S, Vote>(&node, inst, "vote", 16, Open::Existing)?)?;
    let cmd = publisher(&open::<S, Command>(&node, inst, "command", 16, Open::Existing)?)?;
    let _ = trust.command.set(cmd.id());
    let cmd_ready = notifier(&open_event(&node, inst, "command", Open::Existing)?)?;
    let mut last_window: Option<u64> = None;
    crate::mark_stage_thread();
    while !stop.load(Ordering::Relaxed) {
        let Some(received) = pred.receive(|p| p.check(classes))? else {
            wait(&pred_ready, IDLE_WAIT)?;
            continue;
        };
        let t = now_ns();
        let p = match received {
            Received::Valid(p) if last_window.is_none_or(|l| p.window_seq > l) => p,
            // Malformed, or a window from the past: not a decision anyone can trust.
            _ => {
                d.reset();
                send(&cmd, Command { window_seq: last_window.unwrap_or(0), ingest_ns: t, published_ns: t, stream_ns: 0, fingers: [0.0; 5], fault: FaultKind::StageStall as u32 })?;
                notify(&cmd_ready)?;
                continue;
            }
        };
        last_window = Some(p.window_seq);
        if p.fault != 0 {
            // The FIFO must not carry windows from before the fault.
            d.reset();
            send(&cmd, Command { window_seq: p.window_seq, ingest_ns: p.ingest_ns, published_ns: t, stream_ns: p.stream_ns, fingers: [0.0; 5], fault: p.fault })?;
            notify(&cmd_ready)?;
            counters.decision_ns.store(t, Ordering::Relaxed);
            continue;
        }
        let (v, fingers) = d.decide(&p.probabilities[..classes])?;
        send(&vote, Vote { window_seq: p.window_seq, stream_ns: p.stream_ns, ingest_ns: p.ingest_ns, class: v.class as u32, majority: u32::from(v.source == aggregator::VoteSource::Majority), truth: p.truth, _pad: 0 })?;
        let t = now_ns();
        send(&cmd, Command { window_seq: p.window_seq, ingest_ns: p.ingest_ns, published_ns: t, stream_ns: p.stream_ns, fingers, fault: 0 })?;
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

/// The longest the hand stage spends bringing the hand to its safe state when the daemon stops
/// (the limiter's rate; at the default 4 per second a fully closed finger relaxes in 0.25 s).
pub const SHUTDOWN_RAMP: Duration = Duration::from_secs(2);

/// The configured safe state.
pub fn safe_state(cfg: &Config) -> SafeState {
    cfg.safety.safe_state.hal()
}

/// The hand's safe state written directly, without the limiter: what is left to do when the
/// hand stage itself failed (a panic or an error) and its supervisor is gone.
pub fn force_safe(cfg: &Config, hand: &mut DaemonHand) {
    if safe_state(cfg) == SafeState::Relax {
        let _ = hand.set_command(&[0.0; 5]);
    }
}

/// `command` -> limiter, safe state, watchdog -> the hand -> `hand`. A watchdog trip (no command
/// in time) or a hand error is published on `health`, naming the stalled stage. Only the
/// decision stage's commands are heeded ([`Trust`]); a malformed one from it is a fault. When
/// `stop` is set the hand is brought to its safe state through the limiter (at most
/// [`SHUTDOWN_RAMP`]) and a last [`HandState`] with `safe = 4` is published.
pub fn hand_stage<S: Service>(cfg: &Config, watchdog: Duration, stop: &AtomicBool, counters: &Counters, trust: &Trust, hand: &mut DaemonHand) -> anyhow::Result<()> {
    let node = crate::ipc::node::<S>()?;
    let inst = &cfg.ipc.instance;
    let cmd = Inbox::new(subscriber(&open::<S, Command>(&node, inst, "command", 16, Open::Existing)?, 16)?, &trust.command, trust);
    let cmd_ready = listener(&open_event(&node, inst, "command", Open::Existing)?)?;
    let state = publisher(&open::<S, HandState>(&node, inst, "hand", 16, Open::Existing)?)?;
    let health = publisher(&open::<S, Health>(&node, inst, "health", 16, Open::Existing)?)?;
    let limiter = Limiter::new(LimiterConfig { max_rate: cfg.limiter.max_rate, max_accel: cfg.limiter.max_accel }, [0.0; 5])?;
    let safe_state = safe_state(cfg);
    let start = now_ns();
    let watchdog_ns = watchdog.as_nanos() as u64;
    let mut sup = Supervisor::new(limiter, safe_state, watchdog);
    let mut positions = [0.0f32; 5];
    let mut last_ingest = 0u64;
    let (mut pending, mut command_ns, mut applied_ns) = (None::<(u64, u64)>, 0u64, 0u64);
    let mut errors = 0u32;
    let mut hand_fault = false;
    let mut stall_reported = false;
    let period = Duration::from_secs_f64(cfg.hal.period_ms / 1000.0);
    let mut next_tick = now_ns();
    let mut last_advance = now_ns();
    let mut out;
    let mut stop_at: Option<u64> = None;
    crate::mark_stage_thread();
    loop {
        let stopping = stop.load(Ordering::Relaxed);
        if stopping && stop_at.is_none() {
            stop_at = Some(now_ns());
        }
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
        while let Some(received) = cmd.receive(Command::check)? {
            match received {
                Received::Valid(c) if c.fault == 0 && !stopping => {
                    if sup.command(c.fingers, now).is_ok() {
                        pending = Some((c.ingest_ns, c.published_ns));
                    }
                }
                _ => sup.fault(now),
            }
        }
        if stopping {
            sup.fault(now);
        }
        out = sup.tick(now);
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
        let code = |sup: &Supervisor| match sup.safe() {
            None => 0,
            Some(SafeReason::Watchdog) => 1,
            Some(SafeReason::Fault) => 2,
            Some(SafeReason::Startup) => 3,
        };
        if stopping {
            let settled = safe_state == SafeState::Hold || out.iter().all(|v| *v <= 1e-4);
            if settled || Duration::from_nanos(t.saturating_sub(stop_at.unwrap_or(t))) > SHUTDOWN_RAMP {
                counters.stopped_safe.store(!hand_fault, Ordering::SeqCst);
                send(&state, HandState { time_ns: now_ns(), ingest_ns: last_ingest, command_ns, applied_ns, output: out, positions, safe: 4, hand_errors: errors })?;
                return Ok(());
            }
        }
        if on_tick {
            send(&state, HandState { time_ns: t, ingest_ns: last_ingest, command_ns, applied_ns, output: out, positions, safe: code(&sup), hand_errors: errors })?;
        }
    }
}
