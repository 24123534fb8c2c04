//! The source stage: a live source (simulator, EMG board) -> `raw`.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use emg_io::Source;
use iceoryx2::prelude::*;

use super::{Counters, Gate};
use crate::emg_source::ReadError;
use crate::ipc::{notifier, notify, send, topic_publisher, topic_ready, Open, Trust};
use crate::os::now_ns;
use crate::payload::*;
use crate::topic::{HealthReports, Raw};

/// The source -> `raw`, until `stop` or the end of the stream. A transient read error (a bus
/// error) is published on `health` (once, until reads succeed again) and reading goes on; a
/// fatal one ends the stage, and with it the daemon.
pub fn source_stage<S: Service>(instance: &str, stop: &AtomicBool, gate: &Gate, counters: &Counters, trust: &Trust, src: &mut dyn Source<Error = ReadError>) -> anyhow::Result<()> {
    let node = crate::ipc::node::<S>()?;
    let raw = topic_publisher::<S, Raw>(&node, instance)?;
    let _ = trust.raw.set(raw.id());
    let raw_ready = notifier(&topic_ready::<S, Raw>(&node, instance, Open::Existing)?)?;
    let health = topic_publisher::<S, HealthReports>(&node, instance)?;
    if !gate.pass(stop, || crate::ipc::connect(&[&raw, &raw_ready, &health]))? {
        return Ok(());
    }
    let channels = src.info().channels;
    let rate = src.info().sample_rate_hz;
    if channels > MAX_CHANNELS {
        anyhow::bail!("{channels} channels, the raw payload holds {MAX_CHANNELS}");
    }
    let mut buf = vec![0.0f32; CHUNK_FRAMES * channels];
    let mut labels = vec![None; CHUNK_FRAMES];
    let mut failing = false;
    super::mark_stage_thread();
    while !stop.load(Ordering::Relaxed) {
        let chunk = match src.read(&mut buf, &mut labels) {
            Ok(Some(c)) => c,
            Ok(None) => break,
            Err(ReadError::Fatal(why)) => anyhow::bail!("{why}"),
            Err(ReadError::Transient(e)) => {
                if !failing {
                    failing = true;
                    log::warn!("source: {e}");
                    send(&health, Health::event(Stage::Source, FaultKind::SourceError, -1, None))?;
                }
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
        };
        if failing {
            failing = false;
            send(&health, Health::event(Stage::Source, FaultKind::None, -1, None))?;
        }
        if chunk.frames == 0 {
            continue; // a stalled source (or an injected stall): nothing to publish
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
