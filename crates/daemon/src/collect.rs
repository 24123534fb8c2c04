//! Prompted recording: `daemon collect --out SESSION.mcap` tells the person what to do (the
//! gesture, which fingers flex, a countdown for hold and rest, repetition r of R and gesture g
//! of G) and records the live source with every sample labelled by the prompt, in the layout
//! that training, `daemon calibrate`, `daemon replay` and `source.kind = "file"` read.
//!
//! Labels: the frames of a hold are the prompted gesture, except the first `reaction` seconds
//! after the prompt (the person is still moving: transition, unlabelled); rest frames and the
//! first `reaction` seconds of a rest (the release) are unlabelled. Events: a `prompt` at every
//! step (its text, and the class for a hold), a `transition` where each unlabelled reaction
//! span starts, and a `trial` at the start of each repetition (its number), which is what
//! splits a session by repetition for training.
//!
//! With the simulated source the simulated subject performs the prompted gestures, reacting
//! [`SIM_REACTION_S`] after each prompt: that is how the tests check the labelling.

use std::io::IsTerminal;
use std::path::PathBuf;

use aggregator::FingerTable;
use emg_io::session_write::{SessionWriter, WriteOptions, Written};
use emg_io::sim::{Schedule, SimConfig, Simulator};
use emg_io::{Label, Source};

use crate::config::{Config, SourceKind};
use crate::emg_source::{LiveSource, ReadError};

/// How late the simulated subject follows a prompt, seconds.
pub const SIM_REACTION_S: f64 = 0.25;

/// `daemon collect`'s arguments: the protocol.
#[derive(Debug, Clone, clap::Args)]
pub struct CollectArgs {
    /// The session to write (MCAP).
    #[arg(long)]
    pub out: PathBuf,
    /// Gestures to prompt, by name or class number, comma-separated (default: every gesture
    /// of the look-up table).
    #[arg(long, value_delimiter = ',')]
    pub gestures: Vec<String>,
    /// Repetitions of every gesture.
    #[arg(long, default_value_t = 3)]
    pub reps: u32,
    /// Seconds each gesture is held.
    #[arg(long, default_value_t = 3.0)]
    pub hold: f64,
    /// Seconds of rest after each hold.
    #[arg(long, default_value_t = 2.0)]
    pub rest: f64,
    /// Seconds to get ready before the first prompt.
    #[arg(long, default_value_t = 3.0)]
    pub ready: f64,
    /// Seconds after each prompt change marked as transition (not labelled).
    #[arg(long, default_value_t = 0.5)]
    pub reaction: f64,
    /// Keep the gestures in table order in every repetition (default: shuffled per repetition).
    #[arg(long)]
    pub in_order: bool,
    /// Seed of the shuffle.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// One log line per prompt instead of the prompt screen.
    #[arg(long)]
    pub quiet: bool,
}

/// What one step asks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ask {
    /// Get ready (before the first prompt).
    Ready,
    /// Hold gesture `class`: repetition `rep` (0-based), the `index`-th gesture of it.
    Hold {
        /// The gesture.
        class: u8,
        /// Repetition, 0-based.
        rep: u32,
        /// Position in the repetition, 0-based.
        index: u32,
    },
    /// Relax.
    Rest,
}

/// One step of the protocol, in frames of the stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Step {
    /// What is asked.
    pub ask: Ask,
    /// First frame.
    pub start: u64,
    /// Frames.
    pub frames: u64,
}

/// A checked protocol: the steps on the stream's frame clock.
#[derive(Debug, Clone)]
pub struct Protocol {
    steps: Vec<Step>,
    reaction: u64,
    gestures: usize,
    reps: u32,
    rate: f64,
}

fn bad<T>(field: &str, reason: String) -> anyhow::Result<T> {
    anyhow::bail!("--{field}: {reason}")
}

impl Protocol {
    /// Builds the steps for a stream of `rate` frames per second; `table` names the gestures.
    pub fn new(args: &CollectArgs, table: &FingerTable, rate: f64) -> anyhow::Result<Protocol> {
        // Before any step is sized from it (the session writer refuses the same rates, later).
        if !(rate.is_finite() && rate > 0.0 && rate <= 1e6) {
            anyhow::bail!("the source delivers {rate} samples/s: a session holds a positive rate up to 1e6");
        }
        let secs = |field: &str, v: f64, min: f64| if v.is_finite() && v >= min && v <= 3600.0 { Ok(v) } else { bad(field, format!("must be in [{min}, 3600] seconds, found {v}")) };
        let hold = secs("hold", args.hold, 0.1)?;
        let rest = secs("rest", args.rest, 0.0)?;
        let ready = secs("ready", args.ready, 0.0)?;
        let reaction = secs("reaction", args.reaction, 0.0)?;
        if reaction >= hold {
            return bad("reaction", format!("{reaction} s leaves nothing of a {hold} s hold to label"));
        }
        if args.reps == 0 || args.reps > 1000 {
            return bad("reps", format!("must be in 1..=1000, found {}", args.reps));
        }
        let names: Vec<&str> = (0..table.len()).filter_map(|c| table.get(c).map(|g| g.name.as_str())).collect();
        let mut classes = Vec::new();
        for g in &args.gestures {
            let c = match g.trim().parse::<usize>() {
                Ok(c) if c < names.len() && c <= usize::from(u8::MAX) => c,
                Ok(c) => return bad("gestures", format!("class {c} is not in the look-up table (0..{})", names.len())),
                Err(_) => match names.iter().position(|n| n.eq_ignore_ascii_case(g.trim())) {
                    Some(c) => c,
                    None => return bad("gestures", format!("{g:?} is not a gesture of the look-up table ({})", names.join(", "))),
                },
            };
            if classes.contains(&(c as u8)) {
                return bad("gestures", format!("{g:?} is named twice"));
            }
            classes.push(c as u8);
        }
        if args.gestures.is_empty() {
            classes = (0..names.len().min(256) as u8).collect();
        }
        let frames = |s: f64| (s * rate).round() as u64;
        let mut steps = Vec::new();
        let mut at = 0u64;
        let mut push = |ask: Ask, n: u64| {
            if n > 0 {
                steps.push(Step { ask, start: at, frames: n });
                at += n;
            }
        };
        push(Ask::Ready, frames(ready));
        let mut rng = splitmix::SplitMix64(args.seed);
        for rep in 0..args.reps {
            let mut order = classes.clone();
            if !args.in_order {
                // Fisher-Yates with a small deterministic generator: the same seed, the same order.
                for i in (1..order.len()).rev() {
                    let j = (rng.next_u64() % (i as u64 + 1)) as usize;
                    order.swap(i, j);
                }
            }
            for (index, &class) in order.iter().enumerate() {
                push(Ask::Hold { class, rep, index: index as u32 }, frames(hold));
                push(Ask::Rest, frames(rest));
            }
        }
        Ok(Protocol { steps, reaction: frames(reaction), gestures: classes.len(), reps: args.reps, rate })
    }

    /// The steps in order.
    pub fn steps(&self) -> &[Step] {
        &self.steps
    }

    /// Frames in the whole protocol.
    pub fn total_frames(&self) -> u64 {
        self.steps.last().map_or(0, |s| s.start + s.frames)
    }

    /// The step of frame `f` (None after the end).
    pub fn step_at(&self, f: u64) -> Option<(usize, &Step)> {
        let i = self.steps.partition_point(|s| s.start + s.frames <= f);
        self.steps.get(i).map(|s| (i, s))
    }

    /// The label of frame `f`: the gesture inside a hold past its reaction span, else none.
    pub fn label_at(&self, f: u64) -> Label {
        match self.step_at(f) {
            Some((_, Step { ask: Ask::Hold { class, .. }, start, .. })) if f >= start + self.reaction => Some(*class),
            _ => None,
        }
    }

    /// What the simulated subject does: each prompt followed [`SIM_REACTION_S`] late.
    pub fn sim_script(&self) -> Vec<(Label, f64)> {
        let mut script = vec![(None, SIM_REACTION_S)];
        script.extend(self.steps.iter().map(|s| (if let Ask::Hold { class, .. } = s.ask { Some(class) } else { None }, s.frames as f64 / self.rate)));
        script
    }
}

/// What a prompted recording did.
#[derive(Debug, Clone)]
pub struct Collected {
    /// What the file holds.
    pub written: Written,
    /// Whether every step was recorded (false: stopped by Ctrl-C / SIGTERM or the source ended).
    pub complete: bool,
    /// Frames lost by the source (gaps), recorded as gaps.
    pub lost_frames: u64,
    /// Where the source knows the truth (the simulator): the share of labelled frames whose
    /// label is what the subject was doing.
    pub agreement: Option<f64>,
}

fn prompt_text(p: &Protocol, table: &FingerTable, step: &Step) -> (String, Option<i32>) {
    const FINGERS: [&str; 5] = ["thumb", "index", "middle", "ring", "little"];
    match step.ask {
        Ask::Ready => ("get ready: relax your hand".into(), None),
        Ask::Rest => ("rest: relax your hand".into(), None),
        Ask::Hold { class, rep, index } => {
            let g = table.get(usize::from(class));
            let name = g.map_or_else(|| format!("class {class}"), |g| g.name.clone());
            let flex: Vec<&str> = g.map(|g| g.fingers.values()).map_or_else(Vec::new, |v| FINGERS.iter().zip(v).filter(|(_, x)| *x >= 0.5).map(|(f, _)| *f).collect());
            let fingers = if flex.is_empty() { "no finger flexes".to_string() } else { format!("flex {}", flex.join(", ")) };
            (format!("repetition {} of {}, gesture {} of {}: {name} ({fingers})", rep + 1, p.reps, index + 1, p.gestures), Some(i32::from(class)))
        }
    }
}

/// What the prompt screen shows at frame `f`.
pub fn prompt_view(p: &Protocol, table: &FingerTable, f: u64) -> Option<crate::tui::PromptView> {
    let (i, step) = p.step_at(f)?;
    let next = p.steps.get(i + 1).map_or_else(|| "the end".to_string(), |s| prompt_text(p, table, s).0);
    Some(crate::tui::PromptView {
        text: prompt_text(p, table, step).0,
        verb: if matches!(step.ask, Ask::Hold { .. }) { "HOLD" } else { "RELAX" },
        fraction: (f - step.start) as f64 / step.frames.max(1) as f64,
        seconds_left: (step.start + step.frames).saturating_sub(f) as f64 / p.rate,
        step: (i + 1, p.steps.len()),
        session_left_s: p.total_frames().saturating_sub(f) as f64 / p.rate,
        next,
    })
}

/// Runs the protocol on the configured source and writes the session. The simulated source
/// performs the prompts; any other source (the EMG board, LSL, a file) is recorded as it comes.
pub fn collect(cfg: &Config, args: &CollectArgs) -> anyhow::Result<Collected> {
    crate::os::install_signal_handlers();
    cfg.validate("<configuration>")?;
    let table = match &cfg.table.path {
        Some(path) => FingerTable::load(path)?,
        None => FingerTable::default(),
    };
    let probe = LiveSource::open(cfg).map_err(|e| e.context("opening the EMG source (see [source] in the configuration)"))?;
    let info = probe.info().clone();
    let protocol = Protocol::new(args, &table, info.sample_rate_hz)?;
    let mut source: LiveSource = if cfg.source.kind == SourceKind::Sim {
        drop(probe);
        let sim = Simulator::new(SimConfig { subject_seed: cfg.source.subject_seed, session_seed: cfg.source.session_seed, schedule: Schedule::Script(protocol.sim_script()), ..SimConfig::default() })
            .map_err(|e| anyhow::anyhow!("simulator: {e}"))?;
        LiveSource::simulated(sim, cfg.source.realtime)
    } else {
        probe
    };
    let class_names: Vec<String> = (0..table.len()).filter_map(|c| table.get(c).map(|g| g.name.clone())).collect();
    let meta = std::collections::BTreeMap::from([
        (
            "protocol".to_string(),
            format!(
                "{} gestures x {} repetitions, hold {} s, rest {} s, ready {} s, reaction {} s, {}",
                protocol.gestures,
                args.reps,
                args.hold,
                args.rest,
                args.ready,
                args.reaction,
                if args.in_order { "in order".to_string() } else { format!("shuffled (seed {})", args.seed) }
            ),
        ),
        ("prompted".to_string(), "true".to_string()),
    ]);
    let opts = WriteOptions { class_names, source: format!("daemon collect: {}", source.describe()), metadata: meta, ..WriteOptions::default() };
    let mut writer = SessionWriter::create(&args.out, &info, &opts).map_err(|e| anyhow::anyhow!("{}: {e}", args.out.display()))?;
    let mut screen = if !args.quiet && std::io::stdout().is_terminal() { crate::tui::Screen::open().ok() } else { None };
    let live = screen.is_some();
    let c = info.channels;
    let (mut buf, mut truth) = (vec![0.0f32; 200 * c], vec![None; 200]);
    let mut labels: Vec<Label> = vec![None; 200];
    let (mut first_seq, mut expected) = (None::<u64>, 0u64);
    let (mut step_seen, mut lost, mut rep_seen) = (None::<usize>, 0u64, None::<u32>);
    let (mut agree, mut with_truth) = (0u64, 0u64);
    let mut last_draw = std::time::Instant::now() - std::time::Duration::from_secs(1);
    let total = protocol.total_frames();
    let mut complete = false;
    while !crate::os::shutdown_requested() {
        let chunk = match source.read(&mut buf, &mut truth) {
            Ok(Some(ch)) => ch,
            Ok(None) => break,
            Err(ReadError::Transient(e)) => {
                log::warn!("source: {e} (the frames it cost are recorded as a gap)");
                continue;
            }
            Err(ReadError::Fatal(why)) => {
                writer.finish().map_err(|e| anyhow::anyhow!("{}: {e}", args.out.display()))?;
                anyhow::bail!("the source failed: {why}; what was recorded before is in {}", args.out.display());
            }
        };
        let base = *first_seq.get_or_insert(chunk.first_seq);
        let f0 = chunk.first_seq.saturating_sub(base);
        if f0 > expected {
            lost += f0 - expected;
            writer.trial(rep_seen, &format!("resumed after {} lost frames", f0 - expected)).map_err(|e| anyhow::anyhow!("{}: {e}", args.out.display()))?;
        }
        expected = f0 + chunk.frames as u64;
        // Each run of frames within one step is appended on its own, so that the step's events
        // stand exactly where it starts.
        let mut i = 0usize;
        while i < chunk.frames {
            let f = f0 + i as u64;
            let Some((si, step)) = protocol.step_at(f) else { break };
            let n = ((step.start + step.frames - f) as usize).min(chunk.frames - i);
            if step_seen != Some(si) {
                step_seen = Some(si);
                if let Ask::Hold { rep, .. } = step.ask {
                    if rep_seen != Some(rep) {
                        rep_seen = Some(rep);
                        writer.trial(Some(rep), "").map_err(|e| anyhow::anyhow!("{}: {e}", args.out.display()))?;
                    }
                }
                let (text, class) = prompt_text(&protocol, &table, step);
                writer.event("prompt", &text, class).map_err(|e| anyhow::anyhow!("{}: {e}", args.out.display()))?;
                if protocol.reaction > 0 && !matches!(step.ask, Ask::Ready) {
                    writer
                        .event("transition", &format!("{:.2} s after the prompt, unlabelled", protocol.reaction as f64 / protocol.rate), None)
                        .map_err(|e| anyhow::anyhow!("{}: {e}", args.out.display()))?;
                }
                if !live {
                    crate::diag::out_line(format_args!("[{:7.1} s] {text}", f as f64 / protocol.rate));
                }
            }
            for k in 0..n {
                labels[k] = protocol.label_at(f + k as u64);
                if let (Some(l), Some(t)) = (labels[k], truth[i + k]) {
                    with_truth += 1;
                    agree += u64::from(l == t);
                } else if labels[k].is_some() && truth[i + k].is_none() && cfg.source.kind == SourceKind::Sim {
                    with_truth += 1; // labelled while the simulated subject rested: a disagreement
                }
            }
            writer.append(&buf[i * c..(i + n) * c], &labels[..n]).map_err(|e| anyhow::anyhow!("{}: {e}", args.out.display()))?;
            i += n;
        }
        if let Some(screen) = screen.as_mut() {
            if last_draw.elapsed() >= std::time::Duration::from_millis(100) {
                last_draw = std::time::Instant::now();
                if let Some(v) = prompt_view(&protocol, &table, expected) {
                    screen.draw(|f| crate::tui::render_prompt(f, &v));
                }
            }
        }
        if expected >= total {
            complete = true;
            break;
        }
    }
    drop(screen); // the terminal back before the summary
    let written = writer.finish().map_err(|e| anyhow::anyhow!("{}: {e}", args.out.display()))?;
    Ok(Collected { written, complete, lost_frames: lost, agreement: (with_truth > 0).then(|| agree as f64 / with_truth as f64) })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args() -> CollectArgs {
        CollectArgs { out: PathBuf::from("x.mcap"), gestures: vec![], reps: 2, hold: 1.0, rest: 0.5, ready: 1.0, reaction: 0.25, in_order: false, seed: 3, quiet: true }
    }

    #[test]
    fn the_protocol_labels_holds_past_the_reaction_and_nothing_else() {
        let table = FingerTable::default();
        let p = Protocol::new(&CollectArgs { gestures: vec!["Index".into(), "2".into()], ..args() }, &table, 100.0).unwrap();
        // ready 100 frames, then (hold 100, rest 50) x 2 gestures x 2 reps.
        assert_eq!(p.total_frames(), 100 + 4 * 150);
        assert_eq!(p.steps().len(), 1 + 8);
        let Ask::Hold { class, rep: 0, index: 0 } = p.steps()[1].ask else { panic!("{:?}", p.steps()[1]) };
        assert!(class == 1 || class == 2);
        assert_eq!(p.label_at(0), None); // ready
        assert_eq!(p.label_at(100), None); // reaction
        assert_eq!(p.label_at(124), None);
        assert_eq!(p.label_at(125), Some(class));
        assert_eq!(p.label_at(199), Some(class));
        assert_eq!(p.label_at(200), None); // rest
        assert_eq!(p.label_at(10_000), None); // past the end
                                              // Every gesture once per repetition.
        for rep in 0..2 {
            let mut got: Vec<u8> = p
                .steps()
                .iter()
                .filter_map(|s| match s.ask {
                    Ask::Hold { class, rep: r, .. } if r == rep => Some(class),
                    _ => None,
                })
                .collect();
            got.sort();
            assert_eq!(got, vec![1, 2]);
        }
        // The simulated subject follows 0.25 s late, for the same length.
        let script = p.sim_script();
        assert_eq!(script[0], (None, SIM_REACTION_S));
        assert!((script.iter().map(|s| s.1).sum::<f64>() - SIM_REACTION_S - 7.0).abs() < 1e-9);
    }

    #[test]
    fn the_prompt_screen_shows_what_the_protocol_asks_at_each_frame() {
        let table = FingerTable::default();
        let p = Protocol::new(&CollectArgs { gestures: vec!["Hand Close".into()], reps: 1, ..args() }, &table, 100.0).unwrap();
        let v = prompt_view(&p, &table, 150).unwrap(); // half-way through the hold
        assert_eq!(v.text, "repetition 1 of 1, gesture 1 of 1: Hand Close (flex thumb, index, middle, ring, little)");
        assert_eq!((v.verb, v.step, v.next.as_str()), ("HOLD", (2, 3), "rest: relax your hand"));
        assert!((v.fraction - 0.5).abs() < 1e-9 && (v.seconds_left - 0.5).abs() < 1e-9, "{v:?}");
        let mut t = ratatui::Terminal::new(ratatui::backend::TestBackend::new(100, 14)).unwrap();
        t.draw(|f| crate::tui::render_prompt(f, &v)).unwrap();
        let rows = crate::tui::rows(t.backend().buffer());
        assert!(rows.iter().any(|r| r.contains("Hand Close (flex thumb, index, middle, ring, little)")), "{rows:#?}");
        assert!(rows.iter().any(|r| r.contains("HOLD 0.5 s")), "{rows:#?}");
        assert_eq!(prompt_view(&p, &table, 10).unwrap().verb, "RELAX"); // getting ready
        assert!(prompt_view(&p, &table, 10_000).is_none());
    }

    #[test]
    fn the_shuffle_is_seeded_and_in_order_keeps_the_table_order() {
        let table = FingerTable::default();
        let holds =
            |a: &CollectArgs| -> Vec<u8> { Protocol::new(a, &table, 100.0).unwrap().steps().iter().filter_map(|s| if let Ask::Hold { class, .. } = s.ask { Some(class) } else { None }).collect() };
        assert_eq!(holds(&args()), holds(&args()));
        assert_ne!(holds(&args()), holds(&CollectArgs { seed: 4, ..args() }));
        assert_eq!(holds(&CollectArgs { in_order: true, reps: 1, ..args() }), (0..15).collect::<Vec<u8>>());
    }

    #[test]
    fn nonsense_protocols_are_refused_naming_the_flag() {
        let table = FingerTable::default();
        let err = |a: CollectArgs| Protocol::new(&a, &table, 2000.0).unwrap_err().to_string();
        assert_eq!(err(CollectArgs { reps: 0, ..args() }), "--reps: must be in 1..=1000, found 0");
        assert_eq!(err(CollectArgs { hold: f64::NAN, ..args() }), "--hold: must be in [0.1, 3600] seconds, found NaN");
        assert_eq!(err(CollectArgs { rest: -1.0, ..args() }), "--rest: must be in [0, 3600] seconds, found -1");
        assert_eq!(err(CollectArgs { reaction: 1.0, ..args() }), "--reaction: 1 s leaves nothing of a 1 s hold to label");
        assert!(err(CollectArgs { gestures: vec!["Fist".into()], ..args() }).starts_with("--gestures: \"Fist\" is not a gesture of the look-up table (Thumb, Index,"));
        assert_eq!(err(CollectArgs { gestures: vec!["15".into()], ..args() }), "--gestures: class 15 is not in the look-up table (0..15)");
        assert_eq!(err(CollectArgs { gestures: vec!["1".into(), "index".into()], ..args() }), "--gestures: \"index\" is named twice");
    }
}
