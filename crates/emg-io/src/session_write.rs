//! Sessions from any data: EMG that did not come through the daemon (a NumPy array, CSV trials
//! of another lab) written in the layout the daemon records, through the same
//! [`Recorder`](crate::mcap_io::Recorder), so that training, calibration, `daemon replay` and
//! the file source read one format.
//!
//! What a written session holds (see [`crate::mcap_io`] for the topics):
//! - `/emg/raw`: the samples in chunks of [`WriteOptions::chunk_frames`] frames (the daemon's 20
//!   by default), labels per frame (-1 for none), sequence numbers from 0 and timestamps
//!   `seq / rate`;
//! - `/events`: a `label` event wherever a chunk's first label differs from the previous chunk's
//!   (as the daemon records them), and a `trial` event at the start of each trial (`label` is
//!   its repetition, `detail` says `rep R` and, for CSV trials, `subject S` and the file);
//! - a `session` metadata record: `software_version`, `source` (what the data came from),
//!   `class_names` (JSON list) and whatever [`WriteOptions::metadata`] adds.
//!
//! Trials that were recorded apart ([`SessionWriter::trial`] after the first) are separated by a
//! one-frame sequence gap, so that no window spans two of them: the daemon's windower resets on
//! a gap, as it does on a live stream that lost samples.
//!
//! Everything is checked before it is written, and errors name the argument: the stream's shape
//! and rate, `data` length against frames x channels, every sample finite (the first that is
//! not named by frame and channel), `labels` length, and labels within the class names.

use std::collections::BTreeMap;
use std::path::Path;

use crate::mcap_io::{Compression, EventMsg, McapIoError, Recorder, MAX_RAW_CHANNELS};
use crate::session_desc::SESSION_UNITS;
use crate::stream::{Chunk, Label, StreamInfo};
use crate::units::InputUnits;

/// How to write a session.
#[derive(Debug, Clone, PartialEq)]
pub struct WriteOptions {
    /// Frames per `/emg/raw` message (the daemon's source stage sends 20).
    pub chunk_frames: usize,
    /// Chunk compression.
    pub compression: Compression,
    /// Gesture names by class, for label events and the metadata (empty: `class N`).
    pub class_names: Vec<String>,
    /// What the data came from (the `source` metadata entry).
    pub source: String,
    /// More `session` metadata entries.
    pub metadata: BTreeMap<String, String>,
    /// What the data were in before they became mV (the `input_units` and `scale_to_mv`
    /// metadata entries; samples given to the writer are mV).
    pub input_units: InputUnits,
}

impl Default for WriteOptions {
    fn default() -> Self {
        WriteOptions {
            chunk_frames: 20,
            compression: Compression::Zstd,
            class_names: Vec::new(),
            source: "emg_io::session_write".into(),
            metadata: BTreeMap::new(),
            input_units: InputUnits::Millivolts,
        }
    }
}

/// The largest `chunk_frames` (a raw message of 8 channels stays under a megabyte of JSON).
pub const MAX_CHUNK_FRAMES: usize = 10_000;

/// Data that cannot become a session, or a file that cannot be written. Each names the argument
/// (or the file).
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// A bad argument: `argument` is its name (`data`, `labels`, `sample_rate_hz`, ...).
    #[error("{argument}: {reason}")]
    Argument {
        /// The argument's name.
        argument: &'static str,
        /// What is wrong, with the value.
        reason: String,
    },
    /// Writing the file failed.
    #[error(transparent)]
    Mcap(#[from] McapIoError),
}

fn bad<T>(argument: &'static str, reason: String) -> Result<T, WriteError> {
    Err(WriteError::Argument { argument, reason })
}

/// What was written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Written {
    /// Frames written.
    pub frames: u64,
    /// Frames with a label.
    pub labelled: u64,
    /// Trials started.
    pub trials: u64,
    /// `/emg/raw` messages.
    pub chunks: u64,
}

/// Writes a session trial by trial (see the module docs). Dropping it without
/// [`SessionWriter::finish`] leaves a file without its summary, which the reader recovers as a
/// truncated recording.
#[derive(Debug)]
pub struct SessionWriter {
    rec: Recorder,
    info: StreamInfo,
    chunk_frames: usize,
    class_names: Vec<String>,
    next_seq: u64,
    last_label: Option<i16>,
    written: Written,
}

impl SessionWriter {
    /// Checks the stream and the options, creates `path` and writes the `session` metadata.
    pub fn create(path: impl AsRef<Path>, info: &StreamInfo, opts: &WriteOptions) -> Result<Self, WriteError> {
        if info.channels == 0 || info.channels > MAX_RAW_CHANNELS as usize {
            return bad("channels", format!("must be in 1..={MAX_RAW_CHANNELS}, found {}", info.channels));
        }
        if !(info.sample_rate_hz.is_finite() && info.sample_rate_hz > 0.0 && info.sample_rate_hz <= 1e6) {
            return bad("sample_rate_hz", format!("must be a positive number of samples per second up to 1e6, found {}", info.sample_rate_hz));
        }
        if opts.chunk_frames == 0 || opts.chunk_frames > MAX_CHUNK_FRAMES {
            return bad("chunk_frames", format!("must be in 1..={MAX_CHUNK_FRAMES}, found {}", opts.chunk_frames));
        }
        if opts.class_names.len() > 256 {
            return bad("class_names", format!("labels are 0..=255: at most 256 names, found {}", opts.class_names.len()));
        }
        let mut rec = Recorder::create(path, opts.compression)?;
        let mut meta = opts.metadata.clone();
        meta.insert("software_version".into(), format!("emg-io {} session_write", env!("CARGO_PKG_VERSION")));
        meta.insert("source".into(), opts.source.clone());
        meta.insert("sample_rate_hz".into(), info.sample_rate_hz.to_string());
        meta.insert("channels".into(), info.channels.to_string());
        meta.insert("units".into(), SESSION_UNITS.into());
        meta.insert("input_units".into(), opts.input_units.name().into());
        meta.insert("scale_to_mv".into(), opts.input_units.scale_to_mv().to_string());
        if !opts.class_names.is_empty() {
            meta.insert("class_names".into(), serde_json::to_string(&opts.class_names).unwrap_or_default());
        }
        rec.metadata("session", meta)?;
        let info = StreamInfo { units: SESSION_UNITS.into(), ..info.clone() };
        Ok(SessionWriter { rec, info, chunk_frames: opts.chunk_frames, class_names: opts.class_names.clone(), next_seq: 0, last_label: None, written: Written::default() })
    }

    /// The stream written.
    pub fn info(&self) -> &StreamInfo {
        &self.info
    }

    /// Starts a trial: a one-frame sequence gap after the previous trial (none before the
    /// first), and a `trial` event. `rep` is its repetition, `detail` more text for the event.
    pub fn trial(&mut self, rep: Option<u32>, detail: &str) -> Result<(), WriteError> {
        if self.written.frames > 0 {
            self.next_seq += 1;
            self.last_label = None; // the label event is repeated after the gap
        }
        let text = match (rep, detail.is_empty()) {
            (Some(r), true) => format!("rep {r}"),
            (Some(r), false) => format!("rep {r}, {detail}"),
            (None, _) => detail.to_string(),
        };
        let ts = self.timestamp(self.next_seq);
        self.rec.event(&EventMsg { timestamp_ns: ts, kind: "trial".into(), detail: text, label: rep.map(|r| i32::try_from(r).unwrap_or(i32::MAX)) })?;
        self.written.trials += 1;
        Ok(())
    }

    /// Writes an event (`kind`, `detail`, `label`) at the current position: the time of the
    /// next frame appended.
    pub fn event(&mut self, kind: &str, detail: &str, label: Option<i32>) -> Result<(), WriteError> {
        let ts = self.timestamp(self.next_seq);
        self.rec.event(&EventMsg { timestamp_ns: ts, kind: kind.into(), detail: detail.into(), label })?;
        Ok(())
    }

    fn timestamp(&self, seq: u64) -> u64 {
        (seq as f64 * self.info.frame_period_ns()).round() as u64
    }

    /// Appends frames (`data` channels-last, `labels` one per frame) to the current trial.
    /// Nothing is written unless every sample is finite and every label names a class.
    pub fn append(&mut self, data: &[f32], labels: &[Label]) -> Result<(), WriteError> {
        check_frames(self.info.channels, data, labels, self.class_names.len())?;
        let (c, frames) = (self.info.channels, labels.len());
        for (d, l) in data.chunks(self.chunk_frames * c).zip(labels.chunks(self.chunk_frames)) {
            let chunk = Chunk { frames: l.len(), first_seq: self.next_seq, timestamp_ns: self.timestamp(self.next_seq) };
            self.rec.raw(&self.info, &chunk, d, l)?;
            let first = l[0].map_or(-1, i16::from);
            if self.last_label != Some(first) {
                self.last_label = Some(first);
                let detail = match l[0] {
                    Some(k) => self.class_names.get(usize::from(k)).cloned().unwrap_or_else(|| format!("class {k}")),
                    None => "-".into(),
                };
                self.rec.event(&EventMsg { timestamp_ns: chunk.timestamp_ns, kind: "label".into(), detail, label: Some(i32::from(first)) })?;
            }
            self.next_seq += l.len() as u64;
            self.written.chunks += 1;
        }
        self.written.frames += frames as u64;
        self.written.labelled += labels.iter().filter(|l| l.is_some()).count() as u64;
        Ok(())
    }

    /// Writes the summary and closes the file.
    pub fn finish(self) -> Result<Written, WriteError> {
        let w = self.written;
        self.rec.finish()?;
        Ok(w)
    }
}

/// Whole frames, one label per frame, finite samples, labels within `classes` (0: unchecked).
fn check_frames(c: usize, data: &[f32], labels: &[Label], classes: usize) -> Result<(), WriteError> {
    if !data.len().is_multiple_of(c) {
        return bad("data", format!("{} samples are not whole frames of {c} channels", data.len()));
    }
    let frames = data.len() / c;
    if labels.len() != frames {
        return bad("labels", format!("{} labels for {frames} frames: one label per frame", labels.len()));
    }
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return bad("data", format!("frame {}, channel {}: {} is not a finite number (samples are mV)", i / c, i % c, data[i]));
    }
    if classes > 0 {
        if let Some((i, l)) = labels.iter().enumerate().find_map(|(i, l)| l.filter(|l| usize::from(*l) >= classes).map(|l| (i, l))) {
            return bad("labels", format!("frame {i}: class {l} is out of range: there are {classes} class names"));
        }
    }
    Ok(())
}

/// Writes a recording: `data` channels-last (`info.channels` per frame), one label per frame;
/// `reps` (one per frame, `None` for frames outside a repetition) adds a `trial` event wherever
/// the repetition changes (its `label` the new repetition, none for frames outside one), and
/// where one repetition follows another with no frame between them (trials laid end to end) a
/// one-frame sequence gap, as [`SessionWriter::trial`] leaves, so no window spans the two.
/// Checked whole before the file is created.
pub fn write_session(path: impl AsRef<Path>, info: &StreamInfo, data: &[f32], labels: &[Label], reps: Option<&[Option<u32>]>, opts: &WriteOptions) -> Result<Written, WriteError> {
    if let Some(r) = reps {
        if r.len() != labels.len() {
            return bad("reps", format!("{} repetitions for {} labels: one per frame", r.len(), labels.len()));
        }
    }
    if labels.is_empty() {
        return bad("data", "no frames".into());
    }
    // Everything is checked before the file exists: a refused call leaves no file behind.
    if info.channels == 0 {
        return bad("channels", format!("must be in 1..={MAX_RAW_CHANNELS}, found 0"));
    }
    check_frames(info.channels, data, labels, opts.class_names.len())?;
    let c = info.channels;
    let mut w = SessionWriter::create(path, info, opts)?;
    let mut start = 0;
    let n = labels.len();
    while start < n {
        // Runs of constant repetition; a trial event where a new repetition begins.
        let rep = reps.and_then(|r| r[start]);
        let end = match reps {
            Some(r) => start + r[start..].iter().position(|x| *x != r[start]).unwrap_or(n - start),
            None => n,
        };
        // A repetition that follows another directly (trials laid end to end) starts after a
        // one-frame gap, as every writer leaves between trials, so no window spans the two; a
        // rest between them (frames outside any repetition) is one recording, kept whole. A run
        // outside any repetition after one inside: a `trial` event without a label.
        if start > 0 && rep.is_some() && reps.and_then(|r| r[start - 1]).is_some() {
            w.next_seq += 1;
            w.last_label = None;
        }
        if rep.is_some() || start > 0 {
            let ts = w.timestamp(w.next_seq);
            let detail = rep.map_or_else(|| "no repetition".to_string(), |r| format!("rep {r}"));
            w.rec.event(&EventMsg { timestamp_ns: ts, kind: "trial".into(), detail, label: rep.map(|r| i32::try_from(r).unwrap_or(i32::MAX)) })?;
            w.written.trials += u64::from(rep.is_some());
        }
        w.append(&data[start * c..end * c], &labels[start..end])?;
        start = end;
    }
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mcap_io::{read_session, SessionMessage};

    fn tmp(name: &str) -> std::path::PathBuf {
        std::env::temp_dir().join(format!("emg-io-session-write-{}-{name}", std::process::id()))
    }

    fn info(channels: usize) -> StreamInfo {
        StreamInfo { channels, sample_rate_hz: 2000.0, units: "mV".into() }
    }

    #[test]
    fn round_trip_with_trials_labels_and_a_gap() {
        let p = tmp("trials.mcap");
        let opts = WriteOptions { class_names: vec!["rest".into(), "thumb".into()], ..WriteOptions::default() };
        let mut w = SessionWriter::create(&p, &info(2), &opts).unwrap();
        w.trial(Some(1), "a.csv").unwrap();
        let a: Vec<f32> = (0..50 * 2).map(|i| i as f32 * 0.001).collect();
        w.append(&a, &[Some(1); 50]).unwrap();
        w.trial(Some(2), "b.csv").unwrap();
        w.append(&a[..30 * 2], &[None; 30]).unwrap();
        let done = w.finish().unwrap();
        assert_eq!(done, Written { frames: 80, labelled: 50, trials: 2, chunks: 3 + 2 });
        let s = read_session(&p).unwrap();
        assert!(s.recovery.complete);
        let raw: Vec<_> = s.raw().collect();
        assert_eq!(raw.iter().map(|r| (r.seq, r.frames)).collect::<Vec<_>>(), [(0, 20), (20, 20), (40, 10), (51, 20), (71, 10)], "a one-frame gap between trials");
        assert_eq!(raw[3].timestamp_ns, 51 * 500_000);
        let data: Vec<f32> = raw[..3].iter().flat_map(|r| r.data.clone()).collect();
        assert_eq!(data, a);
        assert!(raw[..3].iter().all(|r| r.labels.iter().all(|l| *l == 1)) && raw[3..].iter().all(|r| r.labels.iter().all(|l| *l == -1)));
        let events: Vec<(String, String, Option<i32>)> =
            s.messages.iter().filter_map(|(_, m)| if let SessionMessage::Event(e) = m { Some((e.kind.clone(), e.detail.clone(), e.label)) } else { None }).collect();
        assert_eq!(events[0], ("trial".into(), "rep 1, a.csv".into(), Some(1)));
        assert_eq!(events[1], ("label".into(), "thumb".into(), Some(1)));
        assert_eq!(events[2], ("trial".into(), "rep 2, b.csv".into(), Some(2)));
        assert_eq!(events[3], ("label".into(), "-".into(), Some(-1)));
        assert_eq!(s.metadata["session"]["class_names"], "[\"rest\",\"thumb\"]");
    }

    #[test]
    fn write_session_marks_repetitions() {
        let p = tmp("reps.mcap");
        let data = vec![0.01f32; 60 * 3];
        let labels: Vec<Label> = (0..60).map(|i| if i < 20 { None } else { Some(4) }).collect();
        let reps: Vec<Option<u32>> = (0..60)
            .map(|i| {
                if i < 20 {
                    None
                } else if i < 40 {
                    Some(0)
                } else {
                    Some(1)
                }
            })
            .collect();
        let w = write_session(&p, &info(3), &data, &labels, Some(&reps), &WriteOptions::default()).unwrap();
        assert_eq!((w.frames, w.trials), (60, 2));
        let s = read_session(&p).unwrap();
        assert_eq!(s.raw().map(|r| r.seq).collect::<Vec<_>>(), [0, 20, 41], "a gap where repetition 1 follows repetition 0 directly, none after the rest");
        let meta = &s.metadata["session"];
        assert_eq!((meta["units"].as_str(), meta["input_units"].as_str(), meta["scale_to_mv"].as_str()), ("mV", "mV", "1"));
        let trials: Vec<Option<i32>> = s.messages.iter().filter_map(|(_, m)| if let SessionMessage::Event(e) = m { (e.kind == "trial").then_some(e.label) } else { None }).collect();
        assert_eq!(trials, [Some(0), Some(1)]);
    }

    #[test]
    fn bad_arguments_are_named_and_leave_no_file() {
        let p = tmp("bad.mcap");
        let e = |data: &[f32], labels: &[Label], i: StreamInfo| write_session(&p, &i, data, labels, None, &WriteOptions::default()).unwrap_err().to_string();
        let mut d = vec![0.0f32; 10 * 2];
        d[7] = f32::NAN;
        assert_eq!(e(&d, &[None; 10], info(2)), "data: frame 3, channel 1: NaN is not a finite number (samples are mV)");
        assert!(!p.exists(), "a refused call writes nothing");
        assert_eq!(e(&[0.0; 20], &[None; 9], info(2)), "labels: 9 labels for 10 frames: one label per frame");
        assert_eq!(e(&[0.0; 21], &[None; 10], info(2)), "data: 21 samples are not whole frames of 2 channels");
        assert!(e(&[0.0; 20], &[None; 10], StreamInfo { sample_rate_hz: f64::NAN, ..info(2) }).starts_with("sample_rate_hz: "));
        assert!(e(&[0.0; 20], &[None; 20], info(0)).starts_with("channels: "));
        assert_eq!(e(&[], &[], info(2)), "data: no frames");
        let opts = WriteOptions { class_names: vec!["a".into(), "b".into()], ..WriteOptions::default() };
        let e = write_session(&p, &info(1), &[0.0; 3], &[Some(0), Some(1), Some(2)], None, &opts).unwrap_err().to_string();
        assert_eq!(e, "labels: frame 2: class 2 is out of range: there are 2 class names");
        assert!(!p.exists());
        let e = write_session(&p, &info(1), &[0.0; 3], &[None; 3], Some(&[None; 2]), &WriteOptions::default()).unwrap_err().to_string();
        assert!(e.starts_with("reps: "), "{e}");
    }
}
