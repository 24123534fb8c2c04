//! CSV recordings: one file per trial, one column per channel, and a file-name pattern that
//! carries the gesture and the repetition.
//!
//! Examples: the LibEMG Myo layout `R_{rep}_C_{class}_EMG.csv` at 200 Hz, or a 4 kHz
//! 8-channel recording such as Khushaba & Kodagoda's finger data read with `decimate: 2` to get
//! the paper's 2 kHz.

use std::path::{Path, PathBuf};

use crate::index_rule::IndexRule;

use crate::stream::{Chunk, Label, Source, StreamInfo};

/// How to read the files.
#[derive(Debug, Clone, PartialEq)]
pub struct CsvOptions {
    /// Field separator.
    pub delimiter: u8,
    /// Whether the first line is a header (skipped, but its column count is checked).
    pub header: bool,
    /// Sample rate of the file, Hz.
    pub sample_rate_hz: f64,
    /// Keep one row in `decimate` ("by jumping"); the stream's rate is divided accordingly.
    pub decimate: usize,
    /// Columns to read, in order (`None`: all).
    pub columns: Option<Vec<usize>>,
    /// Multiply every value by this (e.g. 1000 for files in volts, to get mV).
    pub scale_to_mv: f64,
}

impl Default for CsvOptions {
    fn default() -> Self {
        CsvOptions { delimiter: b',', header: false, sample_rate_hz: 2000.0, decimate: 1, columns: None, scale_to_mv: 1.0 }
    }
}

/// A CSV file that cannot be read. Names the file, and the line and column where relevant.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CsvError {
    /// Unreadable file.
    #[error("{file}: {reason}")]
    Io {
        /// Path.
        file: String,
        /// OS error text.
        reason: String,
    },
    /// A field that is not a finite number.
    #[error("{file}:{line}: column {column}: {value:?} is not a finite number (in mV after the scale, within single precision: |x| < 3.4e38)")]
    Number {
        /// Path.
        file: String,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// The text found.
        value: String,
    },
    /// A row with a different number of columns.
    #[error("{file}:{line}: {found} columns, expected {expected}")]
    Columns {
        /// Path.
        file: String,
        /// 1-based line.
        line: usize,
        /// Columns found.
        found: usize,
        /// Columns expected.
        expected: usize,
    },
    /// No data rows.
    #[error("{file}: no data rows")]
    Empty {
        /// Path.
        file: String,
    },
    /// Bad options.
    #[error("CSV options: {0}")]
    Options(String),
    /// A file name that does not match the pattern.
    #[error("{file}: name does not match pattern {pattern:?}")]
    Pattern {
        /// Path.
        file: String,
        /// The pattern.
        pattern: String,
    },
}

/// A whole trial held in memory, served as a [`Source`].
#[derive(Debug, Clone)]
pub struct CsvSource {
    info: StreamInfo,
    data: Vec<f32>,
    label: Label,
    pos: usize,
    whole: bool,
}

/// The text of a CSV file, if it and the samples parsed from it fit `limits`: an f32 (four
/// bytes) comes from as little as two characters (`0,`), so the text may take a third. Read
/// through a bound, so that `/dev/zero` or a FIFO is refused rather than read until the
/// allocation aborts.
fn read_text(path: &Path, limits: &crate::mcap_io::ReadLimits) -> Result<String, String> {
    use std::io::Read;
    let most = limits.max_bytes / 3;
    let f = std::fs::File::open(path).map_err(|e| e.to_string())?;
    let mut bytes = Vec::new();
    f.take(most.saturating_add(1)).read_to_end(&mut bytes).map_err(|e| e.to_string())?;
    if bytes.len() as u64 > most {
        let mb = crate::memory::mb;
        return Err(format!("more than {}: with the samples parsed from it, more than the {} a read may take ({}); not read", mb(most), mb(limits.max_bytes), limits.basis));
    }
    String::from_utf8(bytes).map_err(|e| format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()))
}

impl CsvSource {
    /// Reads and checks the whole file. `label` is the gesture every frame carries (from the file
    /// name, see [`TrialPattern`]), or `None`.
    pub fn open(path: impl AsRef<Path>, opts: &CsvOptions, label: Label) -> Result<Self, CsvError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let text = read_text(path, &crate::mcap_io::ReadLimits::from_available_memory()).map_err(|reason| CsvError::Io { file: file.clone(), reason })?;
        Self::parse(&text, &file, opts, label)
    }

    /// Parses CSV text; `file` names it in errors.
    pub fn parse(text: &str, file: &str, opts: &CsvOptions, label: Label) -> Result<Self, CsvError> {
        if opts.decimate == 0 {
            return Err(CsvError::Options("decimate must be >= 1, found 0".into()));
        }
        if !(opts.sample_rate_hz.is_finite() && opts.sample_rate_hz > 0.0) {
            return Err(CsvError::Options(format!("sample rate must be positive, found {}", opts.sample_rate_hz)));
        }
        if !(opts.scale_to_mv.is_finite() && opts.scale_to_mv != 0.0) {
            return Err(CsvError::Options(format!("scale must be a non-zero number, found {}", opts.scale_to_mv)));
        }
        if opts.columns.as_ref().is_some_and(Vec::is_empty) {
            return Err(CsvError::Options("columns: an empty list selects no channel".into()));
        }
        let delim = opts.delimiter as char;
        let mut width: Option<usize> = None;
        let mut data = Vec::new();
        let mut kept_rows = 0usize;
        let mut row_index = 0usize;
        let mut whole = true;
        for (i, line) in text.lines().enumerate() {
            let lineno = i + 1;
            let line = line.trim_end_matches('\r');
            if line.trim().is_empty() {
                continue;
            }
            let fields: Vec<&str> = line.split(delim).collect();
            match width {
                None => width = Some(fields.len()),
                Some(w) if w != fields.len() => return Err(CsvError::Columns { file: file.into(), line: lineno, found: fields.len(), expected: w }),
                _ => {}
            }
            if opts.header && i == 0 {
                continue;
            }
            let keep = row_index.is_multiple_of(opts.decimate);
            row_index += 1;
            let cols: Vec<usize> = match &opts.columns {
                Some(c) => c.clone(),
                None => (0..fields.len()).collect(),
            };
            for &c in &cols {
                let Some(f) = fields.get(c) else {
                    return Err(CsvError::Columns { file: file.into(), line: lineno, found: fields.len(), expected: c + 1 });
                };
                // Finite in millivolts as the session stores them (f32), not only as written.
                let v: f64 = f.trim().parse().ok().filter(|v: &f64| (v * opts.scale_to_mv).abs() <= f64::from(f32::MAX)).ok_or_else(|| CsvError::Number {
                    file: file.into(),
                    line: lineno,
                    column: c + 1,
                    value: f.trim().to_string(),
                })?;
                if keep {
                    whole &= v.fract() == 0.0;
                    data.push((v * opts.scale_to_mv) as f32);
                }
            }
            if keep {
                kept_rows += 1;
            }
        }
        if kept_rows == 0 {
            return Err(CsvError::Empty { file: file.into() });
        }
        let channels = data.len() / kept_rows;
        Ok(CsvSource { info: StreamInfo { channels, sample_rate_hz: opts.sample_rate_hz / opts.decimate as f64, units: "mV".into() }, data, label, pos: 0, whole })
    }

    /// The whole trial's samples (channels-last, mV), for a reader that takes it at once.
    pub fn into_samples(self) -> Vec<f32> {
        self.data
    }

    /// Whether every sample read was a whole number as written (as ADC counts are).
    pub fn all_whole_numbers(&self) -> bool {
        self.whole
    }

    /// Frames in the file (after decimation).
    pub fn frames(&self) -> usize {
        self.data.len() / self.info.channels
    }
}

impl Source for CsvSource {
    type Error = std::convert::Infallible;

    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn read(&mut self, frames: &mut [f32], labels: &mut [Label]) -> Result<Option<Chunk>, Self::Error> {
        let c = self.info.channels;
        let total = self.frames();
        let n = (frames.len() / c).min(labels.len()).min(total - self.pos);
        if n == 0 {
            return Ok(None);
        }
        frames[..n * c].copy_from_slice(&self.data[self.pos * c..(self.pos + n) * c]);
        labels[..n].iter_mut().for_each(|l| *l = self.label);
        let first_seq = self.pos as u64;
        self.pos += n;
        Ok(Some(Chunk { frames: n, first_seq, timestamp_ns: (first_seq as f64 * self.info.frame_period_ns()).round() as u64 }))
    }
}

/// A file-name pattern with placeholders: `{class}` (a class number), `{gesture}` (a name from a
/// list, resolved to its index), `{rep}` (a repetition number), `{subject}` (a subject number)
/// and `{*}` (any text, ignored), e.g. `R_{rep}_C_{class}_EMG.csv` or
/// `S{subject}_G{class}_R{rep}.csv`. A placeholder's value runs up to the next literal character
/// of the pattern (or the end of the name), so two placeholders need a literal between them.
///
/// A dataset that numbers its trials instead (`classe_13.dat`, gesture 13 % 7) uses `{index}`
/// with rules that compute the class and, optionally, the repetition from it
/// ([`TrialPattern::with_rules`]).
#[derive(Debug, Clone, PartialEq)]
pub struct TrialPattern {
    pattern: String,
    names: Vec<String>,
    /// `{gesture}` texts of the files -> class, where they are not the class names themselves.
    aliases: Vec<(String, u8)>,
    class_rule: Option<IndexRule>,
    rep_rule: Option<IndexRule>,
}

/// A trial file found by [`TrialPattern::discover`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Trial {
    /// Path.
    pub path: PathBuf,
    /// Gesture class.
    pub class: u8,
    /// Repetition.
    pub rep: u32,
}

/// What a trial's file name says ([`TrialPattern::fields`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrialName {
    /// Gesture class (`{class}`, or `{gesture}` resolved through the names).
    pub class: u8,
    /// Repetition (`{rep}`; 0 when the pattern has none).
    pub rep: u32,
    /// Subject (`{subject}`; `None` when the pattern has none).
    pub subject: Option<u32>,
}

/// A file name with the pattern's shape whose placeholder value does not parse.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldError {
    /// The placeholder, e.g. `class`.
    pub field: String,
    /// The text found in its place.
    pub value: String,
    /// What is wrong with it.
    pub reason: String,
}

impl std::fmt::Display for FieldError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "field {{{}}}: {:?} {}", self.field, self.value, self.reason)
    }
}

const PLACEHOLDERS: [&str; 6] = ["class", "gesture", "index", "rep", "subject", "*"];

impl TrialPattern {
    /// A pattern; `gesture_names` resolves `{gesture}` to a class index. Refused: no `{class}` or
    /// `{gesture}`, an unknown or unclosed placeholder, two placeholders with no literal between
    /// them (their values could not be told apart), a placeholder used twice.
    pub fn new(pattern: &str, gesture_names: &[&str]) -> Result<Self, CsvError> {
        Self::with_rules(pattern, gesture_names, None, None)
    }

    /// A pattern whose `{index}` gives the class through `class_rule` (instead of `{class}` or
    /// `{gesture}`) and, optionally, the repetition through `rep_rule` (instead of `{rep}`).
    pub fn with_rules(pattern: &str, gesture_names: &[&str], class_rule: Option<IndexRule>, rep_rule: Option<IndexRule>) -> Result<Self, CsvError> {
        let bad = |why: String| Err(CsvError::Options(format!("pattern {pattern:?}: {why}")));
        let has = |p: &str| pattern.contains(p);
        let classes = [has("{class}"), has("{gesture}"), class_rule.is_some()].iter().filter(|b| **b).count();
        if classes == 0 {
            return Err(CsvError::Options(format!("pattern {pattern:?} needs a {{class}} or {{gesture}} placeholder, or {{index}} with a class rule (e.g. index % 7)")));
        }
        if classes > 1 {
            return bad("the class comes from one of {class}, {gesture} or a rule on {index}, not two".into());
        }
        if (class_rule.is_some() || rep_rule.is_some()) != has("{index}") {
            return bad(if has("{index}") { "{index} needs a rule that gives the class (e.g. index % 7)".into() } else { "a rule on {index} needs {index} in the pattern".into() });
        }
        if rep_rule.is_some() && has("{rep}") {
            return bad("the repetition comes from {rep} or a rule on {index}, not both".into());
        }
        let mut rest = pattern;
        let mut seen: Vec<&str> = Vec::new();
        let mut after_placeholder = false;
        while let Some(open) = rest.find('{') {
            let Some(close) = rest[open..].find('}') else { return bad("a '{' without its '}'".into()) };
            if after_placeholder && open == 0 {
                return bad("two placeholders need a literal character between them".into());
            }
            let key = &rest[open + 1..open + close];
            if !PLACEHOLDERS.contains(&key) {
                return bad(format!("unknown placeholder {{{key}}} (known: {{class}}, {{gesture}}, {{index}}, {{rep}}, {{subject}}, {{*}})"));
            }
            if key != "*" && seen.contains(&key) {
                return bad(format!("{{{key}}} appears twice"));
            }
            seen.push(key);
            rest = &rest[open + close + 1..];
            after_placeholder = true;
        }
        if rest.contains('}') {
            return bad("a '}' without its '{'".into());
        }
        Ok(TrialPattern { pattern: pattern.to_string(), names: gesture_names.iter().map(|s| s.to_string()).collect(), aliases: Vec::new(), class_rule, rep_rule })
    }

    /// Resolves `{gesture}` texts through `map` (text -> class name, e.g. `fist` -> `Hand
    /// close`) before the class names themselves; a class name not among the gesture names is
    /// refused naming it.
    pub fn with_class_map(mut self, map: &[(String, String)]) -> Result<Self, CsvError> {
        for (text, name) in map {
            let i = self.names.iter().position(|n| n == name).ok_or_else(|| CsvError::Options(format!("class map: {text:?} -> {name:?}, which is not one of the gesture names {:?}", self.names)))?;
            if self.aliases.iter().any(|(t, _)| t == text) {
                return Err(CsvError::Options(format!("class map: {text:?} is mapped twice")));
            }
            self.aliases.push((text.clone(), u8::try_from(i).map_err(|_| CsvError::Options("class map: a class index above 255".into()))?));
        }
        Ok(self)
    }

    /// The pattern text.
    pub fn as_str(&self) -> &str {
        &self.pattern
    }

    /// The placeholder values of a file name, by the pattern's literal characters alone (`None`
    /// if the name does not have the pattern's shape).
    fn split<'n>(&self, name: &'n str) -> Option<Vec<(&str, &'n str)>> {
        let mut rest = name;
        let mut pat = self.pattern.as_str();
        let mut values = Vec::new();
        while !pat.is_empty() {
            if let Some(p) = pat.strip_prefix('{') {
                let end = p.find('}')?;
                let key = &p[..end];
                pat = &p[end + 1..];
                // The placeholder runs up to the next literal character of the pattern.
                let len = match pat.chars().next() {
                    Some(ch) => rest.find(ch)?,
                    None => rest.len(),
                };
                values.push((key, &rest[..len]));
                rest = &rest[len..];
            } else {
                let ch = pat.chars().next()?;
                rest = rest.strip_prefix(ch)?;
                pat = &pat[ch.len_utf8()..];
            }
        }
        rest.is_empty().then_some(values)
    }

    /// What a file name says: `Ok(None)` if it does not have the pattern's shape (another
    /// file), an error naming the placeholder if it has the shape but a value does not parse
    /// (`S1_Gx_R2.csv` for `S{subject}_G{class}_R{rep}.csv`).
    pub fn fields(&self, name: &str) -> Result<Option<TrialName>, FieldError> {
        let Some(values) = self.split(name) else { return Ok(None) };
        let mut t = TrialName { class: 0, rep: 0, subject: None };
        for (key, value) in values {
            let err = |reason: String| FieldError { field: key.to_string(), value: value.to_string(), reason };
            let number = |max: u64| -> Result<u64, FieldError> {
                if value.is_empty() || !value.bytes().all(|b| b.is_ascii_digit()) {
                    return Err(err("is not a number".into()));
                }
                value.parse::<u64>().ok().filter(|v| *v <= max).ok_or_else(|| err(format!("is out of range (at most {max})")))
            };
            match key {
                "class" => t.class = number(u64::from(u8::MAX))? as u8,
                "rep" => t.rep = number(u64::from(u32::MAX))? as u32,
                "subject" => t.subject = Some(number(u64::from(u32::MAX))? as u32),
                "index" => {
                    let i = number(u64::MAX)?;
                    let rule = |r: &IndexRule, max: u64, what: &str| -> Result<u64, FieldError> {
                        let v = r.apply(i).map_err(&err)?;
                        if v > max {
                            return Err(err(format!("gives {what} {v} by {}, above {max}", r.as_str())));
                        }
                        Ok(v)
                    };
                    if let Some(r) = &self.class_rule {
                        t.class = rule(r, u64::from(u8::MAX), "class")? as u8;
                    }
                    if let Some(r) = &self.rep_rule {
                        t.rep = rule(r, u64::from(u32::MAX), "repetition")? as u32;
                    }
                }
                "gesture" => {
                    t.class = match self.aliases.iter().find(|(a, _)| a == value) {
                        Some((_, c)) => *c,
                        None => {
                            let i = self
                                .names
                                .iter()
                                .position(|n| n == value)
                                .ok_or_else(|| err(format!("is not one of the gesture names {:?}{}", self.names, if self.aliases.is_empty() { "" } else { " nor in the class map" })))?;
                            u8::try_from(i).map_err(|_| err("has an index above 255".into()))?
                        }
                    };
                }
                _ => {} // {*}
            }
        }
        Ok(Some(t))
    }

    /// (class, rep) of a file name, if it matches and its values parse.
    pub fn parse(&self, name: &str) -> Option<(u8, u32)> {
        self.fields(name).ok().flatten().map(|t| (t.class, t.rep))
    }

    /// Matching files in `dir`, sorted by (class, rep).
    pub fn discover(&self, dir: impl AsRef<Path>) -> Result<Vec<Trial>, CsvError> {
        let dir = dir.as_ref();
        let entries = std::fs::read_dir(dir).map_err(|e| CsvError::Io { file: dir.display().to_string(), reason: e.to_string() })?;
        let mut out = Vec::new();
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().to_string();
            if let Some((class, rep)) = self.parse(&name) {
                out.push(Trial { path: entry.path(), class, rep });
            }
        }
        out.sort_by_key(|t| (t.class, t.rep));
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str, opts: &CsvOptions) -> String {
        CsvSource::parse(text, "trial.csv", opts, None).unwrap_err().to_string()
    }

    #[test]
    fn a_file_too_large_for_its_samples_to_fit_is_refused_before_parsing() {
        let p = std::env::temp_dir().join(format!("emg-io-csv-limit-{}.csv", std::process::id()));
        std::fs::write(&p, "0.1,0.2\n0.3,0.4\n").unwrap();
        let limits = |max_bytes| crate::mcap_io::ReadLimits { max_bytes, basis: "the test's bound".into() };
        assert_eq!(read_text(&p, &limits(48)).unwrap(), "0.1,0.2\n0.3,0.4\n");
        let e = read_text(&p, &limits(47)).unwrap_err();
        assert_eq!(e, "more than 0.0 MB: with the samples parsed from it, more than the 0.0 MB a read may take (the test's bound); not read");
        if Path::new("/dev/zero").exists() {
            assert!(read_text(Path::new("/dev/zero"), &limits(3 << 20)).unwrap_err().starts_with("more than 1.0 MB"));
        }
        std::fs::remove_file(&p).unwrap();
    }

    #[test]
    fn errors_name_file_line_and_column() {
        let o = CsvOptions::default();
        assert!(err("1,2,3\n4,x,6\n", &o).starts_with("trial.csv:2: column 2: \"x\" is not a finite number"));
        assert_eq!(err("1,2,3\n4,5\n", &o), "trial.csv:2: 2 columns, expected 3");
        assert!(err("1,2,3\n4,nan,6\n", &o).starts_with("trial.csv:2: column 2: \"nan\" is not a finite number"));
        // Finite as written but not as the f32 mV a session holds: named at its line, not later.
        assert!(err("1,2,3\n4,5,1e39\n", &o).starts_with("trial.csv:2: column 3: \"1e39\" is not a finite number (in mV after the scale"));
        assert_eq!(err("", &o), "trial.csv: no data rows");
        assert_eq!(err("a;b\n", &CsvOptions { header: true, delimiter: b';', ..o.clone() }), "trial.csv: no data rows");
        assert!(err("1\n", &CsvOptions { decimate: 0, ..o }).contains("decimate"));
    }

    #[test]
    fn header_delimiter_decimation_and_columns() {
        let text = "t;a;b\n0;1;10\n1;2;20\n2;3;30\n3;4;40\n";
        let opts = CsvOptions { delimiter: b';', header: true, sample_rate_hz: 4000.0, decimate: 2, columns: Some(vec![1, 2]), scale_to_mv: 1.0 };
        let mut s = CsvSource::parse(text, "f.csv", &opts, Some(3)).unwrap();
        assert_eq!(s.info().sample_rate_hz, 2000.0);
        assert_eq!(s.info().channels, 2);
        let (mut buf, mut labels) = ([0.0f32; 8], [None; 4]);
        let c = s.read(&mut buf, &mut labels).unwrap().unwrap();
        assert_eq!(c.frames, 2);
        assert_eq!(&buf[..4], &[1.0, 10.0, 3.0, 30.0]);
        assert_eq!(&labels[..2], &[Some(3), Some(3)]);
        assert!(s.read(&mut buf, &mut labels).unwrap().is_none());
    }

    #[test]
    fn patterns() {
        let p = TrialPattern::new("R_{rep}_C_{class}_EMG.csv", &[]).unwrap();
        assert_eq!(p.parse("R_2_C_11_EMG.csv"), Some((11, 2)));
        assert_eq!(p.parse("R_2_C_11_EMG.txt"), None);
        assert_eq!(p.parse("R_x_C_1_EMG.csv"), None);
        let p = TrialPattern::new("{gesture}-{rep}.csv", &["Thumb", "Index"]).unwrap();
        assert_eq!(p.parse("Index-3.csv"), Some((1, 3)));
        assert_eq!(p.parse("Ring-3.csv"), None);
        assert!(TrialPattern::new("trial_{rep}.csv", &[]).is_err());
    }

    #[test]
    fn subject_wildcard_and_field_errors() {
        let p = TrialPattern::new("S{subject}_G{class}_R{rep}{*}.csv", &[]).unwrap_err();
        assert!(p.to_string().contains("literal character between"), "{p}");
        let p = TrialPattern::new("S{subject}_G{class}_R{rep}_{*}.csv", &[]).unwrap();
        assert_eq!(p.fields("S3_G11_R2_take1.csv").unwrap(), Some(TrialName { class: 11, rep: 2, subject: Some(3) }));
        assert_eq!(p.fields("notes.txt").unwrap(), None, "another file");
        let e = p.fields("S3_Gx_R2_a.csv").unwrap_err();
        assert_eq!(e.to_string(), "field {class}: \"x\" is not a number");
        let e = p.fields("S3_G300_R2_a.csv").unwrap_err();
        assert_eq!(e.to_string(), "field {class}: \"300\" is out of range (at most 255)");
        assert_eq!(p.parse("S3_Gx_R2_a.csv"), None);
        for bad in ["G{class}_{take}.csv", "G{class}_{rep.csv", "G{class}_{rep}_{rep}.csv", "{class}{gesture}"] {
            assert!(TrialPattern::new(bad, &["a"]).is_err(), "{bad}");
        }
        let p = TrialPattern::new("{gesture}_{rep}.csv", &["Thumb", "Index"]).unwrap();
        assert!(p.fields("Ring_1.csv").unwrap_err().to_string().starts_with("field {gesture}: \"Ring\" is not one of"));
    }

    #[test]
    fn a_class_map_resolves_file_texts_to_class_names() {
        let p = TrialPattern::new("{gesture}_{rep}.csv", &["Rest", "Hand close", "Hand open"]).unwrap();
        let p = p.with_class_map(&[("fist".into(), "Hand close".into()), ("spread".into(), "Hand open".into())]).unwrap();
        assert_eq!(p.parse("fist_2.csv"), Some((1, 2)));
        assert_eq!(p.parse("Rest_1.csv"), Some((0, 1)), "a class name is taken as itself");
        assert!(p.fields("wave_1.csv").unwrap_err().to_string().contains("nor in the class map"));
        let base = TrialPattern::new("{gesture}_{rep}.csv", &["Rest"]).unwrap();
        assert!(base.clone().with_class_map(&[("fist".into(), "Fist".into())]).unwrap_err().to_string().contains("\"fist\" -> \"Fist\", which is not one of the gesture names"));
        assert!(base.with_class_map(&[("a".into(), "Rest".into()), ("a".into(), "Rest".into())]).unwrap_err().to_string().contains("mapped twice"));
    }
}
