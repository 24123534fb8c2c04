//! The processing behind the stages, free of threads and IPC, so that the live pipeline and
//! `daemon replay` run exactly the same code.

use std::ops::ControlFlow;

use aggregator::{FifoSize, FingerTable, Rejection, Vote, Voter};
use emg_io::mcap_io::{RawChunkMsg, Session};
use emg_io::{Chunk, Continuity, SequenceCheck, StreamInfo, WindowConfig, Windower};

use crate::config::Config;
use crate::hop_adapt::HopStep;
use crate::model::{AnyModel, WindowClassifier};
use crate::payload::{FaultKind, CHUNK_FRAMES};

/// Signal checks on one window.
#[derive(Debug, Clone, Copy)]
pub struct SignalCheck {
    flat_mv: f32,
    rail_mv: f32,
    saturation_fraction: f32,
}

impl SignalCheck {
    /// From the safety configuration.
    pub fn new(cfg: &Config) -> Self {
        SignalCheck { flat_mv: cfg.safety.flat_uv / 1000.0, rail_mv: cfg.safety.rail_mv, saturation_fraction: cfg.safety.saturation_fraction }
    }

    /// The first fault in a channels-last window, with its channel.
    pub fn check(&self, window: &[f32], channels: usize) -> Option<(FaultKind, usize)> {
        let frames = window.len() / channels;
        for c in 0..channels {
            let (mut sum, mut sq, mut railed) = (0.0f64, 0.0f64, 0usize);
            for f in 0..frames {
                let v = window[f * channels + c];
                if !v.is_finite() {
                    return Some((FaultKind::NotANumber, c));
                }
                sum += v as f64;
                sq += (v as f64) * (v as f64);
                if v.abs() >= 0.99 * self.rail_mv {
                    railed += 1;
                }
            }
            let mean = sum / frames as f64;
            let std = (sq / frames as f64 - mean * mean).max(0.0).sqrt();
            if railed as f32 > self.saturation_fraction * frames as f32 {
                return Some((FaultKind::Saturation, c));
            }
            if std < self.flat_mv as f64 {
                return Some((FaultKind::FlatLine, c));
            }
        }
        None
    }
}

/// What feeding one chunk to a [`Classifier`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Fed {
    /// The chunk starts before the end of the previous one (replayed or reordered): it was
    /// refused, nothing else changed.
    pub backwards: bool,
    /// The chunk did not continue the previous one: the window history was reset before it.
    pub discontinuity: bool,
    /// The last window the chunk made due: its sequence number and the index of the chunk's
    /// frame it ends on. Its data is set aside for [`Classifier::classify`].
    pub due: Option<(u64, usize)>,
    /// Earlier windows of the chunk that `due` superseded.
    pub superseded: u64,
}

/// A recorded session's raw EMG fed to `clf` as the live source delivers it (chunks of at most
/// [`CHUNK_FRAMES`] frames), the hop changed at each of `hops` (in the order the live run's
/// automatic hop decided them, [`crate::replay::hop_steps`]): `at` sees what each chunk gave,
/// with the recorded chunk and the offset of the piece in it, and decides whether to classify;
/// `Break` ends the walk. The one loop of `daemon replay` and `daemon calibrate`.
pub fn feed_session<'s>(
    clf: &mut Classifier,
    session: &'s Session,
    hops: &[HopStep],
    mut at: impl FnMut(&mut Classifier, Fed, &'s RawChunkMsg, usize) -> anyhow::Result<ControlFlow<()>>,
) -> anyhow::Result<()> {
    let c = clf.channels();
    let frame_ns = 1e9 / clf.sample_rate_hz();
    let mut hops = hops.iter().peekable();
    for raw in session.raw() {
        for (k, piece) in raw.data.chunks(CHUNK_FRAMES * c).enumerate() {
            let off = k * CHUNK_FRAMES;
            let chunk = Chunk { frames: piece.len() / c, first_seq: raw.seq + off as u64, timestamp_ns: raw.timestamp_ns + (off as f64 * frame_ns).round() as u64 };
            // Each step where the live run decided it: before the chunk after the decision (two
            // decided before the same chunk: the later one stands, as live).
            while let Some(step) = hops.next_if(|s| s.decided_at <= chunk.first_seq) {
                clf.set_hop_from(*step);
            }
            let fed = clf.feed(&chunk, piece)?;
            if at(clf, fed, raw, off)?.is_break() {
                return Ok(());
            }
        }
    }
    Ok(())
}

/// What the classifier made of one window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Classified {
    /// Probabilities are in [`Classifier::probabilities`].
    Ok {
        /// Arg-max.
        class: usize,
    },
    /// The window failed a signal check and was not classified.
    Fault {
        /// What.
        kind: FaultKind,
        /// Channel.
        channel: usize,
    },
}

/// Stands in for the engine while [`Classifier::wrap_engine`] wraps it.
#[derive(Debug)]
struct NoEngine;

impl WindowClassifier for NoEngine {
    fn classify(&mut self, _: &[f32], _: &mut [f32]) -> bool {
        false
    }
    fn engine(&self) -> String {
        String::new()
    }
    fn asleep_for_workers(&self) -> std::time::Duration {
        std::time::Duration::ZERO
    }
}

/// Windowing, signal checks and the model (either family).
#[derive(Debug)]
pub struct Classifier {
    windower: Windower,
    engine: Box<dyn WindowClassifier>,
    sample_rate_hz: f64,
    check: SignalCheck,
    channels: usize,
    window: Vec<f32>,
    window_seq: u64,
    hop: u64,
    /// A hop change not yet reached ([`Classifier::set_hop_from`]).
    next_hop: Option<HopStep>,
    probs: Vec<f32>,
    sequence: SequenceCheck,
}

impl Classifier {
    /// Allocates everything once.
    pub fn new(cfg: &Config, model: &AnyModel) -> anyhow::Result<Self> {
        let desc = model.desc();
        let (channels, w) = (desc.channels, desc.window);
        // The windower offers every window; `push` keeps those ending on a multiple of the hop,
        // so window boundaries depend on the sample index only: the same after a gap, in a
        // recorder that joined late, and in replay.
        let windower = Windower::new(WindowConfig { window: w, hop: 1, decimate: 1 }, channels)?;
        let classes = desc.class_names.len();
        let model_rate = desc.sample_rate_hz;
        let engine = model.classifier(&cfg.model)?;
        let info = StreamInfo { channels, sample_rate_hz: model_rate, units: "mV".into() };
        Ok(Classifier {
            windower,
            engine,
            sample_rate_hz: model_rate,
            check: SignalCheck::new(cfg),
            channels,
            window: vec![0.0; w * channels],
            window_seq: 0,
            hop: cfg.window.hop.samples_at(model_rate) as u64,
            next_hop: None,
            probs: vec![0.0; classes],
            sequence: SequenceCheck::new(&info),
        })
    }

    /// Channels per frame.
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// Classes the model tells apart.
    pub fn classes(&self) -> usize {
        self.probs.len()
    }

    /// What runs the engine: the resolved kernel and precision, and the threads.
    pub fn engine(&self) -> String {
        self.engine.engine()
    }

    /// The model's sample rate.
    pub fn sample_rate_hz(&self) -> f64 {
        self.sample_rate_hz
    }

    /// Pushes one frame; returns the sequence number of a window that is now due (its data is
    /// copied aside; classify it with [`Classifier::classify`]). Windows end on the frames whose
    /// sequence number + 1 is a multiple of the hop.
    pub fn push(&mut self, seq: u64, frame: &[f32]) -> anyhow::Result<Option<u64>> {
        if let Some(step) = self.next_hop.filter(|s| seq >= s.from) {
            (self.hop, self.next_hop) = (step.samples.max(1) as u64, None);
        }
        let hop = self.hop;
        Ok(match self.windower.push(seq, frame)? {
            Some(w) if (w.last_seq + 1) % hop == 0 => {
                self.window.copy_from_slice(w.data);
                self.window_seq = w.last_seq;
                Some(w.last_seq)
            }
            _ => None,
        })
    }

    /// Forgets the window history (after a gap).
    pub fn reset(&mut self) {
        self.windower.reset();
    }

    /// Feeds one chunk of `chunk.frames` frames (`data`, channels-last): the step that the live
    /// inference stage and `daemon replay` both take, so that they decide alike. A chunk that
    /// does not continue the last one (a sequence gap, a clock jump) resets the window history
    /// first, so no window spans missing samples; one from the past is refused. Of the windows the chunk makes
    /// due, the last is set aside for [`Classifier::classify`]; earlier ones are superseded (a
    /// window classified late is worth nothing to the hand).
    pub fn feed(&mut self, chunk: &Chunk, data: &[f32]) -> anyhow::Result<Fed> {
        let c = self.channels;
        if data.len() != chunk.frames * c {
            anyhow::bail!("chunk at sample {}: {} samples for {} frames of {c} channels", chunk.first_seq, data.len(), chunk.frames);
        }
        let mut fed = Fed::default();
        if self.sequence.expected_seq().is_some_and(|n| chunk.first_seq < n) {
            fed.backwards = true; // a chunk from the past: not fed, the stream goes on after it
            return Ok(fed);
        }
        if self.sequence.check(chunk) != Continuity::Contiguous {
            fed.discontinuity = true;
            self.windower.reset();
        }
        for (i, frame) in data.chunks_exact(c).enumerate() {
            if let Some(wseq) = self.push(chunk.first_seq + i as u64, frame)? {
                fed.superseded += u64::from(fed.due.is_some());
                fed.due = Some((wseq, i));
            }
        }
        Ok(fed)
    }

    /// Only the signal checks of the last due window.
    pub fn check_only(&self) -> Option<(FaultKind, usize)> {
        self.check.check(&self.window, self.channels)
    }

    /// Checks and classifies the last due window.
    pub fn classify(&mut self) -> Classified {
        if let Some((kind, channel)) = self.check.check(&self.window, self.channels) {
            return Classified::Fault { kind, channel };
        }
        // Shapes were fixed at construction, so the run cannot fail.
        if !self.engine.classify(&self.window, &mut self.probs) {
            return Classified::Fault { kind: FaultKind::StageStall, channel: 0 };
        }
        // A model that is finite on its load probes can still overflow on a window they did
        // not cover: a fault of its own (the hand goes to its safe state), named, not a vote.
        let mut best = 0;
        for (i, p) in self.probs.iter().enumerate() {
            if !p.is_finite() {
                return Classified::Fault { kind: FaultKind::ModelOutput, channel: 0 };
            }
            if *p > self.probs[best] {
                best = i;
            }
        }
        Classified::Ok { class: best }
    }

    /// The engine's time per window over `runs` runs (after one to warm up) on the window
    /// buffer as it stands, for start-up decisions: the automatic hop ([`crate::hop::Hop`]) and
    /// watchdog ([`Config::watchdog_for`]). Not for the hot path: it allocates the list of times.
    pub fn timing(&mut self, runs: usize) -> crate::hop::EngineTiming {
        let _ = self.engine.classify(&self.window, &mut self.probs);
        let mut times: Vec<std::time::Duration> = (0..runs.max(1))
            .map(|_| {
                let t = std::time::Instant::now();
                let _ = self.engine.classify(&self.window, &mut self.probs);
                t.elapsed()
            })
            .collect();
        times.sort_unstable();
        crate::hop::EngineTiming { median: times[times.len() / 2], runs: times.len() }
    }

    /// Sets the hop (samples, at least one), before the first chunk: the automatic hop is
    /// chosen once the engine has been timed.
    pub fn set_hop(&mut self, samples: usize) {
        self.hop = samples.max(1) as u64;
    }

    /// Changes the hop from sample `step.from` on: windows ending there or later end every
    /// `step.samples` samples (the automatic hop while running, and replay following it). A
    /// step not yet reached is replaced.
    pub fn set_hop_from(&mut self, step: HopStep) {
        self.next_hop = Some(step);
    }

    /// The hop in force, samples.
    pub fn hop(&self) -> usize {
        self.hop as usize
    }

    /// The time this thread has slept so far waiting for the engine's other threads.
    pub fn asleep_for_workers(&self) -> std::time::Duration {
        self.engine.asleep_for_workers()
    }

    /// Probabilities of the last classified window.
    pub fn probabilities(&self) -> &[f32] {
        &self.probs
    }

    /// The engine, wrapped by `wrap` (fault injection).
    pub fn wrap_engine(&mut self, wrap: impl FnOnce(Box<dyn WindowClassifier>) -> Box<dyn WindowClassifier>) {
        let placeholder: Box<dyn WindowClassifier> = Box::new(NoEngine);
        self.engine = wrap(std::mem::replace(&mut self.engine, placeholder));
    }

    /// Replaces the model (hot reload): a new engine of either family, built off the hot path
    /// by the caller, which checked that its window, rate, units and classes are unchanged.
    pub fn set_engine(&mut self, engine: Box<dyn WindowClassifier>) {
        self.engine = engine;
    }
}

/// The voter and the look-up table.
#[derive(Debug)]
pub struct Decision {
    voter: Voter,
    table: FingerTable,
    classes: usize,
}

impl Decision {
    /// From the configuration, for a model whose classes are `class_names` (in its output order).
    /// The look-up table must have the same classes in the same order: it maps a class index to
    /// fingers, so a model whose gestures come in another order (or other gestures) would move
    /// the fingers of other gestures. Refused naming the table, the model and the first
    /// difference; a table with rows no class reaches is another model's table and refused too.
    pub fn new(cfg: &Config, class_names: &[String]) -> anyhow::Result<Self> {
        let classes = class_names.len();
        // Checked whether or not rejection is on: a rest class the model does not have is a
        // configuration written for another model.
        let rest = match &cfg.voter.rest_class {
            None => None,
            Some(name) => Some(
                class_names
                    .iter()
                    .position(|c| c.trim() == name.trim())
                    .ok_or_else(|| anyhow::anyhow!("voter.rest_class is {name:?}; the model {} has no such class (its classes: {})", cfg.model.path.display(), class_names.join(", ")))?,
            ),
        };
        let mut voter = Voter::new(FifoSize::new(cfg.voter.fifo)?, classes)?;
        if cfg.voter.reject_below > 0.0 {
            let r = match rest {
                Some(c) => Rejection::to_class(cfg.voter.reject_below, c)?,
                None => Rejection::relax(cfg.voter.reject_below)?,
            };
            voter = voter.with_rejection(r)?;
        }
        let table = match &cfg.table.path {
            Some(p) => FingerTable::load(p)?,
            None => FingerTable::default(),
        };
        let which = cfg.table.path.as_ref().map_or_else(|| "the built-in look-up table (Table VI; [table] path sets another)".to_string(), |p| format!("look-up table {}", p.display()));
        let model = cfg.model.path.display();
        if table.len() != classes {
            anyhow::bail!("{which} has {} classes, the model {model} has {classes}: the table needs one row per class of the model, in the model's order", table.len());
        }
        let rows = table.rows().iter().map(|g| g.name.as_str());
        if let Some((i, (row, class))) = rows.zip(class_names).enumerate().find(|(_, (row, class))| *row != class.trim()) {
            anyhow::bail!(
                "{which}: class {i} is {row:?} where the model {model} has {class:?}; the table maps classes by index, so the fingers would follow other gestures (give the table the model's classes in the model's order)"
            );
        }
        Ok(Decision { voter, table, classes })
    }

    /// Classes voted on.
    pub fn classes(&self) -> usize {
        self.classes
    }

    /// Votes on a classified window's probabilities and maps the result to fingers.
    pub fn decide(&mut self, probs: &[f32]) -> anyhow::Result<(Vote, [f32; 5])> {
        let vote = self.voter.push_probabilities(probs)?;
        // An uncertain window (rejected, no rest class) relaxes the hand: it moves no finger.
        let fingers = if vote.uncertain { [0.0; 5] } else { self.table.command(vote.class).map(|c| c.values()).unwrap_or([0.0; 5]) };
        Ok((vote, fingers))
    }

    /// After a fault: the FIFO must not carry windows from before it.
    pub fn reset(&mut self) {
        self.voter.reset();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use emg_cnn::Model;
    use std::sync::Arc;

    /// The look-up table maps class indices to fingers: a model whose classes are other
    /// gestures, or the same in another order, or fewer, is refused at start, naming the first
    /// difference, as a reload of such a file is.
    #[test]
    fn the_table_must_have_the_model_s_classes_in_its_order() {
        let cfg = Config::default();
        let paper: Vec<String> = emg_cnn::PAPER_CLASSES.map(String::from).to_vec();
        assert_eq!(Decision::new(&cfg, &paper).unwrap().classes(), 15);
        let mut swapped = paper.clone();
        swapped.swap(3, 4);
        let e = Decision::new(&cfg, &swapped).unwrap_err().to_string();
        assert!(e.starts_with("the built-in look-up table") && e.contains(r#"class 3 is "Ring" where the model "#) && e.contains(r#"has "Little""#), "{e}");
        let e = Decision::new(&cfg, &paper[..5]).unwrap_err().to_string();
        assert!(e.contains("has 15 classes, the model") && e.contains("has 5"), "{e}");
        // A table file of the model's classes in its order is taken.
        let path = std::env::temp_dir().join(format!("emg-decide-table-{}.toml", std::process::id()));
        let mut t = String::new();
        for (i, n) in swapped.iter().enumerate() {
            t.push_str(&format!("[[class]]\nid = {i}\nname = {n:?}\nfingers = [0.0, 0.0, 0.0, 0.0, {}]\n", if i == 3 { 1.0 } else { 0.0 }));
        }
        std::fs::write(&path, t).unwrap();
        let mut c = cfg.clone();
        c.table.path = Some(path.clone());
        assert!(Decision::new(&c, &swapped).is_ok());
        let e = Decision::new(&c, &paper).unwrap_err().to_string();
        assert!(e.starts_with(&format!("look-up table {}: class 3 is \"Little\"", path.display())), "{e}");
        let _ = std::fs::remove_file(path);
    }

    /// A rest class the model does not have is refused whether or not rejection is on (off, it
    /// would have waited for the day someone turns rejection on); it is named, not numbered.
    #[test]
    fn a_rest_class_outside_the_model_is_refused() {
        let paper: Vec<String> = emg_cnn::PAPER_CLASSES.map(String::from).to_vec();
        for reject_below in [0.0, 0.6] {
            let mut cfg = Config::default();
            cfg.voter.reject_below = reject_below;
            cfg.voter.rest_class = Some("Rest".into());
            let e = Decision::new(&cfg, &paper).unwrap_err().to_string();
            assert!(e.starts_with("voter.rest_class is \"Rest\"; the model ") && e.contains("has no such class (its classes: Thumb, "), "{e}");
            cfg.voter.rest_class = Some("Ring".into());
            assert!(Decision::new(&cfg, &paper).is_ok());
        }
    }

    /// Rejection turned on without a rest class: a rejected window moves no finger (the hand
    /// relaxes). Before, rest_class defaulted to 0, the shipped model's "Thumb", and every
    /// uncertain window flexed the thumb.
    #[test]
    fn a_rejected_window_without_a_rest_class_relaxes_the_hand() {
        let paper: Vec<String> = emg_cnn::PAPER_CLASSES.map(String::from).to_vec();
        let mut cfg = Config::default();
        cfg.voter.reject_below = 0.9;
        let mut d = Decision::new(&cfg, &paper).unwrap();
        let mut unsure = [0.04f32; 15];
        unsure[0] = 0.44; // Thumb, below the threshold
        for _ in 0..5 {
            let (v, fingers) = d.decide(&unsure).unwrap();
            assert!(v.uncertain && v.rejected);
            assert_eq!(fingers, [0.0; 5], "an uncertain window moved a finger");
        }
        let mut sure = [0.0f32; 15];
        sure[9] = 1.0; // Hand Close
        let (v, fingers) = d.decide(&sure).unwrap();
        assert_eq!((v.class, v.uncertain), (9, false));
        assert_eq!(fingers, [1.0; 5]);
    }

    /// A model finite on its load probes that overflows on a window they did not cover (one
    /// sample near the f32 limit, under the saturation fraction) is a fault of its own, named,
    /// not a vote on NaN probabilities (before: "rejected IPC messages" downstream, and between
    /// them a uniform output drove class 0).
    #[test]
    fn a_non_finite_model_output_is_a_fault_of_its_own() {
        let mut cfg = Config::default();
        cfg.model.threads = 1.into();
        cfg.safety.saturation_fraction = 0.5;
        // The tiny fixture's architecture with every weight 2 and no biases: finite on the load
        // probes (10 mV), infinite logits (and a NaN softmax) once a sample nears the f32 limit.
        let tiny = Model::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../emg-cnn/tests/fixtures/tiny.safetensors")).unwrap();
        let shapes = emg_cnn::expected_tensors(tiny.plan());
        let values: Vec<Vec<f32>> = shapes.iter().map(|(n, s)| vec![if n.ends_with("weight") { 2.0 } else { 0.0 }; s.iter().product()]).collect();
        let model = Model::from_tensors(tiny.spec().clone(), |name| {
            let i = shapes.iter().position(|(n, _)| n == name)?;
            Some(emg_cnn::TensorRef { shape: &shapes[i].1, data: &values[i] })
        })
        .unwrap();
        let mut clf = Classifier::new(&cfg, &AnyModel::Network(Arc::new(model))).unwrap();
        let c = clf.channels();
        let mut data: Vec<f32> = (0..20 * c).map(|i| 0.2 * ((i * 7919 % 97) as f32 / 97.0 - 0.5)).collect();
        let chunk = Chunk { frames: 20, first_seq: 0, timestamp_ns: 0 };
        assert!(clf.feed(&chunk, &data).unwrap().due.is_some());
        assert!(matches!(clf.classify(), Classified::Ok { .. }), "a plain window classifies");
        data[19 * c] = f32::MAX;
        let next = Chunk { frames: 20, first_seq: 20, timestamp_ns: 100_000_000 };
        assert!(clf.feed(&next, &data).unwrap().due.is_some());
        match clf.classify() {
            Classified::Fault { kind, .. } => assert_eq!(kind, FaultKind::ModelOutput),
            Classified::Ok { class } => panic!("classified as {class} with probabilities {:?}", clf.probabilities()),
        }
    }

    #[test]
    fn feed_refuses_a_chunk_from_the_past_and_resets_on_a_gap() {
        let mut cfg = Config::default();
        cfg.model.threads = 1.into();
        let model = AnyModel::load(&cfg.model.path).unwrap();
        let mut clf = Classifier::new(&cfg, &model).unwrap();
        let c = clf.channels();
        let data = vec![0.1f32; 20 * c];
        let chunk = |first_seq: u64| Chunk { frames: 20, first_seq, timestamp_ns: first_seq * 500_000 };
        assert_eq!(clf.feed(&chunk(0), &data).unwrap(), Fed::default());
        assert!(!clf.feed(&chunk(20), &data).unwrap().discontinuity);
        let past = clf.feed(&chunk(10), &data).unwrap();
        assert!(past.backwards && !past.discontinuity && past.due.is_none(), "{past:?}");
        // Refused without moving the expected position: the next chunk continues the stream.
        assert_eq!(clf.feed(&chunk(40), &data).unwrap(), Fed::default());
        assert!(clf.feed(&chunk(100), &data).unwrap().discontinuity, "a gap resets");
    }
}
