//! What the observer shows: the live terminal view or a log line per second, and the warning
//! when the machine does not keep up.

use std::collections::BTreeMap;
use std::io::IsTerminal;

use super::report::{hop_that_fits, KeepUp, Report};
use super::seen::{name, Seen};
use crate::hop::Hop;
use crate::payload::FaultKind;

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

/// One line of the log view on standard output, or on stderr where stdout cannot be written
/// (`diag::out_line`): a failed write never panics. main.rs's `say!` writes through it.
pub fn log_line(line: std::fmt::Arguments<'_>) {
    crate::diag::out_line(line);
}

/// The view of one observer run.
pub(super) struct Viewer {
    view: View,
    /// The live view takes over the terminal until the observer returns.
    screen: Option<crate::tui::Screen>,
    start: u64,
    last_draw: u64,
    /// Whether the machine keeps up: the share of windows dropped or late over the last 5 s.
    keep_up: KeepUp,
    instance: String,
    hop: Hop,
    source: String,
    hand: String,
    engine: String,
    hop_line: String,
    /// Changes of the automatic hop said in the log view.
    hops_said: u64,
}

impl Viewer {
    /// The view, its labels taken from the session's metadata (a separate recorder learns them
    /// from the running daemon's).
    pub(super) fn open(view: View, instance: &str, hop: Hop, meta: &BTreeMap<String, String>, start: u64) -> Viewer {
        let or = |key: &str, default: &str| meta.get(key).cloned().unwrap_or_else(|| default.into());
        Viewer {
            view,
            screen: if view == View::Live { crate::tui::Screen::open().ok() } else { None },
            start,
            last_draw: start,
            keep_up: KeepUp::new(start),
            instance: instance.into(),
            hop,
            source: or("source", "source of the running daemon"),
            hand: or("hand", "its hand"),
            engine: or("engine", "the running daemon's engine"),
            hop_line: or("hop_view", "hop as the running daemon set it"),
            hops_said: 0,
        }
    }

    /// The hop in samples at the stream's rate (`"auto"` here, in a recorder of its own: the
    /// base hop).
    fn hop_samples(&self, frame_ns: f64) -> usize {
        self.hop.samples_at(1e9 / frame_ns)
    }

    /// Judges the last 5 s, says a change of verdict in the log view, and draws when due.
    /// `classified` counts windows as the inference stage does; `rejected` every message refused.
    pub(super) fn tick(&mut self, t: u64, seen: &Seen, rep: &Report, classified: u64, rejected: u64) {
        let behind = self.keep_up.update(t, classified, rep.dropped_windows, rep.late_commands);
        let behind_line = behind.map(|share| self.not_keeping_up(share, seen.frame_ns, seen.hop.map(|(h, _)| h as usize), rep));
        if self.view == View::Log && self.keep_up.changed() {
            match &behind_line {
                Some(l) => log_line(format_args!("warning: {l}")),
                None => log_line(format_args!("the machine keeps up again: no window dropped or late in the last 5 s")),
            }
        }
        if self.view == View::Log && rep.hop_changes != self.hops_said {
            self.hops_said = rep.hop_changes;
            if let Some(l) = &rep.hop_last {
                log_line(format_args!("automatic hop at {l}"));
            }
        }
        let period = if self.view == View::Live { 200_000_000 } else { 1_000_000_000 };
        if self.view == View::Silent || t - self.last_draw < period {
            return;
        }
        self.last_draw = t;
        let secs = (t - self.start) as f64 / 1e9;
        let names = seen.class_names();
        let safe = ["active", "SAFE (watchdog)", "SAFE (fault)", "waiting", "SAFE (stopped)"][seen.hand.safe.min(4) as usize];
        let fault = seen.fault_now.iter().find(|f| **f != 0).map_or("none", |f| FaultKind::from_code(*f).name());
        // The hop in force as the inference stage says it (the automatic hop changes).
        let hop_ms = seen.hop.map_or(self.hop_samples(seen.frame_ns), |(h, _)| h as usize) as f64 * seen.frame_ns / 1e6;
        if let Some(screen) = self.screen.as_mut() {
            let c = seen.activity.len().min(seen.channels.max(1));
            let v = crate::tui::LiveView {
                seconds: secs,
                instance: self.instance.clone(),
                hop_ms,
                hop_line: rep.hop_view.clone().unwrap_or_else(|| self.hop_line.clone()),
                source: self.source.clone(),
                hand: self.hand.clone(),
                engine: self.engine.clone(),
                activity: seen.activity[..c].to_vec(),
                gestures: [name(names, seen.last_truth).to_string(), name(names, seen.last_pred).to_string(), name(names, seen.last_vote).to_string()],
                fingers: std::array::from_fn(|i| (seen.hand.output[i], seen.hand.positions[i])),
                accuracy: (rep.accuracy(), rep.voted_accuracy(), rep.predictions),
                latency_ms: (rep.latency.quantile_ms(0.5), rep.latency.quantile_ms(0.99), rep.latency.max_ms()),
                misses: (rep.late_commands, rep.dropped_windows, rep.dropped_chunks),
                hand_state: safe.to_string(),
                fault: fault.to_string(),
                rejected,
                behind: behind_line,
            };
            screen.draw(|f| crate::tui::render_live(f, &v));
        } else {
            log_line(format_args!(
                "t={secs:.0}s windows={} acc={:.1}% voted={:.1}% p50={:.2}ms p99={:.2}ms max={:.2}ms late={} dropped={} lost_chunks={} rejected={rejected} hand={safe} fault={fault} truth={} voted_class={}",
                rep.predictions,
                100.0 * rep.accuracy(),
                100.0 * rep.voted_accuracy(),
                rep.latency.quantile_ms(0.5),
                rep.latency.quantile_ms(0.99),
                rep.latency.max_ms(),
                rep.late_commands,
                rep.dropped_windows,
                rep.dropped_chunks,
                name(names, seen.last_truth),
                name(names, seen.last_vote)
            ));
        }
    }

    /// The warning, with the hop that would fit.
    fn not_keeping_up(&self, share: f64, frame_ns: f64, seen_hop: Option<usize>, rep: &Report) -> String {
        let sample_ms = frame_ns / 1e6;
        let now = seen_hop.unwrap_or_else(|| self.hop_samples(frame_ns));
        let hop = hop_that_fits(rep.engine.quantile_ms(0.99), sample_ms, now);
        format!(
            "THIS MACHINE IS NOT KEEPING UP: {:.0} % of the windows of the last 5 s were dropped or late (engine p50 {:.1} ms, p99 {:.1} ms for a {:.1} ms hop). Try {}a larger hop (--hop {hop}: {:.0} ms), fewer other programs, or see DESIGN.md \"Real time on two cores\".",
            100.0 * share,
            rep.engine.quantile_ms(0.5),
            rep.engine.quantile_ms(0.99),
            now as f64 * sample_ms,
            // The dev profile builds the hot path optimised; the rest of a debug build still helps.
            if cfg!(debug_assertions) { "a release build (cargo run --release ...), " } else { "" },
            hop as f64 * sample_ms
        )
    }

    /// Gives the terminal back (before the closing lines).
    pub(super) fn close(&mut self) {
        drop(self.screen.take());
    }
}
