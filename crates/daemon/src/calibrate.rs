//! `daemon calibrate SESSION --model M [--write-config cfg.toml]`: the FIFO size for a person,
//! from a labelled session (recorded, written by `emg_hand.write_session`, or imported from CSV).
//!
//! The session's raw EMG goes through the daemon's one classify step ([`Classifier::feed`], in
//! the live source's 20-frame chunks, then [`Classifier::classify`]), exactly as `daemon replay`
//! and the live inference stage run it; the classified windows (truth: the label of the
//! window's last frame) become the streams of [`aggregator::calibrate::calibrate_windows`], which
//! runs a fresh voter per odd n and reports, per n, the voted error rate, output changes inside
//! holds, holds never reached and the switching delay.
//!
//! A stream is a run of classified windows on contiguous samples: a sequence gap (as between
//! imported CSV trials) and a window that fails the signal checks (live, the fault empties the
//! voter's FIFO) each end one, and the voter starts empty on the next. A window without a label
//! (a prompted session's transition, rest without a class) stays in its stream: the voter sees
//! it as live, it is not scored, and the hold after it is a new segment whose switching delay
//! counts from its first labelled window.
//!
//! The recommendation is the paper's criterion, the minimum odd n whose output is constant on
//! every hold; when no n up to the bound is stable, the n with the lowest voted error rate
//! (which counts both the wrong blips a larger n removes and the windows it leaves wrong while
//! it switches; ties: fewer changes and unreached holds, then the smaller n), said as such.

use std::ops::ControlFlow;
use std::path::Path;

use aggregator::calibrate::{calibrate_windows, Calibration, Window};
use aggregator::FifoSize;
use emg_io::mcap_io::read_session;

use crate::config::{Config, Hop, MAX_FIFO};
use crate::decide::{feed_session, Classified, Classifier};
use crate::replay::{check_fits, refuse_damaged};

/// What `daemon calibrate` found.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationReport {
    /// The aggregator's per-n results.
    pub calibration: Calibration,
    /// The recommended odd n.
    pub recommended: usize,
    /// Whether `recommended` meets the paper's criterion (constant output on every hold).
    pub stable: bool,
    /// The hop the windows were taken at, ms.
    pub hop_ms: f64,
    /// Streams (runs of classified windows on contiguous samples).
    pub streams: usize,
    /// Windows classified and labelled (the ones calibrated on).
    pub windows: usize,
    /// Windows classified without a label (voted on, not scored).
    pub unlabelled: usize,
    /// Windows that failed a signal check (not classified).
    pub faults: usize,
    /// Labelled windows whose CNN class was the truth (before the voter).
    pub window_correct: usize,
}

/// Runs the configured model (`cfg.model`, `cfg.window.hop`, `cfg.safety`) over the session at
/// `path` and calibrates the FIFO for every odd n up to `max_n`. Refused naming the file: a
/// damaged session, one whose shape does not fit the model (channels and rate, both named), a
/// label outside the model's classes, a session without labelled windows.
pub fn calibrate(cfg: &Config, path: &Path, max_n: usize) -> anyhow::Result<CalibrationReport> {
    let max = FifoSize::new(max_n).map_err(|e| anyhow::anyhow!("--max-n: {e}"))?;
    if max_n > MAX_FIFO {
        anyhow::bail!("--max-n: must be at most {MAX_FIFO} (voter.fifo's limit), found {max_n}");
    }
    let session = read_session(path)?;
    refuse_damaged(&session, path, "calibrated")?;
    let file = path.display();
    let model = crate::model::AnyModel::load(&cfg.model.path)?;
    let classes = model.desc().class_names.len();
    let mut clf = Classifier::new(cfg, &model)?;
    let fs = clf.sample_rate_hz();
    check_fits(&session, path, &model.desc(), &cfg.model.path)?;
    if session.raw().next().is_none() {
        anyhow::bail!("{file}: no raw EMG (/emg/raw) to calibrate on");
    }
    // `"auto"`: the hop the session ran at live, so that the delays are those the voter will have.
    // With its changes of the automatic hop, at the samples the live run made them.
    let (hop, steps) = match cfg.window.hop {
        Hop::Samples(n) => (n, Vec::new()),
        Hop::Auto => (crate::replay::recorded_hop(&session).unwrap_or_else(|| Hop::base_samples(fs)), crate::replay::hop_steps(&session)),
    };
    clf.set_hop(hop);
    let hop_ms = hop as f64 * 1000.0 / fs;
    let mut streams: Vec<Vec<Window>> = Vec::new();
    let mut current: Vec<Window> = Vec::new();
    let end = |current: &mut Vec<Window>, streams: &mut Vec<Vec<Window>>| {
        if !current.is_empty() {
            streams.push(std::mem::take(current));
        }
    };
    let (mut unlabelled, mut faults, mut correct) = (0usize, 0usize, 0usize);
    // In the live source's chunks: the windows the live pipeline would classify.
    feed_session(&mut clf, &session, &steps, |clf, fed, raw, off| {
        if fed.discontinuity {
            end(&mut current, &mut streams);
        }
        let Some((wseq, i)) = fed.due else { return Ok(ControlFlow::Continue(())) };
        let label = raw.labels[off + i];
        match clf.classify() {
            Classified::Ok { class } => match usize::try_from(label) {
                Ok(truth) if truth < classes => {
                    correct += usize::from(class == truth);
                    current.push(Window { truth: Some(truth), predicted: class });
                }
                Ok(truth) => anyhow::bail!("{file}: the window ending at sample {wseq} is labelled class {truth}; the model {} has {classes} classes", cfg.model.path.display()),
                Err(_) => {
                    unlabelled += 1;
                    current.push(Window { truth: None, predicted: class });
                }
            },
            Classified::Fault { .. } => {
                faults += 1;
                end(&mut current, &mut streams);
            }
        }
        Ok(ControlFlow::Continue(()))
    })?;
    end(&mut current, &mut streams);
    let windows: usize = streams.iter().map(|s| s.iter().filter(|w| w.truth.is_some()).count()).sum();
    if windows == 0 {
        anyhow::bail!("{file}: no labelled window to calibrate on ({unlabelled} unlabelled, {faults} failed the signal checks): calibration needs the true gesture of each window");
    }
    let calibration = calibrate_windows(&streams, classes, max, hop_ms).map_err(|e| anyhow::anyhow!("{file}: {e}"))?;
    let (recommended, stable) = match calibration.minimum_stable {
        Some(n) => (n.get(), true),
        None => {
            // The voted error rate counts both what a larger n removes (wrong blips inside
            // holds) and what it costs (windows still wrong while the voter switches).
            let best = calibration
                .sizes
                .iter()
                .min_by(|a, b| {
                    a.window_error_rate
                        .total_cmp(&b.window_error_rate)
                        .then((a.changes_inside_segments + a.segments_never_reached).cmp(&(b.changes_inside_segments + b.segments_never_reached)))
                        .then(a.n.cmp(&b.n))
                })
                .map_or(1, |r| r.n);
            (best, false)
        }
    };
    Ok(CalibrationReport { streams: streams.len(), calibration, recommended, stable, hop_ms, windows, unlabelled, faults, window_correct: correct })
}

impl CalibrationReport {
    /// The per-n table and the recommendation, as `daemon calibrate` prints them.
    pub fn table(&self) -> String {
        let cal = &self.calibration;
        let mut s = format!(
            "{} labelled windows at a {:.0} ms hop in {} stream(s), {} holds; window accuracy before the voter {:.1} %{}{}\n\n",
            self.windows,
            self.hop_ms,
            self.streams,
            cal.segments,
            100.0 * self.window_correct as f64 / self.windows.max(1) as f64,
            if self.unlabelled > 0 { format!("; {} unlabelled windows voted on, not scored", self.unlabelled) } else { String::new() },
            if self.faults > 0 { format!("; {} windows failed the signal checks", self.faults) } else { String::new() },
        );
        s.push_str("    n   error %   changes in holds   holds never reached   switching delay mean / worst ms\n");
        for r in &cal.sizes {
            s.push_str(&format!(
                "{:>5}   {:>7.2}   {:>16}   {:>19}   {:>14.0} / {:<6.0}{}\n",
                r.n,
                100.0 * r.window_error_rate,
                r.changes_inside_segments,
                r.segments_never_reached,
                r.mean_delay_ms,
                r.worst_delay_ms,
                if r.is_stable() { "  stable" } else { "" }
            ));
        }
        let why = if self.stable {
            "the smallest n whose voted output is constant on every hold (the paper's criterion)".to_string()
        } else {
            let max = cal.sizes.last().map_or(1, |r| r.n);
            format!("no n up to {max} keeps every hold constant; the lowest voted error rate")
        };
        s.push_str(&format!("\nrecommended: voter.fifo = {} ({why})\n", self.recommended));
        s
    }
}

/// Sets `voter.fifo = n` in the TOML file at `path`, keeping everything else of it (comments,
/// order, other tables); a file that does not exist is created with just that. Refused, and the
/// file left as it was, when it does not parse as a daemon configuration (a TOML error, an
/// unknown field, a bad value: named with its line), or when `voter.fifo` is not an integer
/// field in a table.
pub fn write_fifo(path: &Path, n: usize) -> anyhow::Result<()> {
    let file = path.display().to_string();
    let text = match path.try_exists() {
        Ok(false) => String::new(),
        _ => aggregator::text_file::read_settings(path).map_err(|e| anyhow::anyhow!("{file}: {e}"))?,
    };
    Config::parse(&text, &file).map_err(|e| anyhow::anyhow!("not overwriting a configuration that does not parse: {e}"))?;
    let mut doc: toml_edit::DocumentMut = text.parse().map_err(|e| anyhow::anyhow!("{file}: {e}"))?;
    let voter = doc.entry("voter").or_insert_with(toml_edit::table);
    let Some(voter) = voter.as_table_like_mut() else { anyhow::bail!("{file}: `voter` is not a table, not overwriting it") };
    let value = i64::try_from(n).map_err(|_| anyhow::anyhow!("voter.fifo {n} does not fit"))?;
    match voter.get_mut("fifo") {
        Some(item) => {
            let Some(v) = item.as_value_mut() else { anyhow::bail!("{file}: `voter.fifo` is not a value, not overwriting it") };
            let decor = v.decor().clone();
            *v = toml_edit::Value::from(value);
            *v.decor_mut() = decor; // keep the comment after it
        }
        None => {
            voter.insert("fifo", toml_edit::value(value));
        }
    }
    let out = doc.to_string();
    // What is written must load, with the new size.
    let check = Config::parse(&out, &file).map_err(|e| anyhow::anyhow!("internal: the edited configuration does not parse ({e}); {file} left as it was"))?;
    if check.voter.fifo != n {
        anyhow::bail!("internal: the edited configuration has voter.fifo = {}, not {n}; {file} left as it was", check.voter.fifo);
    }
    let tmp = std::path::PathBuf::from(format!("{file}.tmp"));
    std::fs::write(&tmp, out).map_err(|e| anyhow::anyhow!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, path).map_err(|e| anyhow::anyhow!("{file}: {e}"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> std::path::PathBuf {
        std::env::temp_dir().join(format!("emg-daemon-calibrate-{}-{name}", std::process::id()))
    }

    #[test]
    fn write_fifo_keeps_the_rest_of_the_file() {
        let p = tmp("keep.toml");
        let before = "# my hand\n[window]\nhop = 200 # the paper's loop\n\n[voter]\nfifo = 5 # was\nreject_below = 0.5\n\n[hal]\nperiod_ms = 5.0\n";
        std::fs::write(&p, before).unwrap();
        write_fifo(&p, 9).unwrap();
        let after = std::fs::read_to_string(&p).unwrap();
        assert_eq!(after, before.replace("fifo = 5 # was", "fifo = 9 # was"));
        // No [voter] yet: added; no file: created.
        std::fs::write(&p, "[window]\nhop = 20\n").unwrap();
        write_fifo(&p, 3).unwrap();
        let cfg = Config::load(&p).unwrap();
        assert_eq!((cfg.window.hop, cfg.voter.fifo), (crate::hop::Hop::Samples(20), 3));
        let q = tmp("new.toml");
        let _ = std::fs::remove_file(&q);
        write_fifo(&q, 7).unwrap();
        assert_eq!(Config::load(&q).unwrap().voter.fifo, 7);
        // Dotted keys and inline tables are edited where they are.
        std::fs::write(&p, "voter.fifo = 5\n").unwrap();
        write_fifo(&p, 11).unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "voter.fifo = 11\n");
    }

    #[test]
    fn write_fifo_refuses_a_file_that_does_not_parse_and_leaves_it() {
        let p = tmp("bad.toml");
        for bad in ["[voter\nfifo = 5\n", "[voter]\nfifo = 4\n", "[window]\nlength = 3\n", "voter = 3\n"] {
            std::fs::write(&p, bad).unwrap();
            let e = write_fifo(&p, 7).unwrap_err().to_string();
            assert!(e.starts_with("not overwriting a configuration that does not parse: ") && e.contains(&p.display().to_string()), "{e}");
            assert_eq!(std::fs::read_to_string(&p).unwrap(), bad, "left as it was");
        }
    }
}
