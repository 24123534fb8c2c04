//! The inference stage: `raw` -> windowing, signal checks, CNN -> `prediction`.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use iceoryx2::prelude::*;

use super::deadlines::{Minute, MinuteLedger};
use super::off_cpu::{OffCpu, StealClock, ThreadClocks};
use super::{Counters, Gate, InjectedFault, IDLE_WAIT};
use emg_io::Chunk;

use crate::decide::{Classified, Classifier};
use crate::hop_adapt::{HopGovernor, HopStep};
use crate::ipc::{listener, notifier, notify, send, stage_subscriber, topic_publisher, topic_ready, wait, Inbox, Open, Received, Trust};
use crate::os::now_ns;
use crate::payload::*;
use crate::topic::{HealthReports, Predictions, Raw};

/// `raw` -> windowing, signal checks, CNN -> `prediction` (a classified window, or the signal
/// fault that kept it from being classified); metrics on `health` once a second. Only chunks of
/// this daemon's source stage are read ([`Trust`]); a malformed one is counted and handled as a
/// gap. An injected [`FaultKind::StageStall`] freezes this stage once. With `governor` (the
/// automatic hop) the hop follows what the machine holds ([`HopGovernor`], judged with the
/// once-a-second metrics): each change starts at the end of the old hop's window in progress
/// ([`HopStep::at`]) and is said in that second's `health`.
#[allow(clippy::too_many_arguments)]
pub fn inference_stage<S: Service>(
    instance: &str,
    mut governor: Option<HopGovernor>,
    mut clf: Classifier,
    stop: &AtomicBool,
    gate: &Gate,
    counters: &Counters,
    trust: &Trust,
    reload: &std::sync::mpsc::Receiver<Box<dyn crate::model::WindowClassifier>>,
    fault: Option<InjectedFault>,
) -> anyhow::Result<()> {
    let node = crate::ipc::node::<S>()?;
    let inst = instance;
    let raw = Inbox::new(stage_subscriber::<S, Raw>(&node, inst)?, &trust.raw, trust);
    let raw_ready = listener(&topic_ready::<S, Raw>(&node, inst, Open::Existing)?)?;
    let pred = topic_publisher::<S, Predictions>(&node, inst)?;
    let _ = trust.prediction.set(pred.id());
    let pred_ready = notifier(&topic_ready::<S, Predictions>(&node, inst, Open::Existing)?)?;
    let health = topic_publisher::<S, HealthReports>(&node, inst)?;
    if !gate.pass(stop, || crate::ipc::connect(&[&pred, &pred_ready, &health]))? {
        return Ok(());
    }
    let classes = clf.classes();
    let rate = clf.sample_rate_hz();
    let frame_ns = 1e9 / rate;
    // A window's command is due before the next window is: one hop after its last sample.
    let mut hop_ns = (clf.hop() as f64 * frame_ns) as u64;
    // The hop in force for `health`, and the decision that made it.
    let mut hop_now = (HopStep { from: 0, samples: clf.hop(), decided_at: 0 }, None::<crate::hop_adapt::Decided>);
    // The first sample after the last chunk fed: where a new hop starts.
    let mut next_seq = 0u64;
    let c = clf.channels();
    let mut fault_active: Option<(FaultKind, usize)> = None;
    let mut stall = fault.filter(|f| f.kind == FaultKind::StageStall);
    let start = now_ns();
    let mut ledger = MinuteLedger::default();
    let mut last_metrics = start;
    let metrics = |fault_active: Option<(FaultKind, usize)>, minute: Option<Minute>, hop_now: (HopStep, Option<crate::hop_adapt::Decided>)| {
        let mut h = Health::event(Stage::Inference, fault_active.map_or(FaultKind::None, |f| f.0), fault_active.map_or(-1, |f| f.1 as i32), None);
        h.windows = counters.windows.load(Ordering::Relaxed);
        h.dropped_windows = counters.dropped_windows.load(Ordering::Relaxed);
        h.dropped_chunks = counters.dropped_chunks.load(Ordering::Relaxed);
        h.late_commands = counters.late_commands.load(Ordering::Relaxed);
        h.reloads = counters.reloads.load(Ordering::Relaxed);
        h.reload_failures = counters.reload_failures.load(Ordering::Relaxed);
        h.control_answered_ns = counters.control_answered_ns.load(Ordering::Acquire);
        h.control_refused = u32::from(counters.control_refused.load(Ordering::Relaxed));
        h.infer_us = counters.infer_ns.load(Ordering::Relaxed) as f32 / 1000.0;
        h.rejected = trust.rejected();
        h.foreign_publisher = trust.last_foreign.load(Ordering::Relaxed);
        h.off_cpu = counters.totals().off_cpu.fields();
        if let Some(m) = minute {
            (h.minute, h.minute_windows, h.minute_dropped, h.minute_late) = (m.index, m.counts.windows, m.counts.dropped, m.counts.late);
            h.minute_off_cpu = m.counts.off_cpu.fields();
        }
        (h.hop, h.hop_from, h.hop_decided_at) = (hop_now.0.samples as u32, hop_now.0.from, hop_now.0.decided_at);
        if let Some(d) = hop_now.1 {
            (h.hop_change, h.hop_engine_us, h.hop_missed, h.hop_windows) = (d.change.code(), d.engine.as_secs_f64() as f32 * 1e6, d.missed, d.windows);
        }
        h
    };
    // What took the engine's core: this thread's (the engine's first thread's) time off its CPU
    // per window, and the host's share of its CPU, read with each second's metrics.
    let (mut off_cpu, clocks, mut steal) = (OffCpu::ZERO, ThreadClocks::open(), StealClock::open());
    off_cpu.stolen_ns = steal.read();
    counters.off_cpu.store(off_cpu);
    super::mark_stage_thread();
    while !stop.load(Ordering::Relaxed) {
        if let Ok(engine) = reload.try_recv() {
            clf.set_engine(engine); // between two windows: none is dropped
        }
        let t = now_ns();
        if t - last_metrics >= 1_000_000_000 {
            last_metrics = t;
            off_cpu.stolen_ns = steal.read();
            counters.off_cpu.store(off_cpu);
            let (now, totals) = (Duration::from_nanos(t - start), counters.totals());
            // The automatic hop is judged here, once a second, and a change said in this report.
            if let Some(d) = governor.as_mut().and_then(|g| g.update(now, totals)) {
                let step = HopStep::at(next_seq, hop_now.0.samples, d.samples);
                clf.set_hop_from(step);
                hop_ns = (d.samples as f64 * frame_ns) as u64;
                counters.hop_ns.store(hop_ns, Ordering::Relaxed);
                hop_now = (step, Some(d));
            }
            send(&health, metrics(fault_active, ledger.update(now, totals), hop_now))?;
        }
        // One chunk at a time, each due window classified as soon as its chunk is in: a chunk
        // that came late behind another (a source that woke late) costs no window.
        let Some(received) = raw.receive(|r| r.check(c, rate))? else {
            wait(&raw_ready, IDLE_WAIT)?;
            continue;
        };
        let received_ns = now_ns();
        let r = match received {
            Received::Valid(r) => r,
            Received::Invalid(_) => {
                // Never bridged: what follows is treated as after a gap.
                clf.reset();
                continue;
            }
        };
        if let Some(f) = stall.filter(|f| r.seq as f64 / rate >= f.from_s) {
            stall = None;
            std::thread::sleep(Duration::from_secs_f64(f.to_s - f.from_s));
        }
        let chunk = Chunk { frames: r.frames as usize, first_seq: r.seq, timestamp_ns: r.stream_ns };
        let fed = clf.feed(&chunk, &r.data[..r.frames as usize * c])?;
        if fed.backwards {
            trust.invalid.fetch_add(1, Ordering::Relaxed); // a chunk from the past
            continue;
        }
        next_seq = r.seq + u64::from(r.frames);
        if fed.discontinuity {
            counters.dropped_chunks.fetch_add(1, Ordering::Relaxed);
        }
        counters.dropped_windows.fetch_add(fed.superseded, Ordering::Relaxed);
        let Some((wseq, i)) = fed.due else { continue };
        // A window already a hop old when the engine is free would give a late command; when a
        // newer chunk is waiting, that one is worth the engine's time instead.
        if now_ns().saturating_sub(r.published_ns) > hop_ns && raw.has_more()? {
            counters.dropped_windows.fetch_add(1, Ordering::Relaxed);
            continue;
        }
        let stream_ns = r.stream_ns.saturating_add((i as f64 * frame_ns) as u64);
        let mut p = Prediction {
            window_seq: wseq,
            stream_ns,
            ingest_ns: r.published_ns,
            received_ns,
            compute_ns: 0,
            off_cpu_ns: 0,
            preempted_ns: u64::MAX,
            asleep_ns: 0,
            published_ns: 0,
            class: 0,
            classes: classes as u32,
            truth: i32::from(r.labels[i]),
            fault: 0,
            fault_channel: -1,
            probabilities: [0.0; MAX_CLASSES],
        };
        let before = clocks.start(clf.asleep_for_workers());
        match clf.classify() {
            Classified::Ok { class } => {
                let end = clocks.end(clf.asleep_for_workers());
                let (compute, off) = ThreadClocks::window(before, end);
                let t1 = end.wall_ns;
                p.compute_ns = compute;
                (p.off_cpu_ns, p.preempted_ns, p.asleep_ns) = (off.off_ns, off.preempted_ns.unwrap_or(u64::MAX), off.asleep_ns);
                off_cpu.window(off);
                counters.off_cpu.store(off_cpu);
                if let Some(g) = governor.as_mut() {
                    g.engine_time(Duration::from_nanos(compute));
                }
                counters.infer_ns.store(compute, Ordering::Relaxed);
                counters.windows.fetch_add(1, Ordering::Relaxed);
                counters.inference_ns.store(t1, Ordering::Relaxed);
                if fault_active.is_some() {
                    fault_active = None;
                    send(&health, metrics(None, ledger.update(Duration::from_nanos(t1 - start), counters.totals()), hop_now))?;
                }
                p.class = class as u32;
                p.probabilities[..classes].copy_from_slice(clf.probabilities());
            }
            Classified::Fault { kind, channel } => {
                counters.inference_ns.store(now_ns(), Ordering::Relaxed);
                (p.fault, p.fault_channel) = (kind as u32, channel as i32);
                if fault_active != Some((kind, channel)) {
                    fault_active = Some((kind, channel));
                    send(&health, metrics(fault_active, ledger.update(Duration::from_nanos(now_ns() - start), counters.totals()), hop_now))?;
                }
            }
        }
        p.published_ns = now_ns();
        send(&pred, p)?;
        notify(&pred_ready)?;
    }
    Ok(())
}
