//! `daemon import-csv DIR --pattern P --gestures NAMES --units U --rate HZ --out SESSION.mcap`:
//! a directory of trials (one file per trial: CSV, one column per channel, or raw binary
//! samples; class and repetition in the file name) -> one session in the daemon's layout
//! ([`emg_io::csv_import`]), which `daemon calibrate`, `daemon replay`, `daemon fit`,
//! `source.kind = "file"` and training read.
//!
//! ```text
//! daemon import-csv data/ --pattern "S{subject}_G{class}_R{rep}.csv" --gestures "Rest,Fist,..." --units mV --rate 2000 --out s.mcap
//! daemon import-csv myo/ --pattern "R_{rep}_C_{class}_EMG.csv" --gestures "Rest,..." --units counts --scale 0.01 --rate 200 --out myo.mcap
//! daemon import-csv khushaba/ --pattern "{gesture}-{rep}.csv" --gestures "Thumb,Index,..." --units V --rate 4000 --decimate 2 --out k.mcap
//! daemon import-csv armband/ --pattern "classe_{index}.dat" --class "index % 7" --rep "index / 7" --format binary --dtype int16 --channels 8 --gestures "..." --units counts --scale 0.01 --rate 200 --out a.mcap
//! ```
//!
//! Placeholders: `{class}` (number), `{gesture}` (a name of `--gestures`), `{index}` (a number
//! that `--class` and `--rep` compute from), `{rep}`, `{subject}` (numbers), `{*}` (ignored
//! text). The class names and the units are required: a session's names are what models and
//! look-up tables are checked against, and its samples must be mV. Errors name the file and the
//! field, line or column.

use std::path::PathBuf;

use emg_io::binary::{BinaryOptions, Dtype, Layout};
use emg_io::csv::{CsvOptions, TrialPattern};
use emg_io::csv_import::{import_csv, ImportOptions, TrialFormat};
use emg_io::index_rule::IndexRule;
use emg_io::session_write::WriteOptions;
use emg_io::units::InputUnits;

/// `daemon import-csv`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct ImportArgs {
    /// The directory of trial files.
    pub dir: PathBuf,
    /// File-name pattern: {class}, {gesture} or {index}, and optionally {rep}, {subject}, {*}.
    #[arg(long)]
    pub pattern: String,
    /// The session to write.
    #[arg(long)]
    pub out: PathBuf,
    /// The files' sample rate, Hz (before --decimate).
    #[arg(long)]
    pub rate: f64,
    /// The gesture names by class, comma-separated, in class order (required: they name the
    /// session's classes and resolve {gesture}).
    #[arg(long, value_delimiter = ',')]
    pub gestures: Option<Vec<String>>,
    /// The samples' units: mV, uV, V, or counts (with --scale).
    #[arg(long)]
    pub units: Option<String>,
    /// With --units counts: the size of one count in mV.
    #[arg(long)]
    pub scale: Option<f64>,
    /// A CSV file of `text,class name` lines: the {gesture} texts of the file names that are
    /// not the class names themselves (`fist,Hand close`).
    #[arg(long)]
    pub class_map: Option<PathBuf>,
    /// The class from {index}, e.g. "index % 7".
    #[arg(long = "class")]
    pub class_rule: Option<String>,
    /// The repetition from {index}, e.g. "index / 7".
    #[arg(long = "rep")]
    pub rep_rule: Option<String>,
    /// The files' format: csv or binary.
    #[arg(long, default_value = "csv")]
    pub format: String,
    /// CSV: field separator, one character or `tab`.
    #[arg(long, default_value = ",")]
    pub delimiter: String,
    /// CSV: the first line of each file is a header.
    #[arg(long)]
    pub header: bool,
    /// CSV: columns to read as channels, 0-based, comma-separated (default: all).
    #[arg(long, value_delimiter = ',')]
    pub columns: Option<Vec<usize>>,
    /// Binary: the sample type (int8, uint8, int16, uint16, int32, float32, float64).
    #[arg(long)]
    pub dtype: Option<String>,
    /// Binary: channels per frame.
    #[arg(long)]
    pub channels: Option<usize>,
    /// Binary: `frames` (interleaved, frame after frame) or `channels` (channel after channel).
    #[arg(long, default_value = "frames")]
    pub layout: String,
    /// Binary: the samples are big-endian.
    #[arg(long)]
    pub big_endian: bool,
    /// Keep one row in N.
    #[arg(long, default_value_t = 1)]
    pub decimate: usize,
    /// Only this subject's trials (needs {subject} in the pattern).
    #[arg(long)]
    pub subject: Option<u32>,
}

impl ImportArgs {
    /// Imports; returns the summary to print.
    pub fn run(&self) -> anyhow::Result<String> {
        let names: Vec<String> = match &self.gestures {
            Some(g) => g.iter().map(|s| s.trim().to_string()).collect(),
            None => {
                anyhow::bail!("--gestures: name the classes in class order (e.g. --gestures \"Rest,Fist,Open\"): models and look-up tables are checked against a session's names, so none is assumed")
            }
        };
        if names.is_empty() || names.len() > 256 || names.iter().any(String::is_empty) {
            anyhow::bail!("--gestures: 1 to 256 non-empty names, found {:?}", names);
        }
        if let Some(n) = names.iter().enumerate().find_map(|(i, n)| names[..i].contains(n).then_some(n)) {
            anyhow::bail!("--gestures: {n:?} is named twice");
        }
        let Some(units) = &self.units else { anyhow::bail!("--units: say what the samples are: mV, uV, V, or counts with --scale (the size of one count in mV); sessions hold mV") };
        let units = InputUnits::parse(units, self.scale).map_err(|e| anyhow::anyhow!("--units {units}: {e}"))?;
        let rule = |flag: &str, r: &Option<String>| r.as_deref().map(IndexRule::parse).transpose().map_err(|e| anyhow::anyhow!("{flag}: {e}"));
        let (class_rule, rep_rule) = (rule("--class", &self.class_rule)?, rule("--rep", &self.rep_rule)?);
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        let mut pattern = TrialPattern::with_rules(&self.pattern, &refs, class_rule, rep_rule).map_err(|e| anyhow::anyhow!("--pattern: {e}"))?;
        if let Some(p) = &self.class_map {
            if !self.pattern.contains("{gesture}") {
                anyhow::bail!("--class-map {}: maps {{gesture}} texts, and the pattern has no {{gesture}}", p.display());
            }
            let text = aggregator::text_file::read_settings(p).map_err(|e| anyhow::anyhow!("--class-map {}: {e}", p.display()))?;
            let mut map = Vec::new();
            for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#')) {
                let Some((t, n)) = line.split_once(',') else { anyhow::bail!("{}:{}: expected `text,class name`, found {line:?}", p.display(), i + 1) };
                map.push((t.trim().to_string(), n.trim().to_string()));
            }
            pattern = pattern.with_class_map(&map).map_err(|e| anyhow::anyhow!("--class-map {}: {e}", p.display()))?;
        }
        let scale_to_mv = units.scale_to_mv();
        let format = match self.format.as_str() {
            "csv" => {
                let delimiter = match self.delimiter.as_str() {
                    "tab" | "\\t" => b'\t',
                    d if d.len() == 1 && d.is_ascii() => d.as_bytes()[0],
                    d => anyhow::bail!("--delimiter: one ASCII character or `tab`, found {d:?}"),
                };
                if self.dtype.is_some() || self.channels.is_some() || self.big_endian {
                    anyhow::bail!("--dtype, --channels and --big-endian are for --format binary; a CSV file's columns are its channels (--columns picks them)");
                }
                TrialFormat::Csv(CsvOptions { delimiter, header: self.header, sample_rate_hz: self.rate, decimate: self.decimate, columns: self.columns.clone(), scale_to_mv })
            }
            "binary" => {
                let names = Dtype::ALL.map(Dtype::name).join(", ");
                let dtype = match self.dtype.as_deref() {
                    Some(d) => Dtype::parse(d).ok_or_else(|| anyhow::anyhow!("--dtype: {d:?} is not a sample type ({names})"))?,
                    None => anyhow::bail!("--dtype: a binary file does not say its sample type ({names})"),
                };
                let Some(channels) = self.channels else { anyhow::bail!("--channels: a binary file does not say how many channels a frame has") };
                let layout = match self.layout.as_str() {
                    "frames" => Layout::Frames,
                    "channels" => Layout::Channels,
                    l => anyhow::bail!("--layout: `frames` (interleaved) or `channels` (channel after channel), found {l:?}"),
                };
                if self.header || self.columns.is_some() {
                    anyhow::bail!("--header and --columns are for CSV files");
                }
                TrialFormat::Binary(BinaryOptions { dtype, big_endian: self.big_endian, channels, layout, sample_rate_hz: self.rate, decimate: self.decimate, scale_to_mv })
            }
            f => anyhow::bail!("--format: csv or binary, found {f:?}"),
        };
        let write = WriteOptions {
            class_names: names.clone(),
            source: format!("daemon import-csv {} --pattern {:?}", self.dir.display(), self.pattern),
            metadata: [("import_pattern".to_string(), self.pattern.clone()), ("import_dir".to_string(), self.dir.display().to_string())].into(),
            input_units: units,
            ..WriteOptions::default()
        };
        let opts = ImportOptions { format, pattern, classes: names.len(), subject: self.subject, write };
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
