//! Trial files -> one session (`daemon import-csv`): every file of a directory whose name
//! matches a [`TrialPattern`] is read as CSV ([`CsvSource`]: delimiter, header, columns, scale,
//! decimation) or raw binary ([`crate::binary`]: type, byte order, channels, layout), labelled
//! with the class its name gives, and written through [`SessionWriter`] as one trial (a `trial`
//! event with repetition, subject and file, then the samples; a one-frame sequence gap between
//! trials). The units are stated ([`InputUnits`](crate::units::InputUnits) in
//! [`WriteOptions::input_units`]), and a file of whole numbers in units that do not take them
//! (mV, V: counts under the wrong name) is refused naming the file.
//!
//! Trials are written in the order a protocol records them: by subject, then repetition, then
//! class. Files in the directory that do not have the pattern's shape are listed in
//! [`Imported::ignored`]; a file that has the shape but a field that does not parse, a class
//! outside the class count, two files for the same (subject, class, repetition), or a trial
//! whose channel count differs from the first one's is refused naming the file (and the field,
//! line or column). The session is written to `OUT.part` and renamed into place at the end, so a
//! refused import leaves no session behind.

use std::path::{Path, PathBuf};

use crate::binary::{read_trial, BinaryOptions};
use crate::csv::{CsvError, CsvOptions, CsvSource, FieldError, TrialPattern};
use crate::session_write::{SessionWriter, WriteError, WriteOptions, Written};
use crate::stream::{Label, Source};

/// How each trial file is read.
#[derive(Debug, Clone, PartialEq)]
pub enum TrialFormat {
    /// CSV text (its rate is the file's, before decimation).
    Csv(CsvOptions),
    /// Raw binary samples.
    Binary(BinaryOptions),
}

/// How to import.
#[derive(Debug, Clone)]
pub struct ImportOptions {
    /// How each file is read; its scale to mV must be `write.input_units`'.
    pub format: TrialFormat,
    /// File names -> class, repetition, subject.
    pub pattern: TrialPattern,
    /// Classes a label may name (`{class}` must be below it).
    pub classes: usize,
    /// Only this subject's trials (needs `{subject}` in the pattern).
    pub subject: Option<u32>,
    /// Session options (class names, metadata, chunking).
    pub write: WriteOptions,
}

/// One imported trial.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImportedTrial {
    /// The file.
    pub file: PathBuf,
    /// Its class.
    pub class: u8,
    /// Its repetition.
    pub rep: u32,
    /// Its subject, if the pattern has one.
    pub subject: Option<u32>,
    /// Frames written (after decimation).
    pub frames: usize,
}

/// What an import did.
#[derive(Debug, Clone, PartialEq)]
pub struct Imported {
    /// Trials, in the order written.
    pub trials: Vec<ImportedTrial>,
    /// File names in the directory without the pattern's shape (not read).
    pub ignored: Vec<String>,
    /// Totals.
    pub written: Written,
    /// Channels per frame.
    pub channels: usize,
    /// The session's rate (the files' rate / decimation).
    pub sample_rate_hz: f64,
}

/// An import that was refused; each names the file (or directory) and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    /// A file that cannot be read as CSV (names the file, line and column).
    #[error(transparent)]
    Csv(#[from] CsvError),
    /// A file name with the pattern's shape but a field that does not parse.
    #[error("{file}: {error} (pattern {pattern:?})")]
    Field {
        /// The file.
        file: String,
        /// The field and its value.
        error: FieldError,
        /// The pattern.
        pattern: String,
    },
    /// Something else about one file.
    #[error("{file}: {reason}")]
    File {
        /// The file.
        file: String,
        /// What.
        reason: String,
    },
    /// Nothing to import.
    #[error("{dir}: no file matches the pattern {pattern:?} ({looked} files looked at{example})")]
    NoTrials {
        /// The directory.
        dir: String,
        /// The pattern.
        pattern: String,
        /// Files in the directory.
        looked: usize,
        /// ", e.g. NAME" when there were files.
        example: String,
    },
    /// A refusal that names its file itself.
    #[error("{0}")]
    Message(String),
    /// Writing the session.
    #[error("{out}: {error}")]
    Write {
        /// The session file.
        out: String,
        /// What failed.
        error: WriteError,
    },
}

/// Imports the trials of `dir` into the session `out` (see the module docs).
pub fn import_csv(dir: impl AsRef<Path>, out: impl AsRef<Path>, opts: &ImportOptions) -> Result<Imported, ImportError> {
    let (dir, out) = (dir.as_ref(), out.as_ref());
    let dir_name = dir.display().to_string();
    let entries = std::fs::read_dir(dir).map_err(|e| ImportError::File { file: dir_name.clone(), reason: e.to_string() })?;
    let mut names: Vec<(String, PathBuf)> = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| ImportError::File { file: dir_name.clone(), reason: e.to_string() })?;
        if entry.file_type().is_ok_and(|t| t.is_dir()) {
            continue;
        }
        names.push((entry.file_name().to_string_lossy().to_string(), entry.path()));
    }
    names.sort();
    let pattern = opts.pattern.as_str().to_string();
    if opts.subject.is_some() && !pattern.contains("{subject}") {
        return Err(ImportError::File { file: pattern, reason: "a subject filter needs {subject} in the pattern".into() });
    }
    let mut trials: Vec<ImportedTrial> = Vec::new();
    let mut ignored = Vec::new();
    for (name, path) in &names {
        let file = path.display().to_string();
        let t = match opts.pattern.fields(name) {
            Ok(Some(t)) => t,
            Ok(None) => {
                ignored.push(name.clone());
                continue;
            }
            Err(error) => return Err(ImportError::Field { file, error, pattern }),
        };
        if usize::from(t.class) >= opts.classes {
            return Err(ImportError::File { file, reason: format!("field {{class}}: class {} is out of range: there are {} classes (0..={})", t.class, opts.classes, opts.classes.saturating_sub(1)) });
        }
        if opts.subject.is_some_and(|s| t.subject != Some(s)) {
            continue;
        }
        if let Some(other) = trials.iter().find(|o| (o.subject, o.class, o.rep) == (t.subject, t.class, t.rep)) {
            return Err(ImportError::File { file, reason: format!("the same class {} and repetition {} as {}", t.class, t.rep, other.file.display()) });
        }
        trials.push(ImportedTrial { file: path.clone(), class: t.class, rep: t.rep, subject: t.subject, frames: 0 });
    }
    if trials.is_empty() {
        let example = names.first().map_or(String::new(), |(n, _)| format!(", e.g. {n:?}"));
        return Err(ImportError::NoTrials { dir: dir_name, pattern, looked: names.len(), example });
    }
    trials.sort_by_key(|t| (t.subject, t.rep, t.class));
    let part = PathBuf::from(format!("{}.part", out.display()));
    let result = write_trials(&part, out, &mut trials, opts);
    match result {
        Ok((written, channels, sample_rate_hz)) => {
            std::fs::rename(&part, out).map_err(|e| ImportError::File { file: out.display().to_string(), reason: e.to_string() })?;
            Ok(Imported { trials, ignored, written, channels, sample_rate_hz })
        }
        Err(e) => {
            let _ = std::fs::remove_file(&part);
            Err(e)
        }
    }
}

/// Writes to `part`; errors name `out`, the session asked for.
fn write_trials(part: &Path, out: &Path, trials: &mut [ImportedTrial], opts: &ImportOptions) -> Result<(Written, usize, f64), ImportError> {
    let werr = |error| ImportError::Write { out: out.display().to_string(), error };
    let mut writer: Option<SessionWriter> = None;
    let mut first = String::new();
    let mut labels: Vec<Label> = Vec::new();
    let units = opts.write.input_units;
    let scale = match &opts.format {
        TrialFormat::Csv(c) => c.scale_to_mv,
        TrialFormat::Binary(b) => b.scale_to_mv,
    };
    if scale != units.scale_to_mv() {
        return Err(ImportError::File { file: out.display().to_string(), reason: format!("the files' scale to mV ({scale}) is not that of their units, {units} ({})", units.scale_to_mv()) });
    }
    for t in trials.iter_mut() {
        let file = t.file.display().to_string();
        let (info, whole, frames) = match &opts.format {
            TrialFormat::Csv(c) => {
                let src = CsvSource::open(&t.file, c, Some(t.class))?;
                let (info, whole) = (src.info().clone(), src.all_whole_numbers());
                (info, whole, src.into_samples())
            }
            TrialFormat::Binary(b) => {
                let trial = read_trial(&t.file, b).map_err(ImportError::Message)?;
                (trial.info, b.dtype.is_integer(), trial.data)
            }
        };
        if whole && !units.takes_integers() {
            return Err(ImportError::File { file, reason: units.integer_refusal("the file") });
        }
        if writer.is_none() {
            writer = Some(SessionWriter::create(part, &info, &opts.write).map_err(werr)?);
            first = file.clone();
        }
        let Some(w) = writer.as_mut() else { continue };
        if info.channels != w.info().channels {
            return Err(ImportError::File { file, reason: format!("{} channels, the first trial ({first}) has {}", info.channels, w.info().channels) });
        }
        let at = frames.len() / info.channels;
        labels.clear();
        labels.resize(at, Some(t.class));
        let detail = match t.subject {
            Some(s) => format!("subject {s}, class {}, {}", t.class, file),
            None => format!("class {}, {}", t.class, file),
        };
        w.trial(Some(t.rep), &detail).map_err(werr)?;
        w.append(&frames[..at * info.channels], &labels[..at]).map_err(|e| match e {
            WriteError::Argument { .. } => ImportError::File { file: file.clone(), reason: e.to_string() },
            e => werr(e),
        })?;
        t.frames = at;
    }
    let w = writer.ok_or_else(|| ImportError::File { file: part.display().to_string(), reason: "no trials".into() })?;
    let (channels, rate) = (w.info().channels, w.info().sample_rate_hz);
    Ok((w.finish().map_err(werr)?, channels, rate))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mcap_io::{read_session, SessionMessage};

    fn dir(name: &str, files: &[(&str, String)]) -> PathBuf {
        let d = std::env::temp_dir().join(format!("emg-io-import-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        for (n, text) in files {
            std::fs::write(d.join(n), text).unwrap();
        }
        d
    }

    fn trial(rows: usize, channels: usize, v: f32) -> String {
        (0..rows).map(|r| (0..channels).map(|c| format!("{}", v + (r * channels + c) as f32 * 0.001)).collect::<Vec<_>>().join(",") + "\n").collect()
    }

    fn opts(pattern: &str) -> ImportOptions {
        ImportOptions {
            format: TrialFormat::Csv(CsvOptions { sample_rate_hz: 200.0, ..CsvOptions::default() }),
            pattern: TrialPattern::new(pattern, &[]).unwrap(),
            classes: 15,
            subject: None,
            write: WriteOptions::default(),
        }
    }

    #[test]
    fn trials_become_one_labelled_session_in_protocol_order() {
        let d =
            dir("ok", &[("S1_G2_R1.csv", trial(30, 3, 0.1)), ("S1_G0_R1.csv", trial(25, 3, 0.2)), ("S1_G0_R2.csv", trial(10, 3, 0.3)), ("S2_G0_R1.csv", trial(5, 3, 0.4)), ("notes.txt", "x".into())]);
        let out = d.join("s.mcap");
        let mut o = opts("S{subject}_G{class}_R{rep}.csv");
        o.subject = Some(1);
        let r = import_csv(&d, &out, &o).unwrap();
        let order: Vec<(u8, u32)> = r.trials.iter().map(|t| (t.class, t.rep)).collect();
        assert_eq!(order, [(0, 1), (2, 1), (0, 2)], "by repetition, then class; subject 2 left out");
        assert_eq!(r.ignored, ["notes.txt"]);
        assert_eq!((r.channels, r.sample_rate_hz, r.written.frames), (3, 200.0, 65));
        assert!(!PathBuf::from(format!("{}.part", out.display())).exists());
        let s = read_session(&out).unwrap();
        let raw: Vec<_> = s.raw().collect();
        assert_eq!(raw[0].labels[0], 0);
        assert_eq!(raw[0].data[..3], [0.2, 0.201, 0.202]);
        // The second trial starts after a one-frame gap, labelled with its class.
        let second = raw.iter().find(|m| m.seq == 26).unwrap();
        assert!(second.labels.iter().all(|l| *l == 2));
        let trials: Vec<String> = s.messages.iter().filter_map(|(_, m)| if let SessionMessage::Event(e) = m { (e.kind == "trial").then(|| e.detail.clone()) } else { None }).collect();
        assert_eq!(trials.len(), 3);
        assert!(trials[1].starts_with("rep 1, subject 1, class 2, ") && trials[1].ends_with("S1_G2_R1.csv"), "{trials:?}");
    }

    #[test]
    fn bad_trials_are_refused_naming_the_file_and_leave_no_session() {
        let run = |name: &str, files: &[(&str, String)], o: &ImportOptions| {
            let d = dir(name, files);
            let out = d.join("s.mcap");
            let e = import_csv(&d, &out, o).unwrap_err().to_string();
            assert!(!out.exists() && !d.join("s.mcap.part").exists(), "{e}");
            e
        };
        let o = opts("S{subject}_G{class}_R{rep}.csv");
        let e = run("field", &[("S1_G1_R1.csv", trial(5, 2, 0.1)), ("S1_Gx_R2.csv", trial(5, 2, 0.1))], &o);
        assert!(e.ends_with("S1_Gx_R2.csv: field {class}: \"x\" is not a number (pattern \"S{subject}_G{class}_R{rep}.csv\")"), "{e}");
        let e = run("range", &[("S1_G15_R1.csv", trial(5, 2, 0.1))], &o);
        assert!(e.contains("S1_G15_R1.csv: field {class}: class 15 is out of range: there are 15 classes"), "{e}");
        let e = run("nan", &[("S1_G1_R1.csv", trial(5, 2, 0.1)), ("S1_G1_R2.csv", "0.1,0.2\n0.3,nan\n".into())], &o);
        assert!(e.contains("S1_G1_R2.csv:2: column 2: \"nan\" is not a finite number"), "{e}");
        let e = run("width", &[("S1_G1_R1.csv", trial(5, 2, 0.1)), ("S1_G2_R1.csv", trial(5, 3, 0.1))], &o);
        assert!(e.contains("S1_G2_R1.csv: 3 channels, the first trial (") && e.ends_with("S1_G1_R1.csv) has 2"), "{e}");
        let e = run("ragged", &[("S1_G1_R1.csv", "1,2\n3\n".into())], &o);
        assert!(e.ends_with("S1_G1_R1.csv:2: 1 columns, expected 2"), "{e}");
        let e = run("none", &[("a.csv", trial(5, 2, 0.1))], &o);
        assert!(e.contains("no file matches the pattern") && e.contains("1 files looked at, e.g. \"a.csv\""), "{e}");
        let e = run("dup", &[("S1_G1_R01.csv", trial(5, 2, 0.1)), ("S1_G1_R1.csv", trial(5, 2, 0.1))], &o);
        assert!(e.contains("S1_G1_R1.csv: the same class 1 and repetition 1 as "), "{e}");
        let e = run("empty", &[("S1_G1_R1.csv", String::new())], &o);
        assert!(e.ends_with("S1_G1_R1.csv: no data rows"), "{e}");
        let fast = ImportOptions { format: TrialFormat::Csv(CsvOptions { sample_rate_hz: 1e9, ..CsvOptions::default() }), ..o.clone() };
        let e = run("rate", &[("S1_G1_R1.csv", trial(5, 2, 0.1))], &fast);
        assert!(e.ends_with("s.mcap: sample_rate_hz: must be a positive number of samples per second up to 1e6, found 1000000000"), "{e}");
    }

    #[test]
    fn numbered_binary_trials_import_by_rule_and_whole_numbers_need_counts() {
        use crate::binary::{Dtype, Layout};
        use crate::index_rule::IndexRule;
        use crate::units::InputUnits;
        let d = dir("bin", &[]);
        for i in 0..28i16 {
            let samples: Vec<u8> = (0..10 * 2).flat_map(|k| (i * 100 + k).to_le_bytes()).collect();
            std::fs::write(d.join(format!("classe_{i}.dat")), samples).unwrap();
        }
        let pattern = TrialPattern::with_rules("classe_{index}.dat", &[], Some(IndexRule::parse("index % 7").unwrap()), Some(IndexRule::parse("index / 7").unwrap())).unwrap();
        let units = InputUnits::parse("counts", Some(0.01)).unwrap();
        let bin = crate::binary::BinaryOptions { dtype: Dtype::I16, big_endian: false, channels: 2, layout: Layout::Frames, sample_rate_hz: 200.0, decimate: 1, scale_to_mv: units.scale_to_mv() };
        let names: Vec<String> = (0..7).map(|c| format!("g{c}")).collect();
        let o =
            ImportOptions { format: TrialFormat::Binary(bin.clone()), pattern, classes: 7, subject: None, write: WriteOptions { class_names: names, input_units: units, ..WriteOptions::default() } };
        let out = d.join("s.mcap");
        let r = import_csv(&d, &out, &o).unwrap();
        assert_eq!(r.trials.len(), 28);
        let t13 = r.trials.iter().find(|t| t.file.ends_with("classe_13.dat")).unwrap();
        assert_eq!((t13.class, t13.rep, t13.frames), (6, 1, 10), "13 % 7 = 6, 13 / 7 = 1");
        let s = read_session(&out).unwrap();
        let meta = &s.metadata["session"];
        assert_eq!((meta["input_units"].as_str(), meta["scale_to_mv"].as_str(), meta["units"].as_str()), ("counts", "0.01", "mV"));
        let first = s.raw().next().unwrap();
        assert_eq!(first.data[..3], [0.0, 0.01, 0.02], "counts x 0.01 mV");
        // The same files said to be mV: whole numbers in mV are counts under the wrong name.
        let mv = ImportOptions {
            format: TrialFormat::Binary(crate::binary::BinaryOptions { scale_to_mv: 1.0, ..bin }),
            write: WriteOptions { input_units: InputUnits::Millivolts, ..o.write.clone() },
            ..o.clone()
        };
        let _ = std::fs::remove_file(&out);
        let e = import_csv(&d, &out, &mv).unwrap_err().to_string();
        assert!(e.contains("classe_0.dat: the file: every sample is a whole number") && e.contains("the units are mV"), "{e}");
        assert!(!out.exists());
        // CSV of whole numbers in mV likewise; with a fraction, taken.
        let c = dir("whole", &[("S1_G1_R1.csv", "1,2\n3,4\n".into()), ("S1_G2_R1.csv", "1.5,2\n3,4\n".into())]);
        let e = import_csv(&c, c.join("s.mcap"), &opts("S{subject}_G{class}_R{rep}.csv")).unwrap_err().to_string();
        assert!(e.contains("S1_G1_R1.csv: the file: every sample is a whole number"), "{e}");
        // A scale that is not the units' is refused before anything is read.
        let wrong = ImportOptions { write: WriteOptions { input_units: InputUnits::Volts, ..o.write.clone() }, ..o };
        assert!(import_csv(&d, &out, &wrong).unwrap_err().to_string().contains("is not that of their units, V (1000)"));
    }
}
