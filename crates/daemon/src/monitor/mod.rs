//! The observer side: subscribes to every service, keeps statistics, draws the live view or
//! prints log lines, and records to MCAP. Used in-process by `daemon --sim` and as a separate
//! process by `daemon record`. The loop is here; what each message does is `seen.rs`, what is
//! shown `view.rs`, what a run adds up to `report.rs`.
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::config::Config;
use crate::ipc::Trust;
pub use crate::latency::Histogram;
use crate::os::now_ns;
use crate::recording::Recording;
use crate::stage::Counters;
use seen::Seen;
use view::Viewer;

mod ports;
mod report;
mod seen;
mod view;

pub use ports::Ports;
pub use report::Report;
pub use view::{log_line, View};

/// Takes every sample waiting on `sub`, each with its publisher.
fn drain<S: Service, T: std::fmt::Debug + ZeroCopySend>(sub: &Subscriber<S, T, ()>, mut each: impl FnMut(&T, UniquePublisherId) -> anyhow::Result<()>) -> anyhow::Result<()> {
    while let Some(s) = sub.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
        each(&s, s.header().publisher_id())?;
    }
    Ok(())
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
    let start = now_ns();
    let mut viewer = Viewer::open(view, &cfg.ipc.instance, cfg.window.hop, &session_meta, start);
    let mut rep = Report::new(session_meta.get("engine").cloned().unwrap_or_else(|| "the running daemon's engine".into()), session_meta.get("realtime").cloned().unwrap_or_default());
    let mut rec = record;
    if let Some(r) = rec.as_mut() {
        let mut meta = session_meta;
        meta.entry("units".into()).or_insert_with(|| emg_io::session_desc::SESSION_UNITS.into());
        r.write(|w| w.metadata("session", meta))?;
    }
    let mut seen = Seen::new(class_names, counters.is_some());
    let mut last_ping = start;
    // In the daemon's own process only the stages' publishers are believed; a separate
    // recorder checks what it can (shapes) and records what the services carried.
    let foreign = |id: UniquePublisherId, slot: fn(&Trust) -> &std::sync::OnceLock<UniquePublisherId>| counters.is_some_and(|(_, t)| slot(t).get() != Some(&id));
    // Set when the run is to end: the inference stage's counters are read first and then one more
    // pass takes what was published up to then (into the recording too), so that the predictions
    // received are compared with the windows classified by the same moment.
    let mut observed = None;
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
        drain(&subs.raw, |r, id| seen.raw(r, foreign(id, |t| &t.raw), now_ns(), &mut rep, &mut rec))?;
        drain(&subs.pred, |p, id| seen.prediction(p, foreign(id, |t| &t.prediction), &mut rep, &mut rec))?;
        drain(&subs.vote, |v, _| seen.vote(v, &mut rep, &mut rec))?;
        drain(&subs.cmd, |c, id| seen.command(c, foreign(id, |t| &t.command), &mut rep, &mut rec))?;
        drain(&subs.hand, |h, _| seen.hand(h, &mut rep, &mut rec))?;
        drain(&subs.health, |h, _| seen.health(h, &mut rep, &mut rec))?;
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
        let classified = counters.map_or(seen.last_totals.windows, |(c, _)| c.windows.load(Ordering::Relaxed));
        viewer.tick(t, &seen, &rep, classified, rep.rejected + counters.map_or(0, |(_, t)| t.rejected()));
    }
    viewer.close();
    // The run's last, incomplete minute, as the counters stood when the run was to end (the
    // daemon closes it again once its stages have stopped; the recording keeps this one).
    let last_totals = observed.unwrap_or(seen.last_totals);
    let minutes = rep.minutes.len();
    rep.close_minutes(last_totals);
    rep.windows_observed = last_totals.windows;
    if let (Some(m), true) = (rep.minutes.get(minutes), rec.is_some()) {
        let secs = ((now_ns() - start) as f64 / 1e9) % 60.0;
        let detail = format!("minute {} (the last, {secs:.0} s): {}", m.index + 1, m.detail());
        seen.event(&mut rec, now_ns(), "deadlines", detail)?;
    }
    if let Some(r) = rec {
        rep.recording_failed = r.finish()?;
    }
    Ok(rep)
}
