//! `daemon replay FILE.mcap`: a recorded session's raw EMG through the same classifier and
//! voter, as fast as possible, compared decision by decision with what was recorded.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use emg_io::mcap_io::{read_session, SessionMessage};

use crate::config::Config;
use crate::decide::{Classified, Classifier, Decision};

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
}

/// Replays `path` with `cfg` (the model and voter settings must be those of the recording).
pub fn replay(cfg: &Config, path: &Path) -> anyhow::Result<ReplayReport> {
    let session = read_session(path)?;
    let model = Arc::new(emg_cnn::Model::load(&cfg.model.path)?);
    let classes = model.num_classes();
    let mut clf = Classifier::new(cfg, Arc::clone(&model))?;
    let mut dec = Decision::new(cfg, classes)?;
    let recorded: BTreeMap<u64, (u32, Vec<f32>)> = session
        .messages
        .iter()
        .filter_map(|(_, m)| if let SessionMessage::Prediction(p) = m { Some((p.window_seq, (p.class, p.probabilities.clone()))) } else { None })
        .collect();
    // Votes are stamped with their window's stream time (window_seq x 0.5 ms).
    let votes: BTreeMap<u64, (u32, bool)> = session
        .messages
        .iter()
        .filter_map(|(_, m)| if let SessionMessage::Vote(v) = m { Some((v.timestamp_ns / 500_000, (v.class, v.majority))) } else { None })
        .collect();
    let (first, last) = (recorded.keys().next().copied(), recorded.keys().next_back().copied());
    // A recorder that joined a running daemon saw the voter with a FIFO already full: votes are
    // comparable once the replay's FIFO holds as many recorded windows (and again after a fault).
    let fifo = cfg.voter.fifo;
    let mut warm = 0usize;
    let mut rep = ReplayReport { predictions: 0, votes: 0, skipped_live: 0, first_mismatch: None, complete: session.recovery.complete };
    let c = clf.channels();
    'outer: for raw in session.raw() {
        for i in 0..raw.frames as usize {
            let Some(wseq) = clf.push(raw.seq + i as u64, &raw.data[i * c..(i + 1) * c])? else { continue };
            if first.is_none_or(|f| wseq < f) || last.is_some_and(|l| wseq > l) {
                continue; // before the recorder joined, or after it left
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
                continue;
            };
            match clf.classify() {
                Classified::Ok { class: got } => {
                    rep.predictions += 1;
                    let same = got as u32 == *class && clf.probabilities().iter().zip(probs).all(|(a, b)| a.to_bits() == b.to_bits());
                    if !same {
                        rep.first_mismatch = Some(format!(
                            "window ending at sample {wseq}: recorded class {class}, replay {got}; probabilities {:?} vs {:?}",
                            &probs[..probs.len().min(4)],
                            &clf.probabilities()[..4.min(classes)]
                        ));
                        break 'outer;
                    }
                    let (v, _) = dec.decide(clf.probabilities())?;
                    warm += 1;
                    if let (true, Some((vclass, vmaj))) = (warm >= fifo, votes.get(&wseq)) {
                        rep.votes += 1;
                        let maj = v.source == aggregator::VoteSource::Majority;
                        if *vclass != v.class as u32 || *vmaj != maj {
                            rep.first_mismatch = Some(format!("vote for the window ending at sample {wseq}: recorded class {vclass} (majority {vmaj}), replay {} (majority {maj})", v.class));
                            break 'outer;
                        }
                    }
                }
                Classified::Fault { kind, channel } => {
                    rep.first_mismatch = Some(format!("window ending at sample {wseq} was classified live but replays as a fault ({} on channel {channel})", kind.name()));
                    break 'outer;
                }
            }
        }
    }
    Ok(rep)
}
