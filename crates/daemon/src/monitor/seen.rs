//! What the observer takes from each service: the report's statistics, the latest state the
//! view shows, and each message into the recording (where there is one).

use emg_io::mcap_io::{EventMsg, FingersMsg, McapIoError, PredictionMsg, Recorder, VoteMsg};
use emg_io::{Chunk, StreamInfo};

use super::report::Report;
use crate::payload::*;
use crate::recording::Recording;
use crate::stage::deadlines::{Minute, Totals};
use crate::stage::off_cpu::{OffCpu, Window};

/// Publish times of recent predictions, by window, to pair them with their commands. After a
/// long wait the observer drains a backlog of predictions (up to the 256 its buffer holds)
/// before it reads their commands. A window's seq is a multiple of the hop minus one, so the
/// ring's length is a prime above the largest hop (2000): every slot is used.
const PAIRED: usize = 2053;

/// The gesture name of class `c` from the model's `class_names`, `-` for none.
pub(super) fn name(names: &[String], c: i64) -> &str {
    usize::try_from(c).ok().and_then(|c| names.get(c)).map_or("-", |s| s.as_str())
}

/// Writes to the recording where there is one.
fn record(rec: &mut Option<Recording>, f: impl FnOnce(&mut Recorder) -> Result<(), McapIoError>) -> anyhow::Result<()> {
    rec.as_mut().map_or(Ok(()), |r| r.write(f))
}

/// The observer's state between messages.
pub(super) struct Seen<'a> {
    class_names: &'a [String],
    /// Whether the inference stage's counters are read in this process (`daemon --sim`) rather
    /// than learnt from its health messages (a separate recorder).
    own_counters: bool,
    /// The stream's frame period, from the rate every raw chunk carries (until the first one:
    /// the shipped model's 2 kHz, used for nothing but the deadline of commands before it).
    pub(super) frame_ns: f64,
    rate_hz: f64,
    /// Channels of the latest raw chunk.
    pub(super) channels: usize,
    /// Per-channel RMS, smoothed over chunks.
    pub(super) activity: [f32; MAX_CHANNELS],
    last_label: i16,
    pub(super) last_pred: i64,
    pub(super) last_vote: i64,
    pub(super) last_truth: i64,
    pub(super) hand: HandState,
    pred_published: [(u64, u64); PAIRED],
    /// The fault in force, per publishing stage (see `Health`).
    pub(super) fault_now: [u32; 4],
    /// Every timestamp in the recording is stream time (ns since the stream's first sample);
    /// monotonic times (hand states, health events) are mapped through the latest raw chunk's
    /// publish time, so that an in-process and a separate recorder write the same time base.
    wall_minus_stream: Option<u64>,
    /// The deadline totals as last seen (a separate process: from the inference stage's health).
    pub(super) last_totals: Totals,
    /// The reload counts as last seen; the first report only sets them (a recorder that joins
    /// late records changes, not the daemon's history).
    recorded_reloads: Option<(u64, u64)>,
    /// The stream's next frame after the last raw chunk received.
    next_seq: Option<u64>,
    /// The inference stage's hop in force (samples, first sample), once it has said it.
    pub(super) hop: Option<(u32, u64)>,
    /// The first frame this observer received.
    first_seq: Option<u64>,
}

impl<'a> Seen<'a> {
    pub(super) fn new(class_names: &'a [String], own_counters: bool) -> Seen<'a> {
        Seen {
            class_names,
            own_counters,
            frame_ns: 1e9 / emg_cnn::ModelSpec::table1().sample_rate_hz,
            rate_hz: 0.0,
            channels: 0,
            activity: [0.0; MAX_CHANNELS],
            last_label: i16::MIN,
            last_pred: -1,
            last_vote: -1,
            last_truth: -1,
            hand: HandState { time_ns: 0, ingest_ns: 0, command_ns: 0, applied_ns: 0, output: [0.0; 5], positions: [0.0; 5], safe: 3, hand_errors: 0 },
            pred_published: [(u64::MAX, 0); PAIRED],
            fault_now: [0; 4],
            wall_minus_stream: None,
            last_totals: Totals { off_cpu: OffCpu::UNKNOWN, ..Totals::default() },
            recorded_reloads: None,
            next_seq: None,
            hop: None,
            first_seq: None,
        }
    }

    /// The model's class names.
    pub(super) fn class_names(&self) -> &'a [String] {
        self.class_names
    }

    /// Monotonic time `wall` as stream time (0 before the first raw chunk).
    pub(super) fn to_stream(&self, wall: u64) -> u64 {
        self.wall_minus_stream.map_or(0, |o| wall.saturating_sub(o))
    }

    /// An event into the recording at monotonic time `wall`.
    pub(super) fn event(&self, rec: &mut Option<Recording>, wall: u64, kind: &str, detail: String) -> anyhow::Result<()> {
        let timestamp_ns = self.to_stream(wall);
        record(rec, |w| w.event(&EventMsg { timestamp_ns, kind: kind.into(), detail, label: None }))
    }

    /// A raw chunk (`foreign`: from a publisher that is not the daemon's source stage).
    pub(super) fn raw(&mut self, r: &RawFrames, foreign: bool, now: u64, rep: &mut Report, rec: &mut Option<Recording>) -> anyhow::Result<()> {
        let rate_ok = r.sample_rate_hz.is_finite() && r.sample_rate_hz > 0.0 && (self.rate_hz == 0.0 || r.sample_rate_hz == self.rate_hz);
        if foreign || r.frames as usize > CHUNK_FRAMES || r.channels == 0 || r.channels as usize > MAX_CHANNELS || !rate_ok {
            rep.rejected += 1;
            return Ok(());
        }
        (self.rate_hz, self.frame_ns) = (r.sample_rate_hz, 1e9 / r.sample_rate_hz);
        if let Some(next) = self.next_seq.filter(|&n| r.seq > n) {
            rep.frames_missing += r.seq - next;
        }
        self.next_seq = Some(r.seq.saturating_add(u64::from(r.frames)));
        self.first_seq.get_or_insert(r.seq);
        rep.ipc_hop.add(now.saturating_sub(r.published_ns));
        self.wall_minus_stream = Some(r.published_ns.saturating_sub(r.stream_ns + ((r.frames.max(1) - 1) as f64 * self.frame_ns) as u64));
        let (c, frames) = (r.channels as usize, r.frames as usize);
        self.channels = c;
        for (ch, a) in self.activity.iter_mut().enumerate().take(c) {
            let ms: f32 = (0..frames).map(|i| r.data[i * c + ch].powi(2)).sum::<f32>() / r.frames.max(1) as f32;
            *a = 0.9 * *a + 0.1 * ms.sqrt();
        }
        record(rec, |w| {
            let info = StreamInfo { channels: c, sample_rate_hz: r.sample_rate_hz, units: "mV".into() };
            let labels: Vec<Option<u8>> = r.labels[..frames].iter().map(|&l| u8::try_from(l).ok()).collect();
            let chunk = Chunk { frames, first_seq: r.seq, timestamp_ns: r.stream_ns };
            w.raw(&info, &chunk, &r.data[..frames * c], &labels)
        })?;
        if rec.is_some() && r.labels[0] != self.last_label {
            self.last_label = r.labels[0];
            let detail = name(self.class_names, self.last_label as i64).to_string();
            let label = Some(self.last_label as i32);
            record(rec, |w| w.event(&EventMsg { timestamp_ns: r.stream_ns, kind: "label".into(), detail, label }))?;
        }
        Ok(())
    }

    /// A prediction (`foreign`: not from the daemon's inference stage).
    pub(super) fn prediction(&mut self, p: &Prediction, foreign: bool, rep: &mut Report, rec: &mut Option<Recording>) -> anyhow::Result<()> {
        if foreign || p.classes as usize > MAX_CLASSES || p.classes == 0 {
            rep.rejected += 1;
            return Ok(());
        }
        if p.fault != 0 {
            return Ok(()); // a window not classified (signal fault): health says which
        }
        rep.predictions += 1;
        rep.inference_stage.add(p.published_ns.saturating_sub(p.ingest_ns));
        rep.inference_wake.add(p.received_ns.saturating_sub(p.ingest_ns));
        rep.engine.add(p.compute_ns);
        if p.compute_ns > rep.slowest_window.0 {
            let preempted = (p.preempted_ns != u64::MAX).then_some(p.preempted_ns);
            rep.slowest_window = (p.compute_ns, Window { off_ns: p.off_cpu_ns, preempted_ns: preempted, asleep_ns: p.asleep_ns });
        }
        self.pred_published[(p.window_seq % PAIRED as u64) as usize] = (p.window_seq, p.published_ns);
        self.last_pred = p.class as i64;
        self.last_truth = p.truth as i64;
        if p.truth >= 0 {
            rep.predictions_labelled += 1;
            rep.predictions_correct += u64::from(p.class as i32 == p.truth);
        }
        record(rec, |w| w.prediction(&PredictionMsg { timestamp_ns: p.stream_ns, window_seq: p.window_seq, class: p.class, probabilities: p.probabilities[..p.classes as usize].to_vec() }))
    }

    /// A vote.
    pub(super) fn vote(&mut self, v: &Vote, rep: &mut Report, rec: &mut Option<Recording>) -> anyhow::Result<()> {
        // An uncertain vote relaxed the hand: shown as no class, and never correct.
        self.last_vote = if v.uncertain != 0 { -1 } else { v.class as i64 };
        if v.truth >= 0 {
            rep.votes_labelled += 1;
            rep.votes_correct += u64::from(v.uncertain == 0 && v.class as i32 == v.truth);
        }
        record(rec, |w| w.vote(&VoteMsg { timestamp_ns: v.stream_ns, class: v.class, majority: v.majority != 0, uncertain: v.uncertain != 0 }))
    }

    /// A finger command (`foreign`: not from the daemon's decision stage).
    pub(super) fn command(&mut self, c: &Command, foreign: bool, rep: &mut Report, rec: &mut Option<Recording>) -> anyhow::Result<()> {
        if foreign {
            rep.rejected += 1;
            return Ok(());
        }
        if c.fault != 0 {
            return Ok(());
        }
        rep.latency.add(c.published_ns.saturating_sub(c.ingest_ns));
        let (seq, published) = self.pred_published[(c.window_seq % PAIRED as u64) as usize];
        if seq == c.window_seq {
            rep.decision_stage.add(c.published_ns.saturating_sub(published));
        }
        record(rec, |w| w.command(&FingersMsg::new(c.stream_ns, c.fingers)))
    }

    /// A hand state.
    pub(super) fn hand(&mut self, h: &HandState, rep: &mut Report, rec: &mut Option<Recording>) -> anyhow::Result<()> {
        if h.command_ns != 0 && h.command_ns != self.hand.command_ns {
            rep.hand_stage.add(h.applied_ns.saturating_sub(h.command_ns));
            rep.to_hand.add(h.applied_ns.saturating_sub(h.ingest_ns));
        }
        self.hand = *h;
        rep.hand_samples += 1;
        rep.safe_samples += u64::from(h.safe != 0);
        rep.last_output = h.output;
        rep.hand_errors = h.hand_errors;
        rep.peak_position = h.positions.iter().fold(rep.peak_position, |m, p| m.max(*p));
        let at = self.to_stream(h.time_ns);
        record(rec, |w| w.position(&FingersMsg::new(at, h.positions)))
    }

    /// A stage's health: the inference stage's counters (in a separate recorder), reloads, the
    /// per-minute ledger, and faults as they start and end.
    pub(super) fn health(&mut self, h: &Health, rep: &mut Report, rec: &mut Option<Recording>) -> anyhow::Result<()> {
        let Some(stage) = Stage::from_code(h.stage) else { return Ok(()) };
        if stage == Stage::Inference {
            self.inference_health(h, rep, rec)?;
        }
        let was = self.fault_now[stage as usize];
        if h.fault == was {
            return Ok(());
        }
        let kind = FaultKind::from_code(h.fault);
        let stalled = Stage::from_code(h.stalled);
        if h.fault != 0 {
            *rep.faults.entry(kind.name()).or_default() += 1;
            if let Some(st) = stalled {
                *rep.stalls.entry(st.name()).or_default() += 1;
            }
        }
        let (k, detail) = match (h.fault != 0, stalled) {
            (true, Some(st)) => ("fault", format!("{}: the {} stage stopped producing; hand in its safe state", kind.name(), st.name())),
            (true, None) if h.channel >= 0 => ("fault", format!("{} on channel {}", kind.name(), h.channel)),
            (true, None) => ("fault", kind.name().to_string()),
            (false, _) => ("recovered", format!("{} stage: good again after {}", stage.name(), FaultKind::from_code(was).name())),
        };
        if rec.is_some() {
            self.event(rec, h.time_ns, k, detail)?;
        }
        self.fault_now[stage as usize] = h.fault;
        Ok(())
    }

    fn inference_health(&mut self, h: &Health, rep: &mut Report, rec: &mut Option<Recording>) -> anyhow::Result<()> {
        if !self.own_counters {
            // A separate process learns the inference stage's counters from its metrics.
            rep.dropped_windows = h.dropped_windows;
            rep.dropped_chunks = h.dropped_chunks;
            rep.late_commands = h.late_commands;
            rep.rejected = rep.rejected.max(h.rejected);
            let off_cpu = OffCpu::from_fields(h.off_cpu);
            self.last_totals = Totals { windows: h.windows, dropped: h.dropped_windows, late: h.late_commands, off_cpu };
        }
        if Some((h.reloads, h.reload_failures)) != self.recorded_reloads {
            // The recording says where the model changed (or a reload was refused).
            if rec.is_some() && self.recorded_reloads.is_some() {
                self.event(rec, h.time_ns, "reload", format!("model reloads: {} swapped in, {} refused (since the daemon started)", h.reloads, h.reload_failures))?;
            }
            self.recorded_reloads = Some((h.reloads, h.reload_failures));
            if !self.own_counters {
                rep.reloads = (h.reloads, h.reload_failures);
            }
        }
        // The first report is judged once a raw chunk has come (the recording's start).
        if h.hop != 0 && self.hop != Some((h.hop, h.hop_from)) && (self.hop.is_some() || self.first_seq.is_some()) {
            // The automatic hop changed: the recording says where (replay changes it there too).
            // So does the first report a late-joining recorder reads, where the hop in force
            // starts at or after its first chunk: it holds windows of the hop before.
            let change = crate::hop_adapt::HopChange::from_code(h.hop_change);
            let news = match self.hop {
                Some(_) => change.is_some(),
                None => h.hop_from != 0 && self.first_seq.is_some_and(|f| h.hop_from >= f),
            };
            if news {
                let step = crate::hop_adapt::HopStep { from: h.hop_from, samples: h.hop as usize, decided_at: h.hop_decided_at };
                let decided = change.map(|change| crate::hop_adapt::Decided {
                    change,
                    samples: h.hop as usize,
                    missed: h.hop_missed,
                    windows: h.hop_windows,
                    engine: std::time::Duration::from_secs_f64(f64::from(h.hop_engine_us.max(0.0)) / 1e6),
                });
                let joined = "in force as this recorder joined";
                let detail = step.detail(1e9 / self.frame_ns, &decided.map_or(joined.to_string(), |d| d.why()));
                let secs = self.to_stream(h.time_ns) as f64 / 1e9;
                rep.hop_changes += 1;
                rep.hop_last = Some(format!("{secs:.0} s: {detail}"));
                let ms = h.hop as f64 * self.frame_ns / 1e6;
                rep.hop_view = Some(format!("hop {ms:.0} ms since {secs:.0} s: {}", decided.map_or(joined.to_string(), |d| d.short())));
                self.event(rec, h.time_ns, crate::hop_adapt::HopStep::EVENT, detail)?;
            }
            self.hop = Some((h.hop, h.hop_from));
        }
        if h.minute != u32::MAX && rep.minutes.last().is_none_or(|m| h.minute > m.index) {
            let off_cpu = OffCpu::from_fields(h.minute_off_cpu);
            let m = Minute { index: h.minute, counts: Totals { windows: h.minute_windows, dropped: h.minute_dropped, late: h.minute_late, off_cpu } };
            rep.minutes.push(m);
            if rec.is_some() {
                self.event(rec, h.time_ns, "deadlines", format!("minute {}: {}", m.index + 1, m.detail()))?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hop_adapt::HopChange;

    /// The inference stage's report of a hop of 80 samples from sample 4020, decided at 4000
    /// (`change`: the change's code, which every report after it carries; `None` as a report of
    /// an older daemon would).
    fn hop_report(change: Option<HopChange>) -> Health {
        let mut h = Health::event(Stage::Inference, FaultKind::None, -1, None);
        (h.hop, h.hop_from, h.hop_decided_at) = (80, 4020, 4000);
        h.hop_change = change.map_or(0, HopChange::code);
        h
    }

    #[test]
    fn a_recorder_that_joins_just_before_a_hop_takes_effect_still_counts_the_change() {
        let names = vec!["rest".to_string()];
        for change in [Some(HopChange::Lengthened), None] {
            // Joined at sample 3900: its recording holds windows of the hop before sample 4020.
            let mut seen = Seen::new(&names, false);
            seen.first_seq = Some(3900);
            let mut rep = Report::default();
            seen.health(&hop_report(change), &mut rep, &mut None).unwrap();
            assert_eq!(rep.hop_changes, 1, "{change:?}");
            assert!(rep.hop_last.as_deref().is_some_and(|l| l.contains("hop 80 samples from sample 4020 decided at sample 4000")), "{:?}", rep.hop_last);
            // The live view's line says it within a usual terminal's width.
            let view = rep.hop_view.clone().unwrap();
            assert!(view.starts_with("hop 40 ms since ") && view.len() <= 78, "{view}");
            // Joined after the step took effect: its whole recording is at the new hop.
            let mut seen = Seen::new(&names, false);
            seen.first_seq = Some(5000);
            let mut rep = Report::default();
            seen.health(&hop_report(change), &mut rep, &mut None).unwrap();
            assert_eq!(rep.hop_changes, 0, "{change:?}");
        }
        // The start hop (from sample 0) is no change.
        let mut seen = Seen::new(&names, false);
        seen.first_seq = Some(0);
        let mut rep = Report::default();
        let mut h = hop_report(None);
        h.hop_from = 0;
        seen.health(&h, &mut rep, &mut None).unwrap();
        assert_eq!(rep.hop_changes, 0);
        // A report before any raw chunk decides nothing yet: the next one, with the recording's
        // first chunk known, does.
        let mut seen = Seen::new(&names, false);
        let mut rep = Report::default();
        seen.health(&hop_report(Some(HopChange::Lengthened)), &mut rep, &mut None).unwrap();
        assert_eq!((rep.hop_changes, seen.hop), (0, None));
        seen.first_seq = Some(9000);
        seen.health(&hop_report(Some(HopChange::Lengthened)), &mut rep, &mut None).unwrap();
        assert_eq!((rep.hop_changes, seen.hop), (0, Some((80, 4020))), "a step before the recording's start is no change in it");
    }
}
