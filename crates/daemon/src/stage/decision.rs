//! The decision stage: `prediction` -> voter, look-up table -> `vote`, `command`.

use std::sync::atomic::{AtomicBool, Ordering};

use iceoryx2::prelude::*;

use super::{Counters, Gate, IDLE_WAIT};
use crate::decide::Decision;
use crate::ipc::{listener, notifier, notify, send, stage_subscriber, topic_publisher, topic_ready, wait, Inbox, Open, Received, Trust};
use crate::os::now_ns;
use crate::payload::*;
use crate::topic::{Commands, Predictions, Votes};

/// `prediction` -> voter, look-up table -> `vote`, `command`; a signal fault in a prediction
/// empties the FIFO and commands the safe state. Only the inference stage's predictions are
/// read ([`Trust`]); a malformed one is counted and treated as a fault.
pub fn decision_stage<S: Service>(instance: &str, mut d: Decision, stop: &AtomicBool, gate: &Gate, counters: &Counters, trust: &Trust) -> anyhow::Result<()> {
    let node = crate::ipc::node::<S>()?;
    let inst = instance;
    let classes = d.classes();
    let pred = Inbox::new(stage_subscriber::<S, Predictions>(&node, inst)?, &trust.prediction, trust);
    let pred_ready = listener(&topic_ready::<S, Predictions>(&node, inst, Open::Existing)?)?;
    let vote = topic_publisher::<S, Votes>(&node, inst)?;
    let _ = trust.vote.set(vote.id());
    let cmd = topic_publisher::<S, Commands>(&node, inst)?;
    let _ = trust.command.set(cmd.id());
    let cmd_ready = notifier(&topic_ready::<S, Commands>(&node, inst, Open::Existing)?)?;
    if !gate.pass(stop, || crate::ipc::connect(&[&vote, &cmd, &cmd_ready]))? {
        return Ok(());
    }
    let mut last_window: Option<u64> = None;
    super::mark_stage_thread();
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
        send(
            &vote,
            Vote {
                window_seq: p.window_seq,
                stream_ns: p.stream_ns,
                ingest_ns: p.ingest_ns,
                class: v.class as u32,
                majority: u32::from(v.source == aggregator::VoteSource::Majority),
                truth: p.truth,
                uncertain: u32::from(v.uncertain),
            },
        )?;
        let t = now_ns();
        send(&cmd, Command { window_seq: p.window_seq, ingest_ns: p.ingest_ns, published_ns: t, stream_ns: p.stream_ns, fingers, fault: 0 })?;
        notify(&cmd_ready)?;
        counters.decision_ns.store(t, Ordering::Relaxed);
    }
    Ok(())
}
