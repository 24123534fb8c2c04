//! `daemon import-csv DIR --pattern P --out SESSION.mcap --rate HZ`: a directory of CSV trials
//! (one file per trial, one column per channel, class and repetition in the file name) -> one
//! session in the daemon's layout ([`emg_io::csv_import`]), which `daemon calibrate`,
//! `daemon replay`, `source.kind = "file"` and training read.
//!
//! ```text
//! daemon import-csv data/ --pattern "S{subject}_G{class}_R{rep}.csv" --rate 2000 --out s.mcap
//! daemon import-csv myo/ --pattern "R_{rep}_C_{class}_EMG.csv" --rate 200 --out myo.mcap
//! daemon import-csv khushaba/ --pattern "{gesture}-{rep}.csv" --gestures "Thumb,Index,..." --rate 4000 --decimate 2 --out k.mcap
//! ```
//!
//! Placeholders: `{class}` (number), `{gesture}` (a name of `--gestures`), `{rep}`, `{subject}`
//! (numbers), `{*}` (ignored text). Errors name the file and the field, line or column.

use std::path::PathBuf;

use emg_io::csv::{CsvOptions, TrialPattern};
use emg_io::csv_import::{import_csv, ImportOptions};
use emg_io::session_write::WriteOptions;

/// `daemon import-csv`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct ImportArgs {
    /// The directory of trial files.
    pub dir: PathBuf,
    /// File-name pattern: {class} or {gesture}, and optionally {rep}, {subject}, {*}.
    #[arg(long)]
    pub pattern: String,
    /// The session to write.
    #[arg(long)]
    pub out: PathBuf,
    /// The files' sample rate, Hz (before --decimate).
    #[arg(long)]
    pub rate: f64,
    /// Field separator: one character, or `tab`.
    #[arg(long, default_value = ",")]
    pub delimiter: String,
    /// The first line of each file is a header.
    #[arg(long)]
    pub header: bool,
    /// Columns to read as channels, 0-based, comma-separated (default: all).
    #[arg(long, value_delimiter = ',')]
    pub columns: Option<Vec<usize>>,
    /// Multiply every value by this to get mV (1000 for files in volts).
    #[arg(long, default_value_t = 1.0)]
    pub scale: f64,
    /// Keep one row in N.
    #[arg(long, default_value_t = 1)]
    pub decimate: usize,
    /// Gesture names by class, comma-separated: resolves {gesture} and names the classes
    /// (default: the 15 gestures of the paper's Table VI).
    #[arg(long, value_delimiter = ',')]
    pub gestures: Option<Vec<String>>,
    /// Only this subject's trials (needs {subject} in the pattern).
    #[arg(long)]
    pub subject: Option<u32>,
}

impl ImportArgs {
    /// Imports; returns the summary to print.
    pub fn run(&self) -> anyhow::Result<String> {
        let delimiter = match self.delimiter.as_str() {
            "tab" | "\\t" => b'\t',
            d if d.len() == 1 && d.is_ascii() => d.as_bytes()[0],
            d => anyhow::bail!("--delimiter: one ASCII character or `tab`, found {d:?}"),
        };
        let names: Vec<String> = match &self.gestures {
            Some(g) => g.iter().map(|s| s.trim().to_string()).collect(),
            None => emg_cnn::ModelSpec::table1().class_names,
        };
        if names.is_empty() || names.len() > 256 || names.iter().any(String::is_empty) {
            anyhow::bail!("--gestures: 1 to 256 non-empty names, found {:?}", names);
        }
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        let pattern = TrialPattern::new(&self.pattern, &refs).map_err(|e| anyhow::anyhow!("--pattern: {e}"))?;
        let csv = CsvOptions { delimiter, header: self.header, sample_rate_hz: self.rate, decimate: self.decimate, columns: self.columns.clone(), scale_to_mv: self.scale };
        let write = WriteOptions {
            class_names: names.clone(),
            source: format!("daemon import-csv {} --pattern {:?}", self.dir.display(), self.pattern),
            metadata: [("import_pattern".to_string(), self.pattern.clone()), ("import_dir".to_string(), self.dir.display().to_string())].into(),
            ..WriteOptions::default()
        };
        let opts = ImportOptions { csv, pattern, classes: names.len(), subject: self.subject, write };
        let r = import_csv(&self.dir, &self.out, &opts)?;
        let mut classes: Vec<u8> = r.trials.iter().map(|t| t.class).collect();
        classes.sort_unstable();
        classes.dedup();
        let mut reps: Vec<u32> = r.trials.iter().map(|t| t.rep).collect();
        reps.sort_unstable();
        reps.dedup();
        let mut s = format!(
            "{}: {} trials ({} classes, {} repetitions), {} frames of {} channels at {} Hz ({:.1} s)\n",
            self.out.display(),
            r.trials.len(),
            classes.len(),
            reps.len(),
            r.written.frames,
            r.channels,
            r.sample_rate_hz,
            r.written.frames as f64 / r.sample_rate_hz
        );
        if !r.ignored.is_empty() {
            let shown: Vec<&str> = r.ignored.iter().take(5).map(String::as_str).collect();
            s.push_str(&format!("ignored {} file(s) that do not match the pattern: {}{}\n", r.ignored.len(), shown.join(", "), if r.ignored.len() > 5 { ", ..." } else { "" }));
        }
        Ok(s)
    }
}
