//! `daemon compare SESSION MODEL...`: model files of either family scored on one labelled
//! session, side by side: window accuracy, the voter's n each needs (`daemon calibrate`'s
//! recommendation) and the voted accuracy and switching delay at that n, and the cost of a
//! window on this CPU. The table a person chooses their model from.

use std::path::{Path, PathBuf};

use crate::calibrate::calibrate;
use crate::config::Config;
use crate::decide::Classifier;
use crate::model::AnyModel;

/// One model's row.
#[derive(Debug, Clone)]
pub struct Row {
    /// The model file.
    pub model: PathBuf,
    /// Its family and engine.
    pub engine: String,
    /// Labelled windows whose class was the truth, of all labelled windows.
    pub window_accuracy: f64,
    /// The recommended odd n.
    pub n: usize,
    /// Whether n meets the paper's criterion (constant on every hold).
    pub stable: bool,
    /// Voted accuracy at n.
    pub voted_accuracy: f64,
    /// Mean switching delay at n, ms.
    pub delay_ms: f64,
    /// Median time of a window on this CPU, microseconds.
    pub window_us: f64,
    /// Labelled windows scored.
    pub windows: usize,
}

/// Scores every model on `session` (the configuration's hop, safety and voter bounds).
pub fn compare(cfg: &Config, session: &Path, models: &[PathBuf], max_n: usize) -> anyhow::Result<Vec<Row>> {
    let mut rows = Vec::new();
    for m in models {
        let mut c = cfg.clone();
        c.model.path = m.clone();
        let r = calibrate(&c, session, max_n).map_err(|e| e.context(format!("scoring {}", m.display())))?;
        let at = r.calibration.sizes.iter().find(|s| s.n == r.recommended);
        let model = AnyModel::load(m)?;
        let mut clf = Classifier::new(&c, &model)?;
        let t = clf.timing(51).median;
        rows.push(Row {
            model: m.clone(),
            engine: match clf.engine() {
                e if e.starts_with(model.family().name()) => e,
                e => format!("{}: {e}", model.family().name()),
            },
            window_accuracy: r.window_correct as f64 / r.windows.max(1) as f64,
            n: r.recommended,
            stable: r.stable,
            voted_accuracy: at.map_or(f64::NAN, |s| 1.0 - s.window_error_rate),
            delay_ms: at.map_or(f64::NAN, |s| s.mean_delay_ms),
            window_us: t.as_secs_f64() * 1e6,
            windows: r.windows,
        });
    }
    Ok(rows)
}

/// The rows as `daemon compare` prints them.
pub fn table(session: &Path, rows: &[Row]) -> String {
    let mut s = format!("{}: {} labelled windows\n", session.display(), rows.first().map_or(0, |r| r.windows));
    s.push_str("window %   n   voted %   delay ms   per window   model (engine)\n");
    for r in rows {
        s.push_str(&format!(
            "{:>8.1}   {:>2}{} {:>7.1}   {:>8.0}   {:>7.0} us   {} ({})\n",
            100.0 * r.window_accuracy,
            r.n,
            if r.stable { " " } else { "*" },
            100.0 * r.voted_accuracy,
            r.delay_ms,
            r.window_us,
            r.model.display(),
            r.engine
        ));
    }
    if rows.iter().any(|r| !r.stable) {
        s.push_str("* no n up to --max-n keeps every hold constant: the n of the lowest voted error rate\n");
    }
    s
}
