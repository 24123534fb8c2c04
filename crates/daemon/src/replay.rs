//! `daemon replay FILE.mcap`: a recorded session's raw EMG through the same classifier and
//! voter, as fast as possible, compared decision by decision with what was recorded.

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::Path;

use emg_io::mcap_io::{read_session, Session, SessionMessage};

use crate::config::{Config, Hop};
use crate::decide::{feed_session, Classified, Classifier, Decision};
use crate::hop_adapt::HopStep;

/// The outcome of a replay.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayReport {
    /// Recorded predictions compared.
    pub predictions: usize,
    /// Recorded votes compared.
    pub votes: usize,
    /// Windows the live run skipped (not classified live, not compared).
    pub skipped_live: usize,
    /// The first difference, if any.
    pub first_mismatch: Option<String>,
    /// Whether the file was complete.
    pub complete: bool,
    /// The hop the windows were replayed at: the recording's, where its configuration says.
    pub hop: usize,
    /// Where the hop and the voter came from: the recording, or (for a recording that does not
    /// say) the configuration given to replay.
    pub settings_from_recording: bool,
    /// For a recording that does not say its configuration, replayed with `window.hop =
    /// "auto"`: whether the hop was taken from the recorded predictions ([`recorded_hop`]).
    pub hop_from_predictions: bool,
    /// Changes of the automatic hop the live run made (its `hop` events), made again here at
    /// the same samples.
    pub hop_changes: usize,
}

/// The configuration a recording ran under (its `session.config` metadata), with `cfg`'s model:
/// which windows were classified (`window`) and how they were voted on (`voter`) are the
/// recording's, so that a replay compares like with like. `None` where the recording does not
/// say or says something this version cannot read.
fn as_recorded(session: &Session, cfg: &Config) -> Option<Config> {
    let text = session.metadata.get("session")?.get("config")?;
    let recorded = Config::parse(text, "the recording's configuration").ok()?;
    let mut out = cfg.clone();
    out.window = recorded.window;
    out.voter = recorded.voter;
    Some(out)
}

/// The hop a recording ran at (from its start, or before its first `hop` event): its
/// configuration's, else the largest common divisor of its predictions' `window_seq + 1` (a
/// window ends on a multiple of the hop; a `daemon record` file holds no configuration).
/// `None` for a session with neither (one written for training).
pub fn recorded_hop(session: &Session) -> Option<usize> {
    let configured = session.metadata.get("session").and_then(|m| m.get("config")).and_then(|t| Config::parse(t, "the recording's configuration").ok());
    if let Some(Hop::Samples(n)) = configured.map(|c| c.window.hop) {
        return Some(n);
    }
    let gcd = |mut a: u64, mut b: u64| {
        while b != 0 {
            (a, b) = (b, a % b);
        }
        a
    };
    // The hop the run started with: before its first change of the automatic hop, if any (a
    // step that took effect before the recording's first window is the hop it started with).
    let first = session.messages.iter().filter_map(|(_, m)| if let SessionMessage::Prediction(p) = m { Some(p.window_seq) } else { None }).min();
    let until = hop_steps(session).iter().map(|s| s.from).find(|&f| first.is_some_and(|w| f > w)).unwrap_or(u64::MAX);
    let (mut g, mut n) = (0u64, 0usize);
    for (_, m) in &session.messages {
        if let SessionMessage::Prediction(p) = m {
            if p.window_seq >= until {
                continue;
            }
            g = gcd(g, p.window_seq.saturating_add(1));
            n += 1;
        }
    }
    (n >= 2 && (1..=Hop::MAX_SAMPLES as u64).contains(&g)).then_some(g as usize)
}

/// The changes of the automatic hop a live run made, in order: its `hop` events
/// ([`HopStep::EVENT`], [`HopStep::parse`]).
pub fn hop_steps(session: &Session) -> Vec<HopStep> {
    let mut steps: Vec<HopStep> =
        session.messages.iter().filter_map(|(_, m)| if let SessionMessage::Event(e) = m { (e.kind == HopStep::EVENT).then(|| HopStep::parse(&e.detail)).flatten() } else { None }).collect();
    steps.sort_by_key(|s| s.decided_at); // stable: two decided before one chunk keep their order
    steps
}

/// A damaged session (a chunk or section that failed its CRC, a record length that does not fit,
/// an invalid message) is refused naming the file and the damaged offsets: decisions made on
/// what survived would say nothing about the recording. `not` says what was not done
/// (`replayed`).
pub fn refuse_damaged(session: &Session, path: &Path, not: &str) -> anyhow::Result<()> {
    let file = path.display();
    let damaged = &session.recovery.damaged;
    if !damaged.is_empty() {
        const SHOWN: usize = 8;
        let offsets: Vec<String> = damaged.iter().take(SHOWN).map(|d| d.offset.to_string()).collect();
        let details: Vec<String> = damaged.iter().take(SHOWN).map(|d| d.to_string()).collect();
        let more = if damaged.len() > SHOWN { format!(" and {} more", damaged.len() - SHOWN) } else { String::new() };
        anyhow::bail!("{file}: damaged, not {not}: {} damaged part(s) skipped at offsets {}{more} ({}{more})", damaged.len(), offsets.join(", "), details.join("; "));
    }
    Ok(())
}

/// The session is the model's input ([`ModelDesc::check_session`](crate::model::ModelDesc::check_session):
/// channels, rate, units, class names, every raw chunk of one shape), and every raw chunk has as
/// many samples as its frames need.
pub fn check_fits(session: &Session, path: &Path, desc: &crate::model::ModelDesc, model_path: &Path) -> anyhow::Result<()> {
    let file = path.display();
    if session.raw().next().is_some() {
        let sd = emg_io::session_desc::SessionDesc::of(session).map_err(|e| anyhow::anyhow!("{file}: {e}"))?;
        desc.check_session(&sd, &file.to_string(), model_path)?;
    }
    // Every chunk has the first one's shape (SessionDesc), which is the model's.
    let c = desc.channels;
    for raw in session.raw() {
        if raw.data.len() as u64 != u64::from(raw.frames) * c as u64 {
            anyhow::bail!("{file}: raw chunk at sample {} has {} samples, {} frames x {c} channels need {}", raw.seq, raw.data.len(), raw.frames, u64::from(raw.frames) * c as u64);
        }
    }
    Ok(())
}

/// Records the first mismatch and ends the walk.
fn stop(rep: &mut ReplayReport, mismatch: String) -> ControlFlow<()> {
    rep.first_mismatch = Some(mismatch);
    ControlFlow::Break(())
}

/// Replays `path` with `cfg` (the model and voter settings must be those of the recording).
///
/// Refused with an error naming the file: a damaged file (a chunk or section that failed its
/// CRC, a record length that does not fit, an invalid message: see
/// [`emg_io::mcap_io::read_session`]), since decisions compared on what survived would say
/// nothing about the recording; and raw EMG whose shape does not fit the model (channels,
/// sample rate, or samples for the frames). A truncated file (a killed recorder) is replayed up
/// to its last complete chunk, with `complete` false.
pub fn replay(cfg: &Config, path: &Path) -> anyhow::Result<ReplayReport> {
    let session = read_session(path)?;
    refuse_damaged(&session, path, "replayed")?;
    let recorded_cfg = as_recorded(&session, cfg);
    let settings_from_recording = recorded_cfg.is_some();
    let mut cfg = recorded_cfg.unwrap_or_else(|| cfg.clone());
    // Only where the recording does not say: the predictions are scanned for their hop.
    let inferred = if settings_from_recording || cfg.window.hop != Hop::Auto { None } else { recorded_hop(&session) };
    let hop_from_predictions = inferred.is_some();
    if let Some(h) = inferred {
        cfg.window.hop = Hop::Samples(h);
    }
    let cfg = &cfg;
    let model = crate::model::AnyModel::load(&cfg.model.path)?;
    let desc = model.desc();
    let classes = desc.class_names.len();
    let mut clf = Classifier::new(cfg, &model)?;
    let mut dec = Decision::new(cfg, &desc.class_names)?;
    let fs = clf.sample_rate_hz();
    check_fits(&session, path, &desc, &cfg.model.path)?;
    let recorded: BTreeMap<u64, (u32, Vec<f32>)> =
        session.messages.iter().filter_map(|(_, m)| if let SessionMessage::Prediction(p) = m { Some((p.window_seq, (p.class, p.probabilities.clone()))) } else { None }).collect();
    // Votes are stamped with their window's stream time; the raw chunks give the time base.
    let frame_ns = 1e9 / fs;
    let votes: BTreeMap<u64, (u32, bool, bool)> = session
        .messages
        .iter()
        .filter_map(|(_, m)| if let SessionMessage::Vote(v) = m { Some(((v.timestamp_ns as f64 / frame_ns).round() as u64, (v.class, v.majority, v.uncertain))) } else { None })
        .collect();
    let (first, last) = (recorded.keys().next().copied(), recorded.keys().next_back().copied());
    // A recorder that joined a running daemon saw the voter with a FIFO already full: votes are
    // comparable once the replay's FIFO holds as many recorded windows (and again after a fault).
    let fifo = cfg.voter.fifo;
    let mut warm = 0usize;
    let mut rep = ReplayReport {
        predictions: 0,
        votes: 0,
        skipped_live: 0,
        first_mismatch: None,
        complete: session.recovery.complete,
        hop: cfg.window.hop.samples_at(fs),
        settings_from_recording,
        hop_from_predictions,
        hop_changes: 0,
    };
    // At the recording's hop, its changes too (a hop set for this replay is kept throughout).
    let steps = if settings_from_recording || hop_from_predictions { hop_steps(&session) } else { Vec::new() };
    rep.hop_changes = steps.len();
    // Through the same step as the live inference stage (gaps reset the window history, a
    // chunk's last due window supersedes its earlier ones).
    feed_session(&mut clf, &session, &steps, |clf, fed, _, _| {
        let Some((wseq, _)) = fed.due else { return Ok(ControlFlow::Continue(())) };
        if first.is_none_or(|f| wseq < f) || last.is_some_and(|l| wseq > l) {
            return Ok(ControlFlow::Continue(())); // before the recorder joined, or after it left
        }
        let Some((class, probs)) = recorded.get(&wseq) else {
            // Not classified live: a fault (which emptied the FIFO there too) or a skip.
            if clf.check_only().is_some() {
                dec.reset();
                warm = 0;
            } else {
                // Skipped live (inference fell behind): the live FIFO never saw it either. (A
                // recorder that lost a prediction message would make the votes differ here.)
                rep.skipped_live += 1;
            }
            return Ok(ControlFlow::Continue(()));
        };
        let mismatch = match clf.classify() {
            Classified::Ok { class: got } => {
                rep.predictions += 1;
                if probs.len() != classes {
                    return Ok(stop(&mut rep, format!("window ending at sample {wseq}: {} recorded probabilities, the model has {classes} classes", probs.len())));
                }
                let same = got as u32 == *class && clf.probabilities().iter().zip(probs).all(|(a, b)| a.to_bits() == b.to_bits());
                if !same {
                    return Ok(stop(
                        &mut rep,
                        format!(
                            "window ending at sample {wseq}: recorded class {class}, replay {got}; probabilities {:?} vs {:?}",
                            &probs[..probs.len().min(4)],
                            &clf.probabilities()[..4.min(classes)]
                        ),
                    ));
                }
                let (v, _) = dec.decide(clf.probabilities())?;
                warm += 1;
                match (warm >= fifo, votes.get(&wseq)) {
                    (true, Some((vclass, vmaj, vunsure))) => {
                        rep.votes += 1;
                        let maj = v.source == aggregator::VoteSource::Majority;
                        (*vclass != v.class as u32 || *vmaj != maj || *vunsure != v.uncertain).then(|| {
                            format!(
                                "vote for the window ending at sample {wseq}: recorded class {vclass} (majority {vmaj}, uncertain {vunsure}), replay {} (majority {maj}, uncertain {})",
                                v.class, v.uncertain
                            )
                        })
                    }
                    _ => None,
                }
            }
            Classified::Fault { kind, channel } => Some(format!("window ending at sample {wseq} was classified live but replays as a fault ({} on channel {channel})", kind.name())),
        };
        Ok(match mismatch {
            Some(m) => stop(&mut rep, m),
            None => ControlFlow::Continue(()),
        })
    })?;
    Ok(rep)
}

#[cfg(test)]
mod tests {
    use super::*;
    use emg_io::mcap_io::{Compression, Recorder};
    use emg_io::{Chunk, StreamInfo};

    fn tmp(name: &str) -> std::path::PathBuf {
        std::env::temp_dir().join(format!("emg-daemon-replay-{}-{name}", std::process::id()))
    }

    /// A session of raw chunks, one `(channels, rate)` per chunk of 40 frames, one chunk per MCAP chunk.
    fn session(name: &str, shapes: &[(usize, f64)]) -> std::path::PathBuf {
        let p = tmp(name);
        let mut rec = Recorder::create(&p, Compression::Zstd).unwrap();
        for (i, &(channels, rate)) in shapes.iter().enumerate() {
            let info = StreamInfo { channels, sample_rate_hz: rate, units: "mV".into() };
            let chunk = Chunk { frames: 40, first_seq: 40 * i as u64, timestamp_ns: 20_000_000 * i as u64 };
            rec.raw(&info, &chunk, &vec![0.01; 40 * channels], &[None; 40]).unwrap();
            rec.flush().unwrap();
        }
        rec.finish().unwrap();
        p
    }

    #[test]
    fn a_recorder_file_s_hop_is_its_start_hop_and_its_changes_are_its_hop_events() {
        // A `daemon record` file (no configuration): 20 ms windows, then the automatic hop
        // shortened to 10 ms at sample 4000. Its start hop is 40, not the 20 of all windows.
        use emg_io::mcap_io::{EventMsg, PredictionMsg};
        let p = tmp("hops.mcap");
        let mut rec = Recorder::create(&p, Compression::Zstd).unwrap();
        let ends = (1..=100u64).map(|k| 40 * k - 1).chain((201..=300u64).map(|k| 20 * k - 1));
        for w in ends {
            rec.prediction(&PredictionMsg { timestamp_ns: w * 500_000, window_seq: w, class: 0, probabilities: vec![1.0] }).unwrap();
        }
        // A step that took effect before the first window (a recorder that joined after it) is
        // the hop the file starts with, not a change within it.
        let before = HopStep { from: 30, samples: 40, decided_at: 10 };
        rec.event(&EventMsg { timestamp_ns: 0, kind: HopStep::EVENT.into(), detail: before.detail(2000.0, "in force as this recorder joined"), label: None }).unwrap();
        let step = HopStep { from: 4000, samples: 20, decided_at: 3980 };
        rec.event(&EventMsg { timestamp_ns: 2_000_000_000, kind: HopStep::EVENT.into(), detail: step.detail(2000.0, "shortened"), label: None }).unwrap();
        rec.event(&EventMsg { timestamp_ns: 2_000_000_001, kind: "label".into(), detail: "hop 40 samples from sample 1 decided at sample 1 (not a hop event)".into(), label: Some(1) }).unwrap();
        rec.finish().unwrap();
        let session = read_session(&p).unwrap();
        assert_eq!(hop_steps(&session), vec![before, step]);
        assert_eq!(recorded_hop(&session), Some(40));
        let _ = std::fs::remove_file(&p);
    }

    fn refusal(p: &std::path::Path) -> String {
        let e = replay(&Config::default(), p).unwrap_err().to_string();
        assert!(e.starts_with(&p.display().to_string()), "{e}");
        e
    }

    #[test]
    fn sessions_that_do_not_fit_the_model_are_refused_naming_file_and_figures() {
        let e = refusal(&session("four.mcap", &[(4, 2000.0)]));
        assert!(e.contains("four.mcap has 4 channels") && e.contains("takes 8"), "{e}");
        let e = refusal(&session("rate.mcap", &[(8, 1000.0)]));
        assert!(e.contains("recorded at 1000 Hz") && e.contains("expects 2000 Hz"), "{e}");
        let e = refusal(&session("change.mcap", &[(8, 2000.0), (8, 2000.0), (3, 2000.0)]));
        assert!(e.contains("raw chunk at sample 80 has 3 channels"), "{e}");
    }

    #[test]
    fn a_damaged_file_is_refused_naming_the_damaged_chunk() {
        let p = session("damaged.mcap", &[(8, 2000.0); 4]);
        let mut b = std::fs::read(&p).unwrap();
        // The third chunk record's CRC field (header, schemas and channels come first).
        let mut at = 8;
        let mut chunks = Vec::new();
        while at + 9 <= b.len() && b[at] != 0x02 {
            if b[at] == 0x06 {
                chunks.push(at);
            }
            at += 9 + u64::from_le_bytes(b[at + 1..at + 9].try_into().unwrap()) as usize;
        }
        let target = chunks[2];
        b[target + 9 + 24] ^= 0x01;
        std::fs::write(&p, &b).unwrap();
        let e = refusal(&p);
        assert!(e.contains("damaged, not replayed") && e.contains(&format!("offsets {target}")), "{e}");
    }
}
