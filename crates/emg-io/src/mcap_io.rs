//! Sessions in MCAP: a recorder that other MCAP tools (Foxglove, the `mcap` CLI, Python's
//! `mcap`) can read, and a reader that recovers what a killed recorder left behind.
//!
//! | topic | schema (JSON Schema, JSON messages) | one message per |
//! |---|---|---|
//! | `/emg/raw` | `emg_hand.RawChunk` | chunk of samples: `data` channels-last, `labels`, and per-channel `mean_abs` for plotting |
//! | `/cnn/prediction` | `emg_hand.Prediction` | window: class probabilities and arg-max |
//! | `/vote` | `emg_hand.Vote` | window: voted class, majority or fallback |
//! | `/fingers/command` | `emg_hand.Fingers` | command sent to the hand |
//! | `/fingers/position` | `emg_hand.Fingers` | positions read from the hand |
//! | `/events` | `emg_hand.Event` | label change, fault, config change, gap |
//!
//! From Python, read a finished file with `mcap.reader.make_reader`; a file from a killed
//! recorder with `NonSeekingReader(f).iter_messages(log_time_order=False)` (measured with
//! `mcap` 1.6: `make_reader` fails on it, and the default log-time ordering buffers every
//! message and loses them all at the torn end).
//!
//! Log times are the stream's monotonic nanoseconds. Session facts (configuration, model file
//! hash, software version) are MCAP metadata records. Chunks are closed at least once a second,
//! so a killed recorder loses at most about a second.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::time::{Duration, Instant};

use mcap::records::{MessageHeader, Metadata, Record};
use serde::{Deserialize, Serialize};

use crate::stream::{Chunk, Label, Source, StreamInfo};

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// A chunk of raw samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawChunkMsg {
    /// Sequence number of the first frame.
    pub seq: u64,
    /// Timestamp of the first frame, ns.
    pub timestamp_ns: u64,
    /// Frames per second.
    pub sample_rate_hz: f64,
    /// Channels per frame.
    pub channels: u32,
    /// Frames in this message.
    pub frames: u32,
    /// `frames * channels` samples, channels-last, mV.
    pub data: Vec<f32>,
    /// Per-frame true gesture, -1 for none.
    pub labels: Vec<i16>,
    /// Per-channel mean absolute value over the chunk, for plotting.
    pub mean_abs: Vec<f32>,
}

/// One CNN decision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictionMsg {
    /// Time of the window's last frame, ns.
    pub timestamp_ns: u64,
    /// Sequence number of the window's last frame.
    pub window_seq: u64,
    /// Arg-max class.
    pub class: u32,
    /// Class probabilities.
    pub probabilities: Vec<f32>,
}

/// One voter decision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VoteMsg {
    /// Time, ns.
    pub timestamp_ns: u64,
    /// Voted class.
    pub class: u32,
    /// True if a class held the majority, false if it is the latest-class fallback.
    pub majority: bool,
}

/// Five finger values in [0, 1].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FingersMsg {
    /// Time, ns.
    pub timestamp_ns: u64,
    /// Thumb.
    pub thumb: f32,
    /// Index.
    pub index: f32,
    /// Middle.
    pub middle: f32,
    /// Ring.
    pub ring: f32,
    /// Little.
    pub little: f32,
}

impl FingersMsg {
    /// From an array in finger order.
    pub fn new(timestamp_ns: u64, f: [f32; 5]) -> Self {
        FingersMsg { timestamp_ns, thumb: f[0], index: f[1], middle: f[2], ring: f[3], little: f[4] }
    }
    /// As an array in finger order.
    pub fn values(&self) -> [f32; 5] {
        [self.thumb, self.index, self.middle, self.ring, self.little]
    }
}

/// Something that happened.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EventMsg {
    /// Time, ns.
    pub timestamp_ns: u64,
    /// `label`, `fault`, `recovered`, `config` or `gap`.
    pub kind: String,
    /// Free text.
    pub detail: String,
    /// For `label`: the gesture now performed (-1 for rest).
    pub label: Option<i32>,
}

/// Topic, schema name and JSON Schema of each channel.
pub const CHANNELS: [(&str, &str, &str); 6] = [
    ("/emg/raw", "emg_hand.RawChunk", RAW_SCHEMA),
    ("/cnn/prediction", "emg_hand.Prediction", PREDICTION_SCHEMA),
    ("/vote", "emg_hand.Vote", VOTE_SCHEMA),
    ("/fingers/command", "emg_hand.Fingers", FINGERS_SCHEMA),
    ("/fingers/position", "emg_hand.Fingers", FINGERS_SCHEMA),
    ("/events", "emg_hand.Event", EVENT_SCHEMA),
];

const RAW_SCHEMA: &str = r#"{"title":"emg_hand.RawChunk","type":"object","properties":{"seq":{"type":"integer"},"timestamp_ns":{"type":"integer"},"sample_rate_hz":{"type":"number"},"channels":{"type":"integer"},"frames":{"type":"integer"},"data":{"type":"array","items":{"type":"number"}},"labels":{"type":"array","items":{"type":"integer"}},"mean_abs":{"type":"array","items":{"type":"number"}}},"required":["seq","timestamp_ns","sample_rate_hz","channels","frames","data","labels","mean_abs"]}"#;
const PREDICTION_SCHEMA: &str = r#"{"title":"emg_hand.Prediction","type":"object","properties":{"timestamp_ns":{"type":"integer"},"window_seq":{"type":"integer"},"class":{"type":"integer"},"probabilities":{"type":"array","items":{"type":"number"}}},"required":["timestamp_ns","window_seq","class","probabilities"]}"#;
const VOTE_SCHEMA: &str = r#"{"title":"emg_hand.Vote","type":"object","properties":{"timestamp_ns":{"type":"integer"},"class":{"type":"integer"},"majority":{"type":"boolean"}},"required":["timestamp_ns","class","majority"]}"#;
const FINGERS_SCHEMA: &str = r#"{"title":"emg_hand.Fingers","type":"object","properties":{"timestamp_ns":{"type":"integer"},"thumb":{"type":"number"},"index":{"type":"number"},"middle":{"type":"number"},"ring":{"type":"number"},"little":{"type":"number"}},"required":["timestamp_ns","thumb","index","middle","ring","little"]}"#;
const EVENT_SCHEMA: &str = r#"{"title":"emg_hand.Event","type":"object","properties":{"timestamp_ns":{"type":"integer"},"kind":{"type":"string"},"detail":{"type":"string"},"label":{"type":["integer","null"]}},"required":["timestamp_ns","kind","detail"]}"#;

/// Errors recording or reading a session; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum McapIoError {
    /// File system.
    #[error("{file}: {source}")]
    Io {
        /// Path.
        file: String,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// The MCAP library refused.
    #[error("{file}: MCAP: {reason}")]
    Mcap {
        /// Path.
        file: String,
        /// What it said.
        reason: String,
    },
    /// Not an MCAP file at all.
    #[error("{file}: not an MCAP file (it does not start with the MCAP magic bytes)")]
    NotMcap {
        /// Path.
        file: String,
    },
    /// A known topic with an unexpected schema or encoding.
    #[error("{file}: channel {topic} has schema {found:?}, expected {expected:?} with JSON encoding")]
    Schema {
        /// Path.
        file: String,
        /// Topic.
        topic: String,
        /// Schema found.
        found: String,
        /// Schema expected.
        expected: String,
    },
    /// A message that does not decode.
    #[error("{file}: message {sequence} on {topic}: {reason}")]
    Message {
        /// Path.
        file: String,
        /// Topic.
        topic: String,
        /// MCAP sequence number.
        sequence: u32,
        /// Decoder message.
        reason: String,
    },
}

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    /// zstd (single-threaded: the recorder must not start a thread per CPU).
    #[default]
    Zstd,
    /// LZ4.
    Lz4,
    /// None.
    None,
}

/// Writes a session.
pub struct Recorder {
    file: String,
    writer: mcap::Writer<BufWriter<File>>,
    ids: [u16; 6],
    seq: [u32; 6],
    last_flush: Instant,
    scratch: Vec<u8>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder").field("file", &self.file).finish()
    }
}

impl Recorder {
    /// Creates `path` and registers the six channels.
    pub fn create(path: impl AsRef<Path>, compression: Compression) -> Result<Self, McapIoError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let f = File::create(path).map_err(|source| McapIoError::Io { file: file.clone(), source })?;
        let opts = mcap::WriteOptions::new()
            .compression(match compression {
                Compression::Zstd => Some(mcap::Compression::Zstd),
                Compression::Lz4 => Some(mcap::Compression::Lz4),
                Compression::None => None,
            })
            .compression_threads(0)
            .profile("")
            .library(concat!("emg-io ", env!("CARGO_PKG_VERSION")));
        let m = |e: mcap::McapError| McapIoError::Mcap { file: file.clone(), reason: e.to_string() };
        let mut writer = opts.create(BufWriter::new(f)).map_err(m)?;
        let mut ids = [0u16; 6];
        for (i, (topic, schema, data)) in CHANNELS.iter().enumerate() {
            let sid = writer.add_schema(schema, "jsonschema", data.as_bytes()).map_err(m)?;
            ids[i] = writer.add_channel(sid, topic, "json", &BTreeMap::new()).map_err(m)?;
        }
        Ok(Recorder { file, writer, ids, seq: [0; 6], last_flush: Instant::now(), scratch: Vec::with_capacity(4096) })
    }

    fn mcap_err(&self) -> impl Fn(mcap::McapError) -> McapIoError + '_ {
        move |e| McapIoError::Mcap { file: self.file.clone(), reason: e.to_string() }
    }

    fn write<T: Serialize>(&mut self, channel: usize, log_time: u64, msg: &T) -> Result<(), McapIoError> {
        self.scratch.clear();
        serde_json::to_writer(&mut self.scratch, msg).map_err(|e| McapIoError::Message {
            file: self.file.clone(),
            topic: CHANNELS[channel].0.into(),
            sequence: self.seq[channel],
            reason: e.to_string(),
        })?;
        let header = MessageHeader { channel_id: self.ids[channel], sequence: self.seq[channel], log_time, publish_time: log_time };
        self.seq[channel] = self.seq[channel].wrapping_add(1);
        let r = self.writer.write_to_known_channel(&header, &self.scratch);
        r.map_err(|e| McapIoError::Mcap { file: self.file.clone(), reason: e.to_string() })?;
        if self.last_flush.elapsed() >= FLUSH_EVERY {
            self.flush()?;
        }
        Ok(())
    }

    /// Closes the current chunk and flushes it to disk.
    pub fn flush(&mut self) -> Result<(), McapIoError> {
        self.last_flush = Instant::now();
        let r = self.writer.flush();
        r.map_err(self.mcap_err())
    }

    /// A metadata record, e.g. `session` with config, model hash and software version.
    pub fn metadata(&mut self, name: &str, values: BTreeMap<String, String>) -> Result<(), McapIoError> {
        let r = self.writer.write_metadata(&Metadata { name: name.into(), metadata: values });
        r.map_err(self.mcap_err())
    }

    /// Raw samples of one chunk.
    pub fn raw(&mut self, info: &StreamInfo, chunk: &Chunk, data: &[f32], labels: &[Label]) -> Result<(), McapIoError> {
        let c = info.channels;
        let n = chunk.frames;
        let mut mean_abs = vec![0.0f32; c];
        for f in data[..n * c].chunks_exact(c) {
            for (m, v) in mean_abs.iter_mut().zip(f) {
                *m += v.abs() / n as f32;
            }
        }
        let msg = RawChunkMsg {
            seq: chunk.first_seq,
            timestamp_ns: chunk.timestamp_ns,
            sample_rate_hz: info.sample_rate_hz,
            channels: c as u32,
            frames: n as u32,
            data: data[..n * c].to_vec(),
            labels: labels[..n].iter().map(|l| l.map_or(-1, i16::from)).collect(),
            mean_abs,
        };
        self.write(0, chunk.timestamp_ns, &msg)
    }

    /// A CNN decision.
    pub fn prediction(&mut self, msg: &PredictionMsg) -> Result<(), McapIoError> {
        self.write(1, msg.timestamp_ns, msg)
    }

    /// A voter decision.
    pub fn vote(&mut self, msg: &VoteMsg) -> Result<(), McapIoError> {
        self.write(2, msg.timestamp_ns, msg)
    }

    /// Finger commands.
    pub fn command(&mut self, msg: &FingersMsg) -> Result<(), McapIoError> {
        self.write(3, msg.timestamp_ns, msg)
    }

    /// Finger positions.
    pub fn position(&mut self, msg: &FingersMsg) -> Result<(), McapIoError> {
        self.write(4, msg.timestamp_ns, msg)
    }

    /// An event.
    pub fn event(&mut self, msg: &EventMsg) -> Result<(), McapIoError> {
        self.write(5, msg.timestamp_ns, msg)
    }

    /// Writes the summary and closes the file.
    pub fn finish(mut self) -> Result<(), McapIoError> {
        let r = self.writer.finish();
        r.map_err(self.mcap_err())?;
        Ok(())
    }
}

/// A decoded message with its log time.
#[derive(Debug, Clone, PartialEq)]
pub enum SessionMessage {
    /// `/emg/raw`.
    Raw(RawChunkMsg),
    /// `/cnn/prediction`.
    Prediction(PredictionMsg),
    /// `/vote`.
    Vote(VoteMsg),
    /// `/fingers/command`.
    Command(FingersMsg),
    /// `/fingers/position`.
    Position(FingersMsg),
    /// `/events`.
    Event(EventMsg),
}

/// How much of the file could be read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recovery {
    /// File size.
    pub file_bytes: u64,
    /// Bytes up to the end of the last complete record.
    pub readable_bytes: u64,
    /// The file ends with its footer and magic (the recorder finished).
    pub complete: bool,
}

impl Recovery {
    /// Bytes after the last complete record (lost).
    pub fn lost_bytes(&self) -> u64 {
        self.file_bytes - self.readable_bytes
    }
}

/// A session read back.
#[derive(Debug, Clone)]
pub struct Session {
    /// Messages in file order.
    pub messages: Vec<(u64, SessionMessage)>,
    /// Metadata records by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// What was recovered.
    pub recovery: Recovery,
}

impl Session {
    /// Raw chunks only.
    pub fn raw(&self) -> impl Iterator<Item = &RawChunkMsg> {
        self.messages.iter().filter_map(|(_, m)| if let SessionMessage::Raw(r) = m { Some(r) } else { None })
    }
}

/// Length of the prefix made of complete records, and whether the file is complete.
fn complete_prefix(buf: &[u8]) -> (usize, bool) {
    let mut p = MAGIC.len();
    loop {
        if buf.len() < p + 9 {
            return (p, false);
        }
        let op = buf[p];
        let mut len = [0u8; 8];
        len.copy_from_slice(&buf[p + 1..p + 9]);
        let Some(end) = usize::try_from(u64::from_le_bytes(len)).ok().and_then(|l| (p + 9).checked_add(l)) else {
            return (p, false);
        };
        if end > buf.len() {
            return (p, false);
        }
        p = end;
        if op == 0x02 {
            // Footer: complete when the closing magic follows.
            return if buf.len() >= p + 8 && &buf[p..p + 8] == MAGIC { (p + 8, true) } else { (p, false) };
        }
    }
}

/// Reads a session, recovering a truncated one up to its last complete chunk.
pub fn read_session(path: impl AsRef<Path>) -> Result<Session, McapIoError> {
    let path = path.as_ref();
    let file = path.display().to_string();
    let buf = std::fs::read(path).map_err(|source| McapIoError::Io { file: file.clone(), source })?;
    if buf.len() < MAGIC.len() || &buf[..MAGIC.len()] != MAGIC {
        return Err(McapIoError::NotMcap { file });
    }
    let (readable, complete) = complete_prefix(&buf);
    let recovery = Recovery { file_bytes: buf.len() as u64, readable_bytes: readable as u64, complete };
    let data = &buf[..readable];
    let m = |e: mcap::McapError| McapIoError::Mcap { file: file.clone(), reason: e.to_string() };
    let records = if complete {
        mcap::read::ChunkFlattener::new(data)
    } else {
        mcap::read::ChunkFlattener::new_with_options(data, mcap::read::Options::IgnoreEndMagic.into())
    }
    .map_err(m)?;
    let mut schemas: BTreeMap<u16, (String, String)> = BTreeMap::new();
    let mut topics: BTreeMap<u16, (usize, String)> = BTreeMap::new();
    let mut messages = Vec::new();
    let mut metadata = BTreeMap::new();
    for rec in records {
        let rec = match rec {
            Ok(r) => r,
            // A truncated file ends without a data-end record: what came before is the session.
            Err(_) if !complete => break,
            Err(e) => return Err(m(e)),
        };
        match rec {
            Record::Schema { header, .. } => {
                schemas.insert(header.id, (header.name, header.encoding));
            }
            Record::Channel(ch) => {
                let Some(k) = CHANNELS.iter().position(|(t, _, _)| *t == ch.topic) else { continue };
                let (name, _) = schemas.get(&ch.schema_id).cloned().unwrap_or_default();
                if name != CHANNELS[k].1 || ch.message_encoding != "json" {
                    return Err(McapIoError::Schema {
                        file,
                        topic: ch.topic,
                        found: format!("{name} ({})", ch.message_encoding),
                        expected: CHANNELS[k].1.into(),
                    });
                }
                topics.insert(ch.id, (k, ch.topic));
            }
            Record::Message { header, data } => {
                let Some((k, topic)) = topics.get(&header.channel_id) else { continue };
                let err = |e: serde_json::Error| McapIoError::Message {
                    file: file.clone(),
                    topic: topic.clone(),
                    sequence: header.sequence,
                    reason: e.to_string(),
                };
                let msg = match k {
                    0 => SessionMessage::Raw(serde_json::from_slice(&data).map_err(err)?),
                    1 => SessionMessage::Prediction(serde_json::from_slice(&data).map_err(err)?),
                    2 => SessionMessage::Vote(serde_json::from_slice(&data).map_err(err)?),
                    3 => SessionMessage::Command(serde_json::from_slice(&data).map_err(err)?),
                    4 => SessionMessage::Position(serde_json::from_slice(&data).map_err(err)?),
                    _ => SessionMessage::Event(serde_json::from_slice(&data).map_err(err)?),
                };
                messages.push((header.log_time, msg));
            }
            Record::Metadata(md) => {
                metadata.insert(md.name, md.metadata);
            }
            _ => {}
        }
    }
    Ok(Session { messages, metadata, recovery })
}

/// Replays a session's raw EMG as a [`Source`] (as fast as possible; wrap it in
/// [`crate::pacing::Paced`] for the original pacing).
#[derive(Debug, Clone)]
pub struct ReplaySource {
    info: StreamInfo,
    chunks: Vec<RawChunkMsg>,
    next: usize,
    offset: usize,
}

/// A session with nothing to replay.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplayError {
    /// No raw chunks.
    #[error("the session has no /emg/raw messages")]
    NoRaw,
    /// Chunks that disagree about the stream's shape.
    #[error("raw chunk {seq}: {reason}")]
    Inconsistent {
        /// First sequence number of the chunk.
        seq: u64,
        /// What disagrees.
        reason: String,
    },
}

impl ReplaySource {
    /// The raw chunks of `session`, checked for a consistent shape.
    pub fn new(session: &Session) -> Result<Self, ReplayError> {
        let chunks: Vec<RawChunkMsg> = session.raw().cloned().collect();
        let first = chunks.first().ok_or(ReplayError::NoRaw)?;
        let (c, fs) = (first.channels, first.sample_rate_hz);
        for ch in &chunks {
            let bad = |reason: String| Err(ReplayError::Inconsistent { seq: ch.seq, reason });
            if ch.channels != c || ch.sample_rate_hz != fs {
                return bad(format!("{} channels at {} Hz, the first chunk has {c} at {fs}", ch.channels, ch.sample_rate_hz));
            }
            if ch.data.len() != (ch.frames * ch.channels) as usize || ch.labels.len() != ch.frames as usize {
                return bad(format!("{} samples and {} labels for {} frames", ch.data.len(), ch.labels.len(), ch.frames));
            }
        }
        let info = StreamInfo { channels: c as usize, sample_rate_hz: fs, units: "mV".into() };
        Ok(ReplaySource { info, chunks, next: 0, offset: 0 })
    }
}

impl Source for ReplaySource {
    type Error = std::convert::Infallible;

    fn info(&self) -> &StreamInfo {
        &self.info
    }

    /// Returns recorded frames in order, never merging across recorded chunks, so recorded gaps
    /// stay visible to [`crate::SequenceCheck`].
    fn read(&mut self, frames: &mut [f32], labels: &mut [Label]) -> Result<Option<Chunk>, Self::Error> {
        let c = self.info.channels;
        let Some(ch) = self.chunks.get(self.next) else { return Ok(None) };
        let left = ch.frames as usize - self.offset;
        let n = left.min(frames.len() / c).min(labels.len());
        if n == 0 {
            return Ok(None);
        }
        frames[..n * c].copy_from_slice(&ch.data[self.offset * c..(self.offset + n) * c]);
        for (l, &v) in labels[..n].iter_mut().zip(&ch.labels[self.offset..]) {
            *l = u8::try_from(v).ok();
        }
        let first_seq = ch.seq + self.offset as u64;
        let timestamp_ns = ch.timestamp_ns + (self.offset as f64 * self.info.frame_period_ns()).round() as u64;
        self.offset += n;
        if self.offset == ch.frames as usize {
            self.next += 1;
            self.offset = 0;
        }
        Ok(Some(Chunk { frames: n, first_seq, timestamp_ns }))
    }
}
