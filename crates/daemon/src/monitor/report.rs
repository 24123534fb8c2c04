//! What a run saw: the report and its per-minute ledger, and whether the machine keeps up.

use std::collections::BTreeMap;

pub use crate::latency::Histogram;
use crate::stage::deadlines::{Minute, Totals};

/// Whether the machine keeps up with the hop, judged over 5 s spans: behind when more than 2 %
/// of the span's windows were dropped or their commands late.
#[derive(Debug)]
pub(super) struct KeepUp {
    span_start: (u64, u64, u64, u64),
    behind: Option<f64>,
    changed: bool,
}

impl KeepUp {
    const SPAN_NS: u64 = 5_000_000_000;

    pub(super) fn new(now: u64) -> KeepUp {
        KeepUp { span_start: (now, 0, 0, 0), behind: None, changed: false }
    }

    /// With the running totals at `now`, returns the share of windows missed in the last
    /// complete span, when it was above 2 %.
    pub(super) fn update(&mut self, now: u64, classified: u64, dropped: u64, late: u64) -> Option<f64> {
        self.changed = false;
        let (t0, c0, d0, l0) = self.span_start;
        if now.saturating_sub(t0) >= Self::SPAN_NS {
            let (c, d, l) = (classified.saturating_sub(c0), dropped.saturating_sub(d0), late.saturating_sub(l0));
            let share = (d + l) as f64 / (c + d).max(1) as f64;
            let behind = (share > 0.02).then_some(share);
            self.changed = behind.is_some() != self.behind.is_some();
            self.behind = behind;
            self.span_start = (now, classified, dropped, late);
        }
        self.behind
    }

    /// Whether the last update changed the verdict.
    pub(super) fn changed(&self) -> bool {
        self.changed
    }
}

/// The hop (samples) to suggest when the machine is not keeping up: the engine's p99 per window
/// plus a quarter for the other stages and the tail, in steps of the base hop (those of
/// `window.hop = "auto"`), never below the hop in force plus one step (a slower CPU needs a
/// larger hop, not the same one again).
pub(super) fn hop_that_fits(engine_p99_ms: f64, sample_ms: f64, hop: usize) -> usize {
    let step = crate::hop::Hop::base_samples(1000.0 / sample_ms);
    let needed = if engine_p99_ms.is_finite() && sample_ms > 0.0 { engine_p99_ms * 1.25 / sample_ms } else { 0.0 };
    let at_least = (hop / step + 1) * step;
    // Within the configuration's range (window.hop is at most 2000 samples).
    let fits = (needed / step as f64).ceil().min((2000 / step) as f64) as usize * step;
    fits.max(at_least).min(2000)
}

/// What a run saw.
#[derive(Debug, Clone, Default)]
pub struct Report {
    /// Windows classified (predictions seen).
    pub predictions: u64,
    /// Predictions whose class equals the true gesture (windows with a label).
    pub predictions_correct: u64,
    /// Predictions with a label.
    pub predictions_labelled: u64,
    /// Votes whose class equals the true gesture.
    pub votes_correct: u64,
    /// Votes with a label.
    pub votes_labelled: u64,
    /// End-to-end latency, last sample of a window in -> command out.
    pub latency: Histogram,
    /// Inference stage: last sample of a window in -> prediction published (waiting for the
    /// engine, the signal checks and the CNN).
    pub inference_stage: Histogram,
    /// Decision stage: prediction published -> command published (voter, look-up table).
    pub decision_stage: Histogram,
    /// Hand stage: command published -> written to the hand (limiter, bus). Sampled once per
    /// hand control period.
    pub hand_stage: Histogram,
    /// Last sample of a window in -> its command written to the hand.
    pub to_hand: Histogram,
    /// Delivery time of raw chunks, publisher send -> this observer's receive: the iceoryx2 hop
    /// including the event wake-up of a blocked subscriber.
    pub ipc_hop: Histogram,
    /// Inside the inference stage: a window's last chunk published -> taken by the stage
    /// (the iceoryx2 hop, the stage's wake-up, and any wait for the engine to be free).
    pub inference_wake: Histogram,
    /// Inside the inference stage: the engine's time per window.
    pub engine: Histogram,
    /// The slowest window the observer received: the engine's time, ns, and its time off the CPU.
    pub slowest_window: (u64, crate::stage::off_cpu::Window),
    /// Commands that reached the hand after the next window was due (counted by the hand stage).
    pub late_commands: u64,
    /// Deadlines per minute of the run, as the inference stage's health messages reported them
    /// (the run's last, incomplete minute is added when the daemon stops).
    pub minutes: Vec<Minute>,
    /// The run's totals as `close_minutes` last read them: in the daemon, after every stage has
    /// stopped, so that `minutes` add up to them and to the late and dropped counts.
    pub totals: Totals,
    /// Whether the last of `minutes` is the incomplete one `close_minutes` added.
    open_minute: bool,
    /// Windows the inference stage had classified when the observer stopped reading (`totals`
    /// goes on to count those classified while the stages stopped).
    pub windows_observed: u64,
    /// Windows the inference stage skipped.
    pub dropped_windows: u64,
    /// Raw chunks lost.
    pub dropped_chunks: u64,
    /// Frames of the stream that this observer (and its recording) did not receive: the
    /// source's own gaps (`dropped_chunks`) and waits longer than its buffers hold.
    pub frames_missing: u64,
    /// Model reloads swapped in / refused.
    pub reloads: (u64, u64),
    /// Fault events seen (health with a fault code), by kind name.
    pub faults: BTreeMap<&'static str, u64>,
    /// Stall events seen, by the name of the stage that stopped producing.
    pub stalls: BTreeMap<&'static str, u64>,
    /// Changes of the automatic hop seen.
    pub hop_changes: u64,
    /// The last of them, said (when in the run, to what, why).
    pub hop_last: Option<String>,
    /// The same, short enough for the live view's line.
    pub hop_view: Option<String>,
    /// Hand-state samples in the safe state.
    pub safe_samples: u64,
    /// Hand-state samples.
    pub hand_samples: u64,
    /// Last hand output.
    pub last_output: [f32; 5],
    /// Largest finger position read back from the hand.
    pub peak_position: f32,
    /// Hand errors the hand stage reported (last count seen).
    pub hand_errors: u32,
    /// IPC messages refused: foreign publishers and malformed payloads (the stages' count, plus
    /// what this observer itself could not use).
    pub rejected: u64,
    /// Whether the hand stage brought the hand to its safe state as the daemon stopped.
    pub stopped_safe: bool,
    /// What ran the CNN (kernel, precision, threads).
    pub engine_name: String,
    /// Threads, cores and priorities (`os::Layout::describe`).
    pub realtime: String,
    /// For an LSL source: its counters (gaps, reconnections, push -> read latency).
    pub lsl: Option<std::sync::Arc<emg_io::lsl::LslStats>>,
    /// With LSL outlets: samples pushed and samples refused.
    pub lsl_outlets: Option<(u64, u64)>,
    /// Why the recording stopped before the run did (disk full, EIO), if it did.
    pub recording_failed: Option<String>,
}

impl Report {
    /// An empty report of a run on `engine_name`, with the real-time setup it ran under.
    pub(super) fn new(engine_name: String, realtime: String) -> Report {
        Report { engine_name, realtime, ..Report::default() }
    }

    /// Window accuracy before the voter.
    pub fn accuracy(&self) -> f64 {
        self.predictions_correct as f64 / self.predictions_labelled.max(1) as f64
    }
    /// Accuracy after the voter.
    pub fn voted_accuracy(&self) -> f64 {
        self.votes_correct as f64 / self.votes_labelled.max(1) as f64
    }
    /// The minute with the most dropped windows and late commands, if any minute had one.
    pub fn worst_minute(&self) -> Option<Minute> {
        let missed = |m: &Minute| m.counts.dropped.saturating_add(m.counts.late);
        self.minutes.iter().copied().filter(|m| missed(m) > 0).max_by_key(missed)
    }
    /// Adds the run's last, incomplete minute: what the totals hold beyond the complete minutes.
    /// Called again with later totals (the daemon does, once its stages have stopped, after the
    /// observer closed with what it had read), it replaces that minute, so the windows classified
    /// and the commands made late while the recording was being finished are not left out.
    pub fn close_minutes(&mut self, totals: Totals) {
        if std::mem::take(&mut self.open_minute) {
            self.minutes.pop();
        }
        let index = self.minutes.last().map_or(0, |m| m.index + 1);
        let rest = totals.minus(self.minutes.iter().fold(Totals::default(), |a, m| a.plus(m.counts)));
        if (rest.windows, rest.dropped, rest.late) != (0, 0, 0) {
            self.minutes.push(Minute { index, counts: rest });
            self.open_minute = true;
        }
        self.totals = totals;
        (self.dropped_windows, self.late_commands) = (totals.dropped, totals.late);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stage::off_cpu::OffCpu;

    #[test]
    fn the_last_minute_holds_the_time_off_the_cpu_that_the_complete_ones_do_not() {
        let off = |ns, windows, stolen_ns| OffCpu { ns, windows, preempted_ns: Some(ns / 4), stolen_ns, asleep_ns: ns / 8 };
        let mut rep = Report::default();
        rep.minutes.push(Minute { index: 0, counts: Totals { windows: 6000, off_cpu: off(40_000_000, 12, Some(30_000_000)), ..Totals::default() } });
        rep.close_minutes(Totals { windows: 6100, off_cpu: off(41_000_000, 13, Some(35_000_000)), ..Totals::default() });
        assert_eq!(rep.minutes[1].counts.off_cpu, off(1_000_000, 1, Some(5_000_000)));
        // Only the host's share lost on the way (the thread moved to another CPU): the last
        // minute's is not known either, never a number made up.
        rep.close_minutes(Totals { windows: 6100, off_cpu: off(41_000_000, 13, None), ..Totals::default() });
        assert_eq!(rep.minutes.len(), 2);
        assert_eq!(rep.minutes[1].counts.off_cpu, off(1_000_000, 1, None));
        assert!(rep.minutes[1].detail().contains("not known"), "{}", rep.minutes[1].detail());
    }

    #[test]
    fn closing_again_with_later_totals_replaces_the_last_minute_so_the_minutes_add_up() {
        let t = |windows, dropped, late| Totals { windows, dropped, late, off_cpu: OffCpu::default() };
        let mut rep = Report::default();
        rep.minutes.push(Minute { index: 0, counts: t(6000, 2, 1) });
        // The observer closes with what it read as it finished ...
        rep.close_minutes(t(7364, 3, 1373 - 9));
        assert_eq!(rep.minutes.len(), 2);
        // ... and the daemon again once every stage has stopped: 9 windows and 9 late commands
        // more, in the same last minute, not in a third one nor lost.
        rep.close_minutes(t(7373, 3, 1373));
        assert_eq!(rep.minutes.len(), 2, "{:?}", rep.minutes);
        assert_eq!((rep.minutes[1].index, rep.minutes[1].counts), (1, t(1373, 1, 1372)));
        let sum = rep.minutes.iter().fold(t(0, 0, 0), |a, m| t(a.windows + m.counts.windows, a.dropped + m.counts.dropped, a.late + m.counts.late));
        assert_eq!((sum, rep.totals), (t(7373, 3, 1373), t(7373, 3, 1373)));
        assert_eq!((rep.dropped_windows, rep.late_commands), (3, 1373));
        // Nothing beyond the complete minutes: no empty last minute, and a later close that
        // finds nothing new leaves none either.
        let mut quiet = Report::default();
        quiet.minutes.push(Minute { index: 0, counts: t(6000, 0, 0) });
        quiet.close_minutes(t(6000, 0, 0));
        quiet.close_minutes(t(6000, 0, 0));
        assert_eq!(quiet.minutes.len(), 1);
    }

    #[test]
    fn keep_up_judges_whole_five_second_spans_and_says_when_the_verdict_changes() {
        let s = 1_000_000_000u64;
        let mut k = KeepUp::new(0);
        // Within the first span nothing is judged yet.
        assert_eq!(k.update(4 * s, 400, 50, 0), None);
        assert!(!k.changed());
        // 500 classified, 0 dropped, 5 late: 1 % -> keeping up.
        assert_eq!(k.update(5 * s, 500, 0, 5), None);
        // Next span: 400 more classified, 100 dropped: 20 % -> behind, and said once.
        let share = k.update(10 * s, 900, 100, 5).unwrap();
        assert!((share - 0.2).abs() < 1e-9, "{share}");
        assert!(k.changed());
        assert!(k.update(12 * s, 950, 100, 5).is_some() && !k.changed(), "the verdict holds between spans");
        // A clean span: recovered, and that is said too.
        assert_eq!(k.update(15 * s, 1400, 100, 5), None);
        assert!(k.changed());
        // Exactly 2 % is still keeping up.
        assert_eq!(k.update(20 * s, 1890, 110, 5), None);
    }

    #[test]
    fn the_suggested_hop_fits_the_engine_with_room_and_is_larger_than_the_one_in_force() {
        // 2000 samples/s: 0.5 ms a sample, steps of 20 samples (10 ms). An engine at p99 25 ms
        // needs 31.25 ms: 80 samples.
        assert_eq!(hop_that_fits(25.0, 0.5, 20), 80);
        // Exactly on a step: 24 ms * 1.25 = 30 ms = 60 samples.
        assert_eq!(hop_that_fits(24.0, 0.5, 20), 60);
        // An engine that fits the hop while something else is late: one step more, not the same.
        assert_eq!(hop_that_fits(2.0, 0.5, 20), 40);
        assert_eq!(hop_that_fits(2.0, 0.5, 25), 40);
        // Never past the configuration's limit, and no nonsense from an empty histogram.
        assert_eq!(hop_that_fits(5000.0, 0.5, 20), 2000);
        assert_eq!(hop_that_fits(f64::NAN, 0.5, 20), 40);
        assert_eq!(hop_that_fits(f64::INFINITY, 0.5, 20), 40);
        assert_eq!(hop_that_fits(10.0, 0.5, 2000), 2000);
        // An armband at 200 Hz (5 ms a sample): steps of one source chunk, 20 samples (100 ms).
        assert_eq!(hop_that_fits(25.0, 5.0, 2), 20);
        assert_eq!(hop_that_fits(25.0, 5.0, 20), 40);
    }
}
