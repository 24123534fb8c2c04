//! `daemon fit`: a person's own classical model from their labelled sessions, in seconds on the
//! controller itself. Windows are cut as `emg_hand.train` cuts them (every hop, first and last
//! frame of one gesture, no frame lost between) and held as their features, not as samples (a
//! window's 68 features are a twelfth of its 1,600 samples); of each gesture's holds every
//! third is held out and scored, then the written model is fitted on every window.

use std::path::{Path, PathBuf};
use std::time::Instant;

use aggregator::FingerTable;
use emg_classical::{ClassicalModel, Classifier, FeatureSet, FitConfig, ModelInfo};
use emg_io::mcap_io::{read_session, Session};

use crate::config::Config;

/// What `daemon fit` takes.
#[derive(Debug, Clone, clap::Args)]
pub struct FitArgs {
    /// Labelled sessions (`daemon collect`, `import-csv`, `emg_hand.write_session`).
    #[arg(required = true)]
    pub sessions: Vec<PathBuf>,
    /// The model file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace `--out` if it exists.
    #[arg(long)]
    pub overwrite: bool,
    /// Window features: log_td_cov (default) or hudgins_td.
    #[arg(long, default_value = "log_td_cov")]
    pub features: String,
    /// Discriminant: lda (default) or qda.
    #[arg(long, default_value = "lda")]
    pub classifier: String,
    /// Covariance shrinkage towards the diagonal, in [0, 1].
    #[arg(long, default_value_t = 0.05)]
    pub shrinkage: f64,
    /// Window length, ms (the paper's 100 ms).
    #[arg(long, default_value_t = 100.0)]
    pub window_ms: f64,
    /// Later sessions to score the written model on (not fitted on).
    #[arg(long)]
    pub eval_session: Vec<PathBuf>,
}

/// The features of labelled windows of some sessions, back to back.
#[derive(Debug, Default)]
struct Windows {
    features: Vec<f64>,
    labels: Vec<usize>,
    /// The hold each window belongs to (a run of windows one hop apart with one label).
    holds: Vec<usize>,
    /// The sequence number of each window's first frame.
    starts: Vec<u64>,
}

/// What a fit did.
#[derive(Debug)]
pub struct FitReport {
    /// The model written.
    pub model: ClassicalModel,
    /// Windows fitted on.
    pub windows: usize,
    /// Held-out windows: how they were chosen, (windows right, windows), fitted on the rest.
    pub held_out: Option<(Split, (usize, usize))>,
    /// Each `--eval-session`: (windows right, windows).
    pub later: Vec<(PathBuf, usize, usize)>,
    /// Seconds the final fit took.
    pub fit_s: f64,
}

impl FitReport {
    /// The lines `daemon fit` prints.
    pub fn lines(&self, out: &Path) -> Vec<String> {
        let m = &self.model;
        let pct = |(r, n): (usize, usize)| if n == 0 { "no windows".to_string() } else { format!("{:.1} % of {n} windows", 100.0 * r as f64 / n as f64) };
        let mut l = vec![format!(
            "fitted {} on {} ({} features) to {} windows of {} classes in {:.2} s; wrote {}",
            m.fit.classifier.name(),
            m.fit.features.name(),
            m.discriminant.features(),
            self.windows,
            m.discriminant.present.iter().filter(|p| **p).count(),
            self.fit_s,
            out.display()
        )];
        match self.held_out {
            Some((Split::Holds, h)) => l.push(format!("held-out holds (every third hold of each gesture, fitted on the others): {}", pct(h))),
            Some((Split::Tails, h)) => l.push(format!("held-out hold tails (the last third of every hold, fitted on the first two thirds; no gesture was held three times): {}", pct(h))),
            None => l.push("held out: nothing (every hold is shorter than three windows)".into()),
        }
        for (p, r, n) in &self.later {
            l.push(format!("{}: {}", p.display(), pct((*r, *n))));
        }
        l
    }
}

/// Fits, scores and writes the model (see the module).
pub fn fit(cfg: &Config, args: &FitArgs) -> anyhow::Result<FitReport> {
    let features = FeatureSet::parse(&args.features).ok_or_else(|| anyhow::anyhow!("--features: {:?} is not a feature set ({})", args.features, FeatureSet::ALL.map(FeatureSet::name).join(", ")))?;
    let classifier =
        Classifier::parse(&args.classifier).ok_or_else(|| anyhow::anyhow!("--classifier: {:?} is not a classifier ({})", args.classifier, Classifier::ALL.map(Classifier::name).join(", ")))?;
    if !(0.0..=1.0).contains(&args.shrinkage) {
        anyhow::bail!("--shrinkage: must be in [0, 1], found {}", args.shrinkage);
    }
    if !(args.window_ms.is_finite() && args.window_ms > 0.0) {
        anyhow::bail!("--window-ms: must be a positive number of milliseconds, found {}", args.window_ms);
    }
    if args.out.exists() && !args.overwrite {
        anyhow::bail!("--out {}: the file exists (give --overwrite to replace it)", args.out.display());
    }
    if let Some(p) = args.eval_session.iter().find(|e| args.sessions.iter().any(|t| same_file(e, t))) {
        anyhow::bail!("--eval-session {} is also a training session: its score would be the training accuracy, not a later sitting's", p.display());
    }
    if let Some(p) = args.sessions.iter().chain(&args.eval_session).find(|p| same_file(p, &args.out)) {
        anyhow::bail!("--out {} is the session {}: it would be overwritten", args.out.display(), p.display());
    }
    let fit = FitConfig { features, classifier, shrinkage: args.shrinkage, ..FitConfig::default() };
    let table = match &cfg.table.path {
        Some(path) => FingerTable::load(path)?,
        None => FingerTable::default(),
    };
    let table_names: Vec<String> = (0..table.len()).filter_map(|c| table.get(c).map(|g| g.name.clone())).collect();
    let mut stream: Option<(usize, f64, Vec<String>, PathBuf)> = None;
    let mut all = Windows::default();
    let mut sources = Vec::new();
    let mut ex: Option<(emg_classical::Extractor, usize)> = None;
    for p in &args.sessions {
        let (session, c, fs, names) = open(p, &table_names)?;
        let hop = cfg.window.hop.samples_at(fs);
        match &stream {
            None => {
                if c > crate::payload::MAX_CHANNELS || names.len() > crate::payload::MAX_CLASSES {
                    anyhow::bail!(
                        "{}: {c} channels and {} classes; the daemon runs at most {} channels and {} classes",
                        p.display(),
                        names.len(),
                        crate::payload::MAX_CHANNELS,
                        crate::payload::MAX_CLASSES
                    );
                }
                let window = (args.window_ms * fs / 1000.0).round() as usize;
                let probe = ModelInfo { class_names: names.clone(), sample_rate_hz: fs, units: "mV".into(), channels: c, window, hop, sources: vec![] };
                let e = ClassicalModel::extractor_for(&probe, &fit).map_err(|e| anyhow::anyhow!("{}: --window-ms {} ({window} frames at {fs} Hz), --hop {hop}: {e}", p.display(), args.window_ms))?;
                ex = Some((e, window));
                stream = Some((c, fs, names.clone(), p.clone()));
            }
            Some((c0, fs0, names0, p0)) => {
                if (c, fs) != (*c0, *fs0) {
                    anyhow::bail!("{}: {c} channels at {fs} Hz, {} has {c0} at {fs0} Hz: one model fits one stream", p.display(), p0.display());
                }
                if &names != names0 {
                    anyhow::bail!("{}: its classes ({}) differ from those of {} ({})", p.display(), names.join(", "), p0.display(), names0.join(", "));
                }
            }
        }
        let Some((e, window)) = ex.as_mut() else { anyhow::bail!("no session given") };
        let holds_before = all.holds.iter().max().map_or(0, |h| h + 1);
        windows_of(&session, p, *window, hop, holds_before, names.len(), e, &mut all)?;
        sources.push(format!("{} ({})", p.display(), crate::fingerprint::file_fingerprint(p)));
    }
    let (Some((channels, rate, class_names, _)), Some((mut ex, window))) = (stream, ex) else { anyhow::bail!("no session given") };
    let hop = cfg.window.hop.samples_at(rate);
    if all.labels.is_empty() {
        anyhow::bail!(
            "no labelled windows of {window} frames in {}: fitting needs the gesture held in /emg/raw's labels",
            args.sessions.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
        );
    }
    let info = ModelInfo { class_names: class_names.clone(), sample_rate_hz: rate, units: "mV".into(), channels, window, hop, sources };
    let d = ex.len();
    let (held, split) = held_out(&all, class_names.len(), window as u64);
    let pick = |which: Part| {
        let (mut f, mut l) = (Vec::new(), Vec::new());
        for (i, _) in held.iter().enumerate().filter(|(_, h)| **h == which) {
            f.extend_from_slice(&all.features[i * d..(i + 1) * d]);
            l.push(all.labels[i]);
        }
        (f, l)
    };
    let held_out = if held.contains(&Part::Held) {
        let (tf, tl) = pick(Part::Train);
        let (vf, vl) = pick(Part::Held);
        let m = ClassicalModel::fit_features(info.clone(), fit, &tf, &tl).map_err(|e| anyhow::anyhow!("fitting on the windows kept for training: {e}"))?;
        Some((split, score(&m, &vf, &vl)))
    } else {
        None
    };
    let t0 = Instant::now();
    let model = ClassicalModel::fit_features(info, fit, &all.features, &all.labels)?;
    let fit_s = t0.elapsed().as_secs_f64();
    let mut later = Vec::new();
    for p in &args.eval_session {
        let (session, c, fs, names) = open(p, &table_names)?;
        if (c, fs) != (channels, rate) || names != class_names {
            anyhow::bail!("--eval-session {}: {c} channels at {fs} Hz with classes {}; the model takes {channels} at {rate} Hz with {}", p.display(), names.join(", "), class_names.join(", "));
        }
        let mut w = Windows::default();
        windows_of(&session, p, window, hop, 0, names.len(), &mut ex, &mut w)?;
        let (r, n) = score(&model, &w.features, &w.labels);
        later.push((p.clone(), r, n));
    }
    model.save(&args.out)?;
    Ok(FitReport { windows: all.labels.len(), model, held_out, later, fit_s })
}

/// How the held-out windows were chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    /// Every third hold of each gesture (as `emg_hand.train --split hold`).
    Holds,
    /// The last third of every hold, where no gesture was held three times (`--split tail`).
    Tails,
}

/// Which part of the held-out split a window is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Part {
    Train,
    Held,
    /// Overlaps both (a window across a hold's cut): in neither.
    Neither,
}

/// Which windows are held out: every third hold of each gesture where some gesture was held
/// three times or more; else the last third of every hold's frames, with the windows that
/// straddle the cut in neither part (no held-out window shares a frame with a training one).
fn held_out(w: &Windows, classes: usize, window: u64) -> (Vec<Part>, Split) {
    let mut part = vec![Part::Train; w.labels.len()];
    let mut any = false;
    for k in 0..classes {
        let mut holds: Vec<usize> = w.labels.iter().zip(&w.holds).filter(|(l, _)| **l == k).map(|(_, h)| *h).collect();
        holds.dedup();
        for h in holds.iter().skip(2).step_by(3) {
            any = true;
            w.holds.iter().zip(part.iter_mut()).filter(|(x, _)| *x == h).for_each(|(_, v)| *v = Part::Held);
        }
    }
    if any {
        return (part, Split::Holds);
    }
    let mut i = 0;
    while i < w.holds.len() {
        let n = w.holds[i..].iter().take_while(|h| **h == w.holds[i]).count();
        let (first, last) = (w.starts[i], w.starts[i + n - 1] + window);
        let cut = first + (last - first) * 2 / 3;
        for (p, &start) in part[i..i + n].iter_mut().zip(&w.starts[i..i + n]) {
            *p = if start >= cut {
                Part::Held
            } else if start + window <= cut {
                Part::Train
            } else {
                Part::Neither
            };
        }
        i += n;
    }
    (part, Split::Tails)
}

/// (windows whose arg-max is their label, windows), from their features.
fn score(m: &ClassicalModel, features: &[f64], labels: &[usize]) -> (usize, usize) {
    let d = m.discriminant.features();
    let mut scratch = vec![0.0; 2 * d + m.discriminant.classes()];
    let right = features.chunks_exact(d).zip(labels).filter(|(f, l)| m.classify_features(f, &mut scratch) == **l).count();
    (right, labels.len())
}

/// The session's channels, rate and class names (its `class_names` metadata, else the
/// configured look-up table's), refused when damaged, when the channels or rate disagree inside
/// it, or when it holds other units than the model will take (mV).
fn open(p: &Path, table_names: &[String]) -> anyhow::Result<(Session, usize, f64, Vec<String>)> {
    let s = read_session(p)?;
    crate::replay::refuse_damaged(&s, p, "fitted on")?;
    let d = match emg_io::session_desc::SessionDesc::of(&s) {
        Err(emg_io::session_desc::DescError::NoRaw) => anyhow::bail!("{}: no raw EMG (/emg/raw) to fit on", p.display()),
        r => r.map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?,
    };
    let names = d.class_names.unwrap_or_else(|| table_names.to_vec());
    Ok((s, d.channels, d.sample_rate_hz, names))
}

/// Appends the features of the session's windows: every `hop` frames, `window` frames whose
/// first and last carry one gesture label and with no frame lost between them (a sequence gap,
/// or a sequence that goes back: a restarted source).
#[allow(clippy::too_many_arguments)]
fn windows_of(s: &Session, p: &Path, window: usize, hop: usize, hold0: usize, classes: usize, ex: &mut emg_classical::Extractor, out: &mut Windows) -> anyhow::Result<()> {
    let c = ex.channels();
    let (mut data, mut labels, mut seqs) = (Vec::new(), Vec::new(), Vec::new());
    for r in s.raw() {
        data.extend_from_slice(&r.data);
        labels.extend_from_slice(&r.labels);
        seqs.extend((0..u64::from(r.frames)).map(|i| r.seq + i));
    }
    if let Some((i, l)) = labels.iter().enumerate().find(|(_, l)| **l >= 0 && **l as usize >= classes) {
        anyhow::bail!("{}: frame {} is labelled class {l}; the session names {classes} classes", p.display(), seqs[i]);
    }
    let d = ex.len();
    let mut hold = hold0;
    let mut last: Option<(usize, i16)> = None;
    let mut start = 0;
    while start + window <= labels.len() {
        let end = start + window - 1;
        let (a, b) = (labels[start], labels[end]);
        if a >= 0 && a == b && seqs[end].checked_sub(seqs[start]) == Some((window - 1) as u64) {
            if last.is_some_and(|(s0, l0)| s0 + hop != start || l0 != a) {
                hold += 1;
            }
            last = Some((start, a));
            let at = out.features.len();
            out.features.resize(at + d, 0.0);
            ex.compute(&data[start * c..(end + 1) * c], &mut out.features[at..]);
            out.labels.push(a as usize);
            out.holds.push(hold);
            out.starts.push(seqs[start]);
        }
        start += hop;
    }
    Ok(())
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (std::fs::canonicalize(a), std::fs::canonicalize(b)) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// With fewer than three holds a gesture, the last third of every hold is held out, and no
    /// held-out window shares a frame with a training one (counting windows instead let the
    /// training windows before the cut overlap the held-out ones by up to 180 of 200 frames).
    #[test]
    fn held_out_tails_share_no_frame_with_training_windows() {
        let (window, hop) = (200u64, 20u64);
        let mut w = Windows::default();
        for (hold, base) in [(0usize, 0u64), (1, 10_000)] {
            for i in 0..30 {
                w.labels.push(hold);
                w.holds.push(hold);
                w.starts.push(base + i * hop);
            }
        }
        let (part, split) = held_out(&w, 2, window);
        assert_eq!(split, Split::Tails);
        for (i, p) in part.iter().enumerate() {
            for (j, q) in part.iter().enumerate() {
                if (*p, *q) == (Part::Held, Part::Train) {
                    let (a, b) = (w.starts[i], w.starts[j]);
                    assert!(a >= b + window || b >= a + window, "held window {i} at {a} overlaps training window {j} at {b}");
                }
            }
        }
        // A 780-frame hold: the cut at frame 520; 4 windows start after it, 17 end before it.
        assert_eq!((part.iter().filter(|p| **p == Part::Held).count(), part.iter().filter(|p| **p == Part::Train).count()), (8, 34), "{part:?}");
    }

    /// A session whose sequence numbers go back (a restarted source joined on) is cut without a
    /// panic (a debug build overflowed the subtraction): no window spans the restart.
    #[test]
    fn a_sequence_that_restarts_cuts_no_window_across_it() {
        use emg_io::mcap_io::{RawChunkMsg, Recovery, SessionMessage};
        let chunk = |seq: u64| RawChunkMsg {
            seq,
            timestamp_ns: seq * 500_000,
            sample_rate_hz: 2000.0,
            channels: 1,
            frames: 100,
            data: (0..100).map(|i| ((i * 37 % 11) as f32 - 5.0) * 0.01).collect(),
            labels: vec![0; 100],
            mean_abs: vec![0.0],
        };
        let s = Session {
            messages: vec![(0, SessionMessage::Raw(chunk(1000))), (0, SessionMessage::Raw(chunk(0)))],
            metadata: Default::default(),
            recovery: Recovery { file_bytes: 0, readable_bytes: 0, complete: true, finished: true, damaged: vec![] },
        };
        let mut ex = emg_classical::Extractor::new(FeatureSet::HudginsTd, 50, 1, 0.005).unwrap();
        let mut w = Windows::default();
        windows_of(&s, Path::new("s.mcap"), 50, 10, 0, 1, &mut ex, &mut w).unwrap();
        // 6 windows inside each chunk, none across the restart.
        assert_eq!(w.labels.len(), 12);
        assert!(w.starts.iter().all(|s| *s < 1000 - 50 + 1 || *s >= 1000) && w.starts.iter().all(|s| s % 10 == 0));
    }
}
