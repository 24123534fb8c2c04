//! The observer side: subscribes to every service, keeps statistics, draws the live view or
//! prints log lines, and records to MCAP. Used in-process by `daemon --sim` and as a separate
//! process by `daemon record`.
use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use emg_io::mcap_io::{EventMsg, FingersMsg, PredictionMsg, VoteMsg};
use emg_io::{Chunk, StreamInfo};
use iceoryx2::prelude::*;

use crate::config::Config;
use crate::ipc::Trust;
pub use crate::latency::Histogram;
use crate::os::now_ns;
use crate::payload::*;
use crate::recording::Recording;
use crate::stage::deadlines::{Minute, Totals};
use crate::stage::Counters;
use report::{hop_that_fits, KeepUp};

mod ports;
mod report;

pub use ports::Ports;
pub use report::Report;

/// How the monitor presents itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    /// A redrawn terminal view.
    Live,
    /// A plain log line per second.
    Log,
    /// Nothing.
    Silent,
}

impl View {
    /// Live on a terminal unless quiet.
    pub fn auto(quiet: bool) -> View {
        if !quiet && std::io::stdout().is_terminal() {
            View::Live
        } else {
            View::Log
        }
    }
}

/// The gesture name of class `c` from the model's `class_names`, `-` for none.
fn name(names: &[String], c: i64) -> &str {
    usize::try_from(c).ok().and_then(|c| names.get(c)).map_or("-", |s| s.as_str())
}

/// Observes the instance until `stop` is set or `duration` passes (or SIGINT / SIGTERM),
/// recording to `record` if given. `class_names` are the model's (`ModelSpec::class_names`).
#[allow(clippy::too_many_arguments)]
pub fn observe<S: Service>(
    cfg: &Config,
    class_names: &[String],
    ports: Ports<S>,
    view: View,
    record: Option<Recording>,
    session_meta: BTreeMap<String, String>,
    duration: Option<Duration>,
    stop: &AtomicBool,
    counters: Option<(&Counters, &Trust)>,
) -> anyhow::Result<Report> {
    let Ports { subs, raw_ready } = ports;
    let source = session_meta.get("source").cloned().unwrap_or_else(|| "source of the running daemon".into());
    let hand = session_meta.get("hand").cloned().unwrap_or_else(|| "its hand".into());
    let engine = session_meta.get("engine").cloned().unwrap_or_else(|| "the running daemon's engine".into());
    let realtime = session_meta.get("realtime").cloned().unwrap_or_default();
    let hop_line = session_meta.get("hop_view").cloned().unwrap_or_else(|| "hop as the running daemon set it".into());
    // The hop in samples at the stream's rate (`"auto"` here, in a recorder of its own: the base hop).
    let hop_samples = |frame_ns: f64| cfg.window.hop.samples_at(1e9 / frame_ns);
    let mut rec = record;
    if let Some(r) = rec.as_mut() {
        let mut meta = session_meta;
        meta.entry("units".into()).or_insert_with(|| emg_io::session_desc::SESSION_UNITS.into());
        r.write(|w| w.metadata("session", meta))?;
    }
    // The stream's frame period, from the rate every raw chunk carries (until the first one:
    // the shipped model's 2 kHz, used for nothing but the deadline of commands before it).
    let mut frame_ns = 1e9 / emg_cnn::ModelSpec::table1().sample_rate_hz;
    let mut rate_hz = 0.0f64;
    let mut rep = Report::new(engine.clone(), realtime);
    let start = now_ns();
    let mut last_draw = start;
    let mut last_ping = start;
    let mut last_label: i16 = i16::MIN;
    let mut activity = [0.0f32; MAX_CHANNELS];
    let (mut last_pred, mut last_vote, mut last_truth) = (-1i64, -1i64, -1i64);
    let mut hand_state = HandState { time_ns: 0, ingest_ns: 0, command_ns: 0, applied_ns: 0, output: [0.0; 5], positions: [0.0; 5], safe: 3, hand_errors: 0 };
    // Publish time of recent predictions by window (to pair them with their commands).
    // After a long wait the observer drains a backlog of predictions (up to the 256 its buffer
    // holds) before it reads their commands. A window's seq is a multiple of the hop minus one,
    // so the ring's length is a prime above the largest hop (2000): every slot is used.
    const PAIRED: usize = 2053;
    let mut pred_published = [(u64::MAX, 0u64); PAIRED];
    // Faults are tracked per publishing stage (see `Health`).
    let mut fault_now = [0u32; 4];
    // Every timestamp in the recording is stream time (ns since the stream's first sample);
    // monotonic times (hand states, health events) are mapped through the latest raw chunk's
    // publish time, so that an in-process and a separate recorder write the same time base.
    let mut wall_minus_stream: Option<u64> = None;
    let to_stream = |off: Option<u64>, wall: u64| off.map_or(0, |o| wall.saturating_sub(o));
    // Whether the machine keeps up: the share of windows dropped or late over the last 5 s.
    let mut keep_up = KeepUp::new(start);
    // The live view takes over the terminal until the observer returns.
    let mut screen = if view == View::Live { crate::tui::Screen::open().ok() } else { None };
    let mut rate_channels = 0usize;
    // The deadline totals as last seen (a separate process: from the inference stage's health).
    let mut last_totals = Totals::default();
    // The reload counts as last seen; the first report only sets them (a recorder that joins
    // late records changes, not the daemon's history).
    let mut recorded_reloads: Option<(u64, u64)> = None;
    // The stream's next frame after the last raw chunk received.
    let mut next_seq: Option<u64> = None;
    // Set when the run is to end: the inference stage's counters are read first and then one more
    // pass takes what was published up to then (into the recording too), so that the predictions
    // received are compared with the windows classified by the same moment.
    let mut observed: Option<Totals> = None;
    loop {
        let ending = if stop.load(Ordering::Relaxed) || duration.is_some_and(|d| u128::from(now_ns() - start) >= d.as_nanos()) {
            true
        } else {
            // Woken by each raw chunk (so `ipc_hop` is the iceoryx2 delivery and wake-up time),
            // at the latest every 20 ms.
            crate::ipc::wait(&raw_ready, Duration::from_millis(20))?;
            crate::os::shutdown_requested() // SIGINT / SIGTERM / SIGQUIT
        };
        if ending {
            observed = counters.map(|(c, _)| c.totals());
        }
        // In the daemon's own process only the stages' publishers are believed; a separate
        // recorder checks what it can (shapes) and records what the services carried.
        let foreign = |id: iceoryx2::identifiers::UniquePublisherId, slot: fn(&Trust) -> &std::sync::OnceLock<iceoryx2::identifiers::UniquePublisherId>| {
            counters.is_some_and(|(_, t)| slot(t).get() != Some(&id))
        };
        while let Some(s) = subs.raw.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            let r = *s;
            let rate_ok = r.sample_rate_hz.is_finite() && r.sample_rate_hz > 0.0 && (rate_hz == 0.0 || r.sample_rate_hz == rate_hz);
            if foreign(s.header().publisher_id(), |t| &t.raw) || r.frames as usize > CHUNK_FRAMES || r.channels == 0 || r.channels as usize > MAX_CHANNELS || !rate_ok {
                rep.rejected += 1;
                continue;
            }
            (rate_hz, frame_ns) = (r.sample_rate_hz, 1e9 / r.sample_rate_hz);
            if let Some(next) = next_seq.filter(|&n| r.seq > n) {
                rep.frames_missing += r.seq - next;
            }
            next_seq = Some(r.seq.saturating_add(u64::from(r.frames)));
            rep.ipc_hop.add(now_ns().saturating_sub(r.published_ns));
            wall_minus_stream = Some(r.published_ns.saturating_sub(r.stream_ns + ((r.frames.max(1) - 1) as f64 * frame_ns) as u64));
            let c = r.channels as usize;
            rate_channels = c;
            for (ch, a) in activity.iter_mut().enumerate().take(c) {
                let ms: f32 = (0..r.frames as usize).map(|i| r.data[i * c + ch].powi(2)).sum::<f32>() / r.frames.max(1) as f32;
                *a = 0.9 * *a + 0.1 * ms.sqrt();
            }
            if let Some(rec) = rec.as_mut() {
                let info = StreamInfo { channels: c, sample_rate_hz: r.sample_rate_hz, units: "mV".into() };
                let labels: Vec<Option<u8>> = r.labels[..r.frames as usize].iter().map(|&l| u8::try_from(l).ok()).collect();
                let chunk = Chunk { frames: r.frames as usize, first_seq: r.seq, timestamp_ns: r.stream_ns };
                rec.write(|w| w.raw(&info, &chunk, &r.data[..r.frames as usize * c], &labels))?;
                if r.labels[0] != last_label {
                    last_label = r.labels[0];
                    rec.write(|w| w.event(&EventMsg { timestamp_ns: r.stream_ns, kind: "label".into(), detail: name(class_names, last_label as i64).into(), label: Some(last_label as i32) }))?;
                }
            }
        }
        while let Some(s) = subs.pred.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            let p = *s;
            if foreign(s.header().publisher_id(), |t| &t.prediction) || p.classes as usize > MAX_CLASSES || p.classes == 0 {
                rep.rejected += 1;
                continue;
            }
            if p.fault != 0 {
                continue; // a window not classified (signal fault): health says which
            }
            rep.predictions += 1;
            rep.inference_stage.add(p.published_ns.saturating_sub(p.ingest_ns));
            rep.inference_wake.add(p.received_ns.saturating_sub(p.ingest_ns));
            rep.engine.add(p.compute_ns);
            pred_published[(p.window_seq % PAIRED as u64) as usize] = (p.window_seq, p.published_ns);
            last_pred = p.class as i64;
            last_truth = p.truth as i64;
            if p.truth >= 0 {
                rep.predictions_labelled += 1;
                rep.predictions_correct += u64::from(p.class as i32 == p.truth);
            }
            if let Some(rec) = rec.as_mut() {
                rec.write(|w| w.prediction(&PredictionMsg { timestamp_ns: p.stream_ns, window_seq: p.window_seq, class: p.class, probabilities: p.probabilities[..p.classes as usize].to_vec() }))?;
            }
        }
        while let Some(s) = subs.vote.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            let v = *s;
            // An uncertain vote relaxed the hand: shown as no class, and never correct.
            last_vote = if v.uncertain != 0 { -1 } else { v.class as i64 };
            if v.truth >= 0 {
                rep.votes_labelled += 1;
                rep.votes_correct += u64::from(v.uncertain == 0 && v.class as i32 == v.truth);
            }
            if let Some(rec) = rec.as_mut() {
                rec.write(|w| w.vote(&VoteMsg { timestamp_ns: v.stream_ns, class: v.class, majority: v.majority != 0, uncertain: v.uncertain != 0 }))?;
            }
        }
        while let Some(s) = subs.cmd.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            let c = *s;
            if foreign(s.header().publisher_id(), |t| &t.command) {
                rep.rejected += 1;
                continue;
            }
            if c.fault == 0 {
                let lat = c.published_ns.saturating_sub(c.ingest_ns);
                rep.latency.add(lat);
                let (seq, published) = pred_published[(c.window_seq % PAIRED as u64) as usize];
                if seq == c.window_seq {
                    rep.decision_stage.add(c.published_ns.saturating_sub(published));
                }
                if let Some(rec) = rec.as_mut() {
                    rec.write(|w| w.command(&FingersMsg::new(c.stream_ns, c.fingers)))?;
                }
            }
        }
        while let Some(s) = subs.hand.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            let h = *s;
            if h.command_ns != 0 && h.command_ns != hand_state.command_ns {
                rep.hand_stage.add(h.applied_ns.saturating_sub(h.command_ns));
                rep.to_hand.add(h.applied_ns.saturating_sub(h.ingest_ns));
            }
            hand_state = h;
            rep.hand_samples += 1;
            rep.safe_samples += u64::from(hand_state.safe != 0);
            rep.last_output = hand_state.output;
            rep.hand_errors = hand_state.hand_errors;
            rep.peak_position = hand_state.positions.iter().fold(rep.peak_position, |m, p| m.max(*p));
            if let Some(rec) = rec.as_mut() {
                rec.write(|w| w.position(&FingersMsg::new(to_stream(wall_minus_stream, hand_state.time_ns), hand_state.positions)))?;
            }
        }
        while let Some(s) = subs.health.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            let h = *s;
            let Some(stage) = Stage::from_code(h.stage) else { continue };
            if stage == Stage::Inference && counters.is_none() {
                // A separate process learns the inference stage's counters from its metrics.
                rep.dropped_windows = h.dropped_windows;
                rep.dropped_chunks = h.dropped_chunks;
                rep.late_commands = h.late_commands;
                rep.rejected = rep.rejected.max(h.rejected);
                last_totals = Totals { windows: h.windows, dropped: h.dropped_windows, late: h.late_commands };
            }
            if stage == Stage::Inference && Some((h.reloads, h.reload_failures)) != recorded_reloads {
                // The recording says where the model changed (or a reload was refused).
                if let (Some(rec), Some(_)) = (rec.as_mut(), recorded_reloads) {
                    let detail = format!("model reloads: {} swapped in, {} refused (since the daemon started)", h.reloads, h.reload_failures);
                    rec.write(|w| w.event(&EventMsg { timestamp_ns: to_stream(wall_minus_stream, h.time_ns), kind: "reload".into(), detail, label: None }))?;
                }
                recorded_reloads = Some((h.reloads, h.reload_failures));
                if counters.is_none() {
                    rep.reloads = (h.reloads, h.reload_failures);
                }
            }
            if stage == Stage::Inference && h.minute != u32::MAX && rep.minutes.last().is_none_or(|m| h.minute > m.index) {
                let m = Minute { index: h.minute, counts: Totals { windows: h.minute_windows, dropped: h.minute_dropped, late: h.minute_late } };
                rep.minutes.push(m);
                if let Some(rec) = rec.as_mut() {
                    let detail = format!("minute {}: {} windows classified, {} dropped, {} late commands", m.index + 1, m.counts.windows, m.counts.dropped, m.counts.late);
                    rec.write(|w| w.event(&EventMsg { timestamp_ns: to_stream(wall_minus_stream, h.time_ns), kind: "deadlines".into(), detail, label: None }))?;
                }
            }
            let slot = &mut fault_now[stage as usize];
            if h.fault != *slot {
                let kind = FaultKind::from_code(h.fault);
                let stalled = Stage::from_code(h.stalled);
                if h.fault != 0 {
                    *rep.faults.entry(kind.name()).or_default() += 1;
                    if let Some(st) = stalled {
                        *rep.stalls.entry(st.name()).or_default() += 1;
                    }
                }
                if let Some(rec) = rec.as_mut() {
                    let (k, detail) = match (h.fault != 0, stalled) {
                        (true, Some(st)) => ("fault", format!("{}: the {} stage stopped producing; hand in its safe state", kind.name(), st.name())),
                        (true, None) if h.channel >= 0 => ("fault", format!("{} on channel {}", kind.name(), h.channel)),
                        (true, None) => ("fault", kind.name().to_string()),
                        (false, _) => ("recovered", format!("{} stage: good again after {}", stage.name(), FaultKind::from_code(*slot).name())),
                    };
                    rec.write(|w| w.event(&EventMsg { timestamp_ns: to_stream(wall_minus_stream, h.time_ns), kind: k.into(), detail, label: None }))?;
                }
                *slot = h.fault;
            }
        }
        if let Some((c, _)) = &counters {
            rep.dropped_windows = c.dropped_windows.load(Ordering::Relaxed);
            rep.dropped_chunks = c.dropped_chunks.load(Ordering::Relaxed);
            rep.late_commands = c.late_commands.load(Ordering::Relaxed);
            rep.reloads = (c.reloads.load(Ordering::Relaxed), c.reload_failures.load(Ordering::Relaxed));
        }
        if ending {
            break;
        }
        let t = now_ns();
        if t - last_ping >= 1_000_000_000 {
            last_ping = t;
            crate::os::sd_notify("WATCHDOG=1"); // the observer loop is alive and so are its inputs
        }
        // Windows classified as the inference stage counts them, like the dropped and late ones
        // beside them: the predictions this observer received can be fewer (on a starved core
        // its subscriber buffer overflows), which put the share above 100 %.
        let classified = counters.map_or(last_totals.windows, |(c, _)| c.windows.load(Ordering::Relaxed));
        let behind = keep_up.update(t, classified, rep.dropped_windows, rep.late_commands);
        let behind_line = behind.map(|share| {
            let sample_ms = frame_ns / 1e6;
            let hop = hop_that_fits(rep.engine.quantile_ms(0.99), sample_ms, hop_samples(frame_ns));
            format!(
                "THIS MACHINE IS NOT KEEPING UP: {:.0} % of the windows of the last 5 s were dropped or late (engine p50 {:.1} ms, p99 {:.1} ms for a {:.1} ms hop). Try {}a larger hop (--hop {hop}: {:.0} ms), fewer other programs, or see DESIGN.md \"Real time on two cores\".",
                100.0 * share,
                rep.engine.quantile_ms(0.5),
                rep.engine.quantile_ms(0.99),
                hop_samples(frame_ns) as f64 * sample_ms,
                // The dev profile builds the hot path optimised; the rest of a debug build still helps.
                if cfg!(debug_assertions) { "a release build (cargo run --release ...), " } else { "" },
                hop as f64 * sample_ms
            )
        });
        if view == View::Log && keep_up.changed() {
            match &behind_line {
                Some(l) => log_line(format_args!("warning: {l}")),
                None => log_line(format_args!("the machine keeps up again: no window dropped or late in the last 5 s")),
            }
        }
        let period = if view == View::Live { 200_000_000 } else { 1_000_000_000 };
        if view != View::Silent && t - last_draw >= period {
            last_draw = t;
            let secs = (t - start) as f64 / 1e9;
            let safe = ["active", "SAFE (watchdog)", "SAFE (fault)", "waiting", "SAFE (stopped)"][hand_state.safe.min(4) as usize];
            let fault = fault_now.iter().find(|f| **f != 0).map_or("none", |f| FaultKind::from_code(*f).name());
            if let Some(screen) = screen.as_mut() {
                let c = activity.len().min(rate_channels.max(1));
                let v = crate::tui::LiveView {
                    seconds: secs,
                    instance: cfg.ipc.instance.clone(),
                    hop_ms: hop_samples(frame_ns) as f64 * frame_ns / 1e6,
                    hop_line: hop_line.clone(),
                    source: source.clone(),
                    hand: hand.clone(),
                    engine: engine.clone(),
                    activity: activity[..c].to_vec(),
                    gestures: [name(class_names, last_truth).to_string(), name(class_names, last_pred).to_string(), name(class_names, last_vote).to_string()],
                    fingers: std::array::from_fn(|i| (hand_state.output[i], hand_state.positions[i])),
                    accuracy: (rep.accuracy(), rep.voted_accuracy(), rep.predictions),
                    latency_ms: (rep.latency.quantile_ms(0.5), rep.latency.quantile_ms(0.99), rep.latency.max_ms()),
                    misses: (rep.late_commands, rep.dropped_windows, rep.dropped_chunks),
                    hand_state: safe.to_string(),
                    fault: fault.to_string(),
                    rejected: rep.rejected + counters.map_or(0, |(_, t)| t.rejected()),
                    behind: behind_line.clone(),
                };
                screen.draw(|f| crate::tui::render_live(f, &v));
            } else {
                log_line(format_args!(
                    "t={secs:.0}s windows={} acc={:.1}% voted={:.1}% p50={:.2}ms p99={:.2}ms max={:.2}ms late={} dropped={} lost_chunks={} rejected={} hand={safe} fault={fault} truth={} voted_class={}",
                    rep.predictions, 100.0 * rep.accuracy(), 100.0 * rep.voted_accuracy(),
                    rep.latency.quantile_ms(0.5), rep.latency.quantile_ms(0.99), rep.latency.max_ms(),
                    rep.late_commands, rep.dropped_windows, rep.dropped_chunks, rep.rejected + counters.map_or(0, |(_, t)| t.rejected()), name(class_names, last_truth), name(class_names, last_vote)
                ));
            }
        }
    }
    drop(screen.take()); // the terminal back before the closing lines
                         // The run's last, incomplete minute, as the counters stood when the run was to end (the
                         // daemon closes it again once its stages have stopped; the recording keeps this one).
    if let Some(t) = observed {
        last_totals = t;
    }
    let minutes = rep.minutes.len();
    rep.close_minutes(last_totals);
    rep.windows_observed = last_totals.windows;
    if let (Some(rec), Some(m)) = (rec.as_mut(), rep.minutes.get(minutes)) {
        let detail = format!(
            "minute {} (the last, {:.0} s): {} windows classified, {} dropped, {} late commands",
            m.index + 1,
            ((now_ns() - start) as f64 / 1e9) % 60.0,
            m.counts.windows,
            m.counts.dropped,
            m.counts.late
        );
        rec.write(|w| w.event(&EventMsg { timestamp_ns: to_stream(wall_minus_stream, now_ns()), kind: "deadlines".into(), detail, label: None }))?;
    }
    if let Some(r) = rec {
        rep.recording_failed = r.finish()?;
    }
    Ok(rep)
}

/// One line of the log view on standard output, or on stderr where stdout cannot be written
/// (`diag::out_line`): a failed write never panics. main.rs's `say!` writes through it.
pub fn log_line(line: std::fmt::Arguments<'_>) {
    crate::diag::out_line(line);
}
