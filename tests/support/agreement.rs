//! bf16 against f32 on simulated subjects: the windows the daemon classifies (200 samples,
//! ending on multiples of the hop), each classified by an f32 and a bf16 session, each
//! precision's probabilities pushed through its own n = 5 voter as the decision stage does.
//!
//! Shared by `examples/bf16_agreement.rs` (the release-mode figure for the model card) and
//! `bf16_agreement.rs` (the smaller test in the normal suite).

// A test fails by panicking: unwrap, expect and panic are its asserts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
#![allow(dead_code)]

use std::sync::Arc;

use aggregator::{FifoSize, Voter};
use emg_cnn::{Kernel, Model, Precision, Session, SessionConfig};
use emg_io::sim::{Schedule, SimConfig, Simulator};
use emg_io::{Label, Source, WindowConfig, Windower};

/// What to simulate.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Simulator subject seeds.
    pub subjects: Vec<u64>,
    /// Session seed = this + subject seed (a sitting none of the training sessions used).
    pub session_offset: u64,
    /// Windows classified per subject.
    pub windows_per_subject: usize,
    /// Hop in samples (20 = 10 ms at 2 kHz, the daemon's default).
    pub hop: u64,
    /// FIFO size of the voter.
    pub fifo: usize,
    /// Windows per engine call (1 = as the daemon runs).
    pub batch: usize,
    /// Zero every window the bf16 session sees (a negative control: a broken bf16 path).
    pub break_bf16: bool,
    /// The reduced precision compared with f32 (`Bf16`, or `Int8`); the fields and lines
    /// named bf16 below are this precision's.
    pub precision: Precision,
}

/// Counts for one precision.
#[derive(Debug, Clone, Copy, Default)]
pub struct Scores {
    /// Windows whose arg-max is the true gesture (of the labelled windows).
    pub correct: u64,
    /// Voted decisions equal to the true gesture (of the labelled windows).
    pub voted_correct: u64,
}

/// Everything measured.
#[derive(Debug, Clone, Default)]
pub struct Report {
    /// Kernels that ran (f32, bf16), as resolved by the sessions.
    pub kernels: (String, String),
    /// Windows classified.
    pub windows: u64,
    /// Windows lying inside one gesture hold (all samples carry the same label).
    pub labelled: u64,
    /// Windows where both precisions' arg-max agree.
    pub argmax_agree: u64,
    /// Windows where both voters decide the same class.
    pub voted_agree: u64,
    /// Largest |p_f32 - p_bf16| over every window and class.
    pub max_prob_diff: f32,
    /// Largest f32 top-1 minus top-2 probability among the windows where the arg-maxes differ
    /// (how close to a tie the disagreements are).
    pub max_disagree_margin: f32,
    /// Windows whose f32 top-1 and top-2 probabilities are within 0.05 (near-ties).
    pub near_ties: u64,
    /// f32, bf16.
    pub scores: (Scores, Scores),
    /// Per subject: (subject, windows, argmax agreements, voted agreements).
    pub per_subject: Vec<(u64, u64, u64, u64)>,
    /// The reduced precision's name, for the printout.
    pub reduced: String,
}

fn pct(a: u64, b: u64) -> f64 {
    100.0 * a as f64 / b.max(1) as f64
}

impl Report {
    /// Arg-max agreement, percent.
    pub fn argmax_pct(&self) -> f64 {
        pct(self.argmax_agree, self.windows)
    }
    /// Voted-decision agreement, percent.
    pub fn voted_pct(&self) -> f64 {
        pct(self.voted_agree, self.windows)
    }
    /// Window accuracy (f32, bf16), percent of labelled windows.
    pub fn accuracy_pct(&self) -> (f64, f64) {
        (pct(self.scores.0.correct, self.labelled), pct(self.scores.1.correct, self.labelled))
    }
    /// Voted accuracy (f32, bf16), percent of labelled windows.
    pub fn voted_accuracy_pct(&self) -> (f64, f64) {
        (pct(self.scores.0.voted_correct, self.labelled), pct(self.scores.1.voted_correct, self.labelled))
    }

    /// A few lines for humans.
    pub fn print(&self) {
        let r = &self.reduced;
        println!("kernels: f32 = {}, {r} = {}", self.kernels.0, self.kernels.1);
        for &(s, n, a, v) in &self.per_subject {
            println!("  subject {s:>3}: {n} windows, argmax agreement {:.3} %, voted agreement {:.3} %", pct(a, n), pct(v, n));
        }
        println!("windows: {} ({} inside one gesture hold)", self.windows, self.labelled);
        println!("argmax agreement: {} / {} = {:.3} %", self.argmax_agree, self.windows, self.argmax_pct());
        println!("voted (n = 5) agreement: {} / {} = {:.4} %", self.voted_agree, self.windows, self.voted_pct());
        let (a32, a16) = self.accuracy_pct();
        let (v32, v16) = self.voted_accuracy_pct();
        println!("window accuracy: f32 {a32:.2} %, {r} {a16:.2} %");
        println!("voted accuracy:  f32 {v32:.2} %, {r} {v16:.2} %");
        println!("max |p_f32 - p_{r}|: {:.3e}", self.max_prob_diff);
        println!("largest f32 top-2 margin where the arg-maxes differ: {:.3e} (windows with a margin below 0.05: {})", self.max_disagree_margin, self.near_ties);
    }
}

/// Top-1 minus top-2 probability.
fn margin(p: &[f32]) -> f32 {
    let (mut a, mut b) = (f32::NEG_INFINITY, f32::NEG_INFINITY);
    for &v in p {
        if v > a {
            b = a;
            a = v;
        } else if v > b {
            b = v;
        }
    }
    a - b
}

fn argmax(p: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in p.iter().enumerate() {
        if v > p[best] {
            best = i;
        }
    }
    best
}

/// The daemon's simulated subject (random holds of 3-6 s, no rest), 2 kHz, 8 channels.
pub fn sim_config(subject: u64, session: u64) -> SimConfig {
    SimConfig { subject_seed: subject, session_seed: session, schedule: Schedule::Random { hold_s: (3.0, 6.0), rest_s: 0.0, count: None }, ..SimConfig::default() }
}

/// Runs the plan on `model`.
pub fn run(model: &Arc<Model>, plan: &Plan) -> Report {
    let cfg = |precision| SessionConfig { threads: 1, max_batch: plan.batch, precision, kernel: Kernel::Auto };
    let mut f32s = Session::try_new(Arc::clone(model), cfg(Precision::F32)).expect("f32 session");
    let mut bf16 = Session::try_new(Arc::clone(model), cfg(plan.precision)).expect("reduced-precision session");
    let resolved = |s: &Session| format!("{:?}", s.config().resolve().expect("resolved"));
    let name = format!("{:?}", plan.precision).to_lowercase();
    let mut report = Report { kernels: (resolved(&f32s), resolved(&bf16)), reduced: name, ..Report::default() };

    let spec = model.spec();
    let (time, channels, classes) = (spec.input.time, spec.input.channels, model.num_classes());
    let mut voters = [0, 1].map(|_| Voter::new(FifoSize::new(plan.fifo).expect("odd FIFO"), classes).expect("voter"));
    let mut input = vec![0.0f32; plan.batch * time * channels];
    let mut input16 = vec![0.0f32; plan.batch * time * channels];
    let mut labels: Vec<Option<usize>> = vec![None; plan.batch];
    let (mut p32, mut p16) = (vec![0.0f32; plan.batch * classes], vec![0.0f32; plan.batch * classes]);

    for &subject in &plan.subjects {
        let mut sim = Simulator::new(sim_config(subject, plan.session_offset + subject)).expect("simulator");
        assert_eq!(sim.info().channels, channels, "simulator and model channels");
        let mut windower = Windower::new(WindowConfig { window: time, hop: 1, decimate: 1 }, channels).expect("windower");
        voters.iter_mut().for_each(Voter::reset);
        let mut frames = vec![0.0f32; 4000 * channels];
        let mut frame_labels: Vec<Label> = vec![None; 4000];
        // Label of every frame so far (a window is labelled when its first and last frames
        // carry the same gesture: holds are >= 3 s and consecutive gestures differ).
        let mut history: Vec<Label> = Vec::new();
        let (mut done, mut pending) = (0usize, 0usize);
        let (mut agree, mut vagree) = (0u64, 0u64);
        'stream: while let Some(chunk) = sim.read(&mut frames, &mut frame_labels).expect("infallible") {
            for i in 0..chunk.frames {
                let seq = chunk.first_seq + i as u64;
                history.push(frame_labels[i]);
                let Some(w) = windower.push(seq, &frames[i * channels..(i + 1) * channels]).expect("frame") else { continue };
                if (w.last_seq + 1) % plan.hop != 0 {
                    continue;
                }
                let (first, last) = (history[w.first_seq as usize], history[w.last_seq as usize]);
                labels[pending] = match (first, last) {
                    (Some(a), Some(b)) if a == b => Some(a as usize),
                    _ => None,
                };
                let n = time * channels;
                input[pending * n..(pending + 1) * n].copy_from_slice(w.data);
                pending += 1;
                if pending < plan.batch && done + pending < plan.windows_per_subject {
                    continue;
                }
                let b = pending;
                f32s.run(&input[..b * n], b, &mut p32[..b * classes]).expect("f32 run");
                if plan.break_bf16 {
                    input16[..b * n].iter_mut().for_each(|x| *x = 0.0);
                } else {
                    input16[..b * n].copy_from_slice(&input[..b * n]);
                }
                bf16.run(&input16[..b * n], b, &mut p16[..b * classes]).expect("bf16 run");
                for j in 0..b {
                    let (a, c) = (&p32[j * classes..(j + 1) * classes], &p16[j * classes..(j + 1) * classes]);
                    for (x, y) in a.iter().zip(c) {
                        report.max_prob_diff = report.max_prob_diff.max((x - y).abs());
                    }
                    let (k32, k16) = (argmax(a), argmax(c));
                    let v32 = voters[0].push_probabilities(a).expect("f32 vote").class;
                    let v16 = voters[1].push_probabilities(c).expect("bf16 vote").class;
                    agree += (k32 == k16) as u64;
                    let m = margin(a);
                    report.near_ties += (m < 0.05) as u64;
                    if k32 != k16 {
                        report.max_disagree_margin = report.max_disagree_margin.max(m);
                    }
                    vagree += (v32 == v16) as u64;
                    if let Some(l) = labels[j] {
                        report.labelled += 1;
                        report.scores.0.correct += (k32 == l) as u64;
                        report.scores.1.correct += (k16 == l) as u64;
                        report.scores.0.voted_correct += (v32 == l) as u64;
                        report.scores.1.voted_correct += (v16 == l) as u64;
                    }
                }
                done += b;
                pending = 0;
                if done >= plan.windows_per_subject {
                    break 'stream;
                }
            }
        }
        report.windows += done as u64;
        report.argmax_agree += agree;
        report.voted_agree += vagree;
        report.per_subject.push((subject, done as u64, agree, vagree));
    }
    report
}

/// The shipped model.
pub fn shipped_model() -> Arc<Model> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/table1-sim.safetensors");
    Arc::new(Model::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display())))
}
