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
//! | `/events` | `emg_hand.Event` | label change, fault, config change, gap, trial start |
//!
//! From Python, read a finished file with `mcap.reader.make_reader`; a file from a killed
//! recorder with `NonSeekingReader(f).iter_messages(log_time_order=False)` (measured with
//! `mcap` 1.6: `make_reader` fails on it, and the default log-time ordering buffers every
//! message and loses them all at the torn end).
//!
//! Log times are the stream's monotonic nanoseconds. Session facts (configuration, model file
//! hash, software version) are MCAP metadata records. Chunks are closed at least once a second,
//! so a killed recorder loses at most about a second.
//!
//! The reader takes no byte on trust: chunk, data-section and summary CRCs, every record length
//! and every message are checked; what fails is reported by file offset in
//! [`Recovery::damaged`] and skipped, and reading goes on (see [`read_session`]).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Read};
use std::path::Path;
use std::time::{Duration, Instant};

use mcap::records::{op, MessageHeader, Metadata};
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
    /// A window rejected with no rest class: the hand relaxed (`class` is the window's
    /// arg-max). Absent in recordings made before it existed.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub uncertain: bool,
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
    /// `label`, `fault`, `recovered`, `config`, `gap`, or `trial` (the start of a trial in a
    /// session written by [`crate::session_write`]).
    pub kind: String,
    /// Free text.
    pub detail: String,
    /// For `label`: the gesture now performed (-1 for rest); for `trial`: its repetition.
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
const VOTE_SCHEMA: &str = r#"{"title":"emg_hand.Vote","type":"object","properties":{"timestamp_ns":{"type":"integer"},"class":{"type":"integer"},"majority":{"type":"boolean"},"uncertain":{"type":"boolean"}},"required":["timestamp_ns","class","majority"]}"#;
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
    /// Reading the file would hold more memory than a read may take (see [`ReadLimits`]).
    #[error("{file}: reading it would hold at least {} in memory ({what}), more than the {} a read may take ({basis}); nothing of it was returned", crate::memory::mb(*needed), crate::memory::mb(*allowed))]
    TooLarge {
        /// Path.
        file: String,
        /// Bytes it would hold at least.
        needed: u64,
        /// Bytes a read may hold.
        allowed: u64,
        /// Where it went over: the file itself, or the chunk or message at an offset.
        what: String,
        /// Where the bound comes from.
        basis: String,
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

impl SessionMessage {
    /// Bytes this message holds in memory, its heap and its place in [`Session::messages`]
    /// included: what [`ReadLimits`] counts.
    pub fn memory_bytes(&self) -> u64 {
        let heap = match self {
            SessionMessage::Raw(r) => 4 * r.data.capacity() + 2 * r.labels.capacity() + 4 * r.mean_abs.capacity(),
            SessionMessage::Prediction(p) => 4 * p.probabilities.capacity(),
            SessionMessage::Event(e) => e.kind.capacity() + e.detail.capacity(),
            SessionMessage::Vote(_) | SessionMessage::Command(_) | SessionMessage::Position(_) => 0,
        };
        (std::mem::size_of::<(u64, SessionMessage)>() + heap) as u64
    }
}

/// What reading a session may hold in memory at once: the file's bytes, the messages decoded
/// so far, and the chunk being decompressed. A compressed chunk may claim 64 MiB from a few
/// KiB, so a file of a few MiB can decode to gigabytes; past the bound the read is refused,
/// naming where, instead of ending the process in an allocation failure or the OOM killer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReadLimits {
    /// Bytes a read may hold at once.
    pub max_bytes: u64,
    /// Where the bound comes from, for the refusal.
    pub basis: String,
}

impl ReadLimits {
    /// Half of the memory the kernel can give without swapping when the read starts
    /// ([`crate::memory::available_bytes`]): the other half is left to the process that reads
    /// (a daemon driving a hand) and to the machine. No bound where the OS does not say.
    pub fn from_available_memory() -> Self {
        match crate::memory::available_bytes() {
            Some(free) => ReadLimits { max_bytes: free / 2, basis: format!("half of the {} this machine had available", crate::memory::mb(free)) },
            None => ReadLimits { max_bytes: u64::MAX, basis: "the available memory is unknown here".into() },
        }
    }
}

/// A part of a session file that failed a check and was skipped.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Damage {
    /// File offset of the record concerned: for anything inside a chunk (its records, its
    /// messages) the chunk's, otherwise the record's own (or where unreadable bytes begin).
    pub offset: u64,
    /// What failed, and what was skipped.
    pub reason: String,
}

impl std::fmt::Display for Damage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "offset {}: {}", self.offset, self.reason)
    }
}

/// How much of the file could be read, and what failed its checks.
///
/// A killed recorder leaves a torn last record: that is truncation, not damage (`finished` and
/// `complete` are false, `damaged` stays empty). Whatever else fails a check is listed in
/// `damaged`, and a file with any damage is never `complete`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recovery {
    /// File size.
    pub file_bytes: u64,
    /// Bytes up to the end of the last complete record.
    pub readable_bytes: u64,
    /// The recorder finished (footer and closing magic) and nothing is damaged: every record,
    /// chunk CRC, section CRC and message passed its checks.
    pub complete: bool,
    /// The file ends with its footer and closing magic, damaged or not.
    pub finished: bool,
    /// Chunks, records and messages that failed a check and were skipped, in the order found.
    pub damaged: Vec<Damage>,
}

impl Recovery {
    /// Bytes after the last complete record (lost).
    pub fn lost_bytes(&self) -> u64 {
        self.file_bytes.saturating_sub(self.readable_bytes)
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

/// Channels a raw chunk may have.
pub const MAX_RAW_CHANNELS: u32 = 1024;
/// Largest uncompressed chunk accepted (the recorder closes chunks at about 1 MiB; other MCAP
/// writers default to a few MiB): what a chunk's claimed size may make the reader allocate.
const MAX_CHUNK_BYTES: u64 = 64 << 20;
/// Largest compression ratio accepted for a chunk, so that a small file cannot claim gigabytes.
const MAX_CHUNK_RATIO: u64 = 1 << 16;
/// Opcode and length in front of every record.
const RECORD_HEADER: usize = 9;

/// The spec's name of a record opcode.
fn op_name(opcode: u8) -> &'static str {
    match opcode {
        op::HEADER => "header",
        op::FOOTER => "footer",
        op::SCHEMA => "schema",
        op::CHANNEL => "channel",
        op::MESSAGE => "message",
        op::CHUNK => "chunk",
        op::MESSAGE_INDEX => "message index",
        op::CHUNK_INDEX => "chunk index",
        op::ATTACHMENT => "attachment",
        op::ATTACHMENT_INDEX => "attachment index",
        op::STATISTICS => "statistics",
        op::METADATA => "metadata",
        op::METADATA_INDEX => "metadata index",
        op::SUMMARY_OFFSET => "summary offset",
        op::DATA_END => "data end",
        _ => "unknown",
    }
}

/// Opcodes of the MCAP spec. The recorder writes no others, so anything else is damage.
fn is_opcode(b: u8) -> bool {
    (op::HEADER..=op::DATA_END).contains(&b)
}

fn le_u32(buf: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(buf.get(at..at.checked_add(4)?)?.try_into().ok()?))
}

fn le_u64(buf: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(buf.get(at..at.checked_add(8)?)?.try_into().ok()?))
}

/// The record at `p` if it is one: a spec opcode and a body that lies inside `buf`.
fn framed(buf: &[u8], p: usize) -> Option<(u8, &[u8])> {
    let opcode = *buf.get(p)?;
    if !is_opcode(opcode) {
        return None;
    }
    let n = usize::try_from(le_u64(buf, p + 1)?).ok()?;
    let start = p + RECORD_HEADER;
    Some((opcode, buf.get(start..start.checked_add(n)?)?))
}

/// CRC-32 (ISO-HDLC, as MCAP uses), eight bytes at a time.
const CRC_TABLES: [[u32; 256]; 8] = crc_tables();

const fn crc_tables() -> [[u32; 256]; 8] {
    let mut t = [[0u32; 256]; 8];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
            k += 1;
        }
        t[0][i] = c;
        i += 1;
    }
    let mut i = 0;
    while i < 256 {
        let mut j = 1;
        while j < 8 {
            t[j][i] = (t[j - 1][i] >> 8) ^ t[0][(t[j - 1][i] & 0xFF) as usize];
            j += 1;
        }
        i += 1;
    }
    t
}

fn crc32(bytes: &[u8]) -> u32 {
    let t = &CRC_TABLES;
    let mut c = !0u32;
    let mut words = bytes.chunks_exact(8);
    for b in &mut words {
        let lo = c ^ u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        c = t[7][(lo & 0xFF) as usize]
            ^ t[6][((lo >> 8) & 0xFF) as usize]
            ^ t[5][((lo >> 16) & 0xFF) as usize]
            ^ t[4][(lo >> 24) as usize]
            ^ t[3][b[4] as usize]
            ^ t[2][b[5] as usize]
            ^ t[1][b[6] as usize]
            ^ t[0][b[7] as usize];
    }
    for &b in words.remainder() {
        c = t[0][((c ^ u32::from(b)) & 0xFF) as usize] ^ (c >> 8);
    }
    !c
}

/// The little-endian fields of one record body, each checked against the bytes present before
/// anything is allocated for it.
struct Fields<'a> {
    body: &'a [u8],
    pos: usize,
    record: &'static str,
}

impl<'a> Fields<'a> {
    fn new(record: &'static str, body: &'a [u8]) -> Self {
        Fields { body, pos: 0, record }
    }

    fn left(&self) -> usize {
        self.body.len() - self.pos
    }

    fn bytes(&mut self, n: u64, field: &str) -> Result<&'a [u8], String> {
        let left = self.left();
        match usize::try_from(n) {
            Ok(n) if n <= left => {
                let b = &self.body[self.pos..self.pos + n];
                self.pos += n;
                Ok(b)
            }
            _ => Err(format!("{} record: {field} needs {n} bytes, {left} are left", self.record)),
        }
    }

    fn array<const N: usize>(&mut self, field: &str) -> Result<[u8; N], String> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.bytes(N as u64, field)?);
        Ok(a)
    }

    fn u16(&mut self, field: &str) -> Result<u16, String> {
        self.array(field).map(u16::from_le_bytes)
    }

    fn u32(&mut self, field: &str) -> Result<u32, String> {
        self.array(field).map(u32::from_le_bytes)
    }

    fn u64(&mut self, field: &str) -> Result<u64, String> {
        self.array(field).map(u64::from_le_bytes)
    }

    fn str(&mut self, field: &str) -> Result<&'a str, String> {
        let n = self.u32(field)?;
        let b = self.bytes(n.into(), field)?;
        std::str::from_utf8(b).map_err(|_| format!("{} record: {field} is not UTF-8", self.record))
    }

    fn string_map(&mut self, field: &str) -> Result<BTreeMap<String, String>, String> {
        let n = self.u32(field)?;
        let mut inner = Fields::new(self.record, self.bytes(n.into(), field)?);
        let mut map = BTreeMap::new();
        while inner.left() > 0 {
            let k = inner.str(field)?;
            let v = inner.str(field)?;
            if map.insert(k.to_owned(), v.to_owned()).is_some() {
                return Err(format!("{} record: {field} has the key {k:?} twice", self.record));
            }
        }
        Ok(map)
    }

    fn rest(&mut self) -> &'a [u8] {
        let b = &self.body[self.pos..];
        self.pos = self.body.len();
        b
    }

    /// Fails if bytes are left over.
    fn end(&self) -> Result<(), String> {
        match self.left() {
            0 => Ok(()),
            n => Err(format!("{} record: {n} bytes after its last field", self.record)),
        }
    }
}

/// The header of a chunk record.
struct ChunkHeader<'a> {
    uncompressed_size: u64,
    uncompressed_crc: u32,
    compression: &'a str,
    /// The compressed records.
    records: &'a [u8],
}

fn chunk_header(body: &[u8]) -> Result<ChunkHeader<'_>, String> {
    let mut f = Fields::new("chunk", body);
    f.u64("message_start_time")?;
    f.u64("message_end_time")?;
    let uncompressed_size = f.u64("uncompressed_size")?;
    let uncompressed_crc = f.u32("uncompressed_crc")?;
    let compression = f.str("compression")?;
    let compressed_size = f.u64("compressed_size")?;
    let records = f.bytes(compressed_size, "records (compressed_size)")?;
    if !matches!(compression, "" | "zstd" | "lz4") {
        return Err(format!("chunk record: unsupported compression {compression:?}"));
    }
    if compression.is_empty() && uncompressed_size != compressed_size {
        return Err(format!("chunk record: uncompressed, but uncompressed_size is {uncompressed_size} and compressed_size {compressed_size}"));
    }
    Ok(ChunkHeader { uncompressed_size, uncompressed_crc, compression, records })
}

/// The record length the start of a chunk record implies, from its fixed fields alone (so in
/// constant time): `None` if the bytes present end first, `Some(None)` if they are no chunk
/// header this reader accepts.
fn chunk_extent(avail: &[u8]) -> Option<Option<u64>> {
    // start and end time, uncompressed size and CRC, then the compression string's length
    let clen = usize::try_from(le_u32(avail, 28)?).unwrap_or(usize::MAX);
    if clen > 16 {
        return Some(None);
    }
    let compression = avail.get(32..32 + clen)?;
    if !matches!(compression, b"" | b"zstd" | b"lz4") {
        return Some(None);
    }
    let compressed_size = le_u64(avail, 32 + clen)?;
    Some(((32 + clen + 8) as u64).checked_add(compressed_size))
}

/// Whether a chunk record whose length runs past the end of the file looks like the torn last
/// chunk of a killed recorder: its header, as far as it is there, agrees with its length.
fn torn_chunk(avail: &[u8], record_len: u64) -> bool {
    if record_len == PLACEHOLDER && placeholder_chunk(avail) {
        return true;
    }
    match chunk_extent(avail) {
        None => true,
        Some(implied) => implied == Some(record_len),
    }
}

/// The all-ones length the `mcap` writer puts in a chunk it has started and not yet closed.
const PLACEHOLDER: u64 = u64::MAX;

/// Whether the start of a chunk record is the writer's placeholder header: every size field
/// that is there is all ones (the writer overwrites them when it closes the chunk).
fn placeholder_chunk(avail: &[u8]) -> bool {
    let all_ones = |at: usize| le_u64(avail, at).is_none_or(|v| v == PLACEHOLDER);
    let clen = le_u32(avail, 28).map(|c| c as usize);
    // uncompressed size at 16, then the compressed size after the compression string
    all_ones(16) && clen.is_none_or(|c| c <= 16 && all_ones(32 + c))
}

/// The largest uncompressed size believed of a compressed chunk: a larger claim is damage.
fn believable_size(h: &ChunkHeader<'_>) -> u64 {
    let compressed = h.records.len() as u64;
    MAX_CHUNK_BYTES.min(compressed.saturating_mul(MAX_CHUNK_RATIO).saturating_add(1 << 16))
}

/// A compressed chunk's records, decompressed by the `mcap` crate (which also checks the
/// chunk's CRC before handing out any record). `record` is the whole chunk record.
fn decompress(record: &[u8], h: &ChunkHeader<'_>) -> Result<Vec<u8>, String> {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let compressed = h.records.len() as u64;
    let most = believable_size(h);
    if h.uncompressed_size > most {
        return Err(format!("chunk record: uncompressed_size {} is not believable for {compressed} bytes of {} (at most {most} accepted)", h.uncompressed_size, h.compression));
    }
    // Both sizes were checked against the bytes present and the bounds above.
    let size = h.uncompressed_size as usize;
    let limit = size.max(h.records.len()).saturating_add(1 << 16);
    let opts = LinearReaderOptions::default().with_skip_start_magic(true).with_skip_end_magic(true).with_prevalidate_chunk_crcs(true).with_record_length_limit(limit);
    let mut reader = LinearReader::new_with_options(opts);
    let mut out = Vec::with_capacity(size);
    let mut input = record;
    let err = |e: mcap::McapError| format!("{} chunk: {e}", h.compression);
    while let Some(event) = reader.next_event() {
        match event.map_err(err)? {
            LinearReadEvent::ReadRequest(need) => {
                let n = need.min(input.len());
                reader.insert(n).copy_from_slice(&input[..n]);
                reader.notify_read(n);
                input = &input[n..];
            }
            LinearReadEvent::Record { data, opcode } => {
                if out.len() + RECORD_HEADER + data.len() > size {
                    return Err(format!("{} chunk: its records exceed its uncompressed_size {size}", h.compression));
                }
                out.push(opcode);
                out.extend_from_slice(&(data.len() as u64).to_le_bytes());
                out.extend_from_slice(data);
            }
        }
    }
    if out.len() != size {
        return Err(format!("{} chunk: {} bytes of records, its uncompressed_size says {size}", h.compression, out.len()));
    }
    Ok(out)
}

/// Splits a chunk's records, checking every length against the chunk's end.
fn chunk_records(bytes: &[u8]) -> Result<Vec<(u8, &[u8])>, String> {
    let mut out = Vec::new();
    let mut p = 0;
    while p < bytes.len() {
        let left = bytes.len() - p;
        let (Some(&opcode), Some(len)) = (bytes.get(p), le_u64(bytes, p + 1)) else {
            return Err(format!("chunk byte {p}: {left} bytes left, too few for a record"));
        };
        let body_left = left.saturating_sub(RECORD_HEADER);
        let Some(n) = usize::try_from(len).ok().filter(|&n| n <= body_left) else {
            return Err(format!("{} record at chunk byte {p}: length {len} runs past the chunk's end ({body_left} bytes left)", op_name(opcode)));
        };
        if !matches!(opcode, op::SCHEMA | op::CHANNEL | op::MESSAGE) {
            return Err(format!("chunk byte {p}: opcode 0x{opcode:02x} ({}) does not belong in a chunk", op_name(opcode)));
        }
        out.push((opcode, &bytes[p + RECORD_HEADER..p + RECORD_HEADER + n]));
        p += RECORD_HEADER + n;
    }
    Ok(out)
}

/// A raw chunk's fields agree with each other; nothing is allocated from them.
fn check_raw(r: &RawChunkMsg) -> Result<(), String> {
    if r.channels == 0 || r.channels > MAX_RAW_CHANNELS {
        return Err(format!("{} channels (1 to {MAX_RAW_CHANNELS} accepted)", r.channels));
    }
    if !(r.sample_rate_hz.is_finite() && r.sample_rate_hz > 0.0) {
        return Err(format!("sample_rate_hz {} is not a positive number", r.sample_rate_hz));
    }
    let (frames, channels) = (u64::from(r.frames), u64::from(r.channels));
    if r.data.len() as u64 != frames * channels {
        return Err(format!("{} samples for {frames} frames x {channels} channels", r.data.len()));
    }
    if r.labels.len() as u64 != frames {
        return Err(format!("{} labels for {frames} frames", r.labels.len()));
    }
    if r.mean_abs.len() as u64 != channels {
        return Err(format!("{} mean_abs values for {channels} channels", r.mean_abs.len()));
    }
    // JSON has no NaN or infinity (the recorder writes neither); a number past the f32 range
    // (1e39) would decode to one.
    if let Some(i) = r.data.iter().position(|v| !v.is_finite()) {
        return Err(format!("sample {i} (frame {}, channel {}) is {}: not a finite number of mV", i / r.channels.max(1) as usize, i % r.channels.max(1) as usize, r.data[i]));
    }
    if r.seq.checked_add(frames).is_none() {
        return Err(format!("seq {} + {frames} frames overflows", r.seq));
    }
    let span_ns = (frames as f64 * 1e9 / r.sample_rate_hz).ceil();
    if span_ns >= u64::MAX as f64 || r.timestamp_ns.checked_add(span_ns as u64).is_none() {
        return Err(format!("timestamp_ns {} + {frames} frames at {} Hz overflows", r.timestamp_ns, r.sample_rate_hz));
    }
    if let Some((i, l)) = r.labels.iter().enumerate().find(|(_, l)| !(-1..=255).contains(*l)) {
        return Err(format!("label {l} at frame {i} (-1 for none, or a class 0 to 255)"));
    }
    Ok(())
}

/// Decodes a message on our topic `k` and checks it.
fn decode(k: usize, data: &[u8]) -> Result<SessionMessage, String> {
    let e = |e: serde_json::Error| e.to_string();
    Ok(match k {
        0 => {
            let r: RawChunkMsg = serde_json::from_slice(data).map_err(e)?;
            check_raw(&r)?;
            SessionMessage::Raw(r)
        }
        1 => SessionMessage::Prediction(serde_json::from_slice(data).map_err(e)?),
        2 => SessionMessage::Vote(serde_json::from_slice(data).map_err(e)?),
        3 => SessionMessage::Command(serde_json::from_slice(data).map_err(e)?),
        4 => SessionMessage::Position(serde_json::from_slice(data).map_err(e)?),
        _ => SessionMessage::Event(serde_json::from_slice(data).map_err(e)?),
    })
}

#[derive(Debug, Clone, PartialEq)]
struct ChannelDef {
    topic: String,
    schema_id: u16,
    encoding: String,
}

/// A message in file order: decoded, or waiting for its channel (defined in a skipped chunk,
/// perhaps, and then found in the summary).
enum Slot {
    Decoded(u64, SessionMessage),
    Pending { offset: usize, channel: u16, sequence: u32, log_time: u64, data: Vec<u8> },
}

/// Where a scan of the records ended.
struct End {
    readable: usize,
    finished: bool,
}

struct Reader<'a> {
    file: &'a str,
    buf: &'a [u8],
    /// The file ends with the closing magic: then no record is torn, whatever its length says.
    ends_with_magic: bool,
    damaged: Vec<Damage>,
    schemas: BTreeMap<u16, (String, String)>,
    channels: BTreeMap<u16, ChannelDef>,
    /// Definitions in the summary: used only where the data section's were lost, and only if
    /// the summary's CRC held.
    summary_schemas: Vec<(usize, u16, (String, String))>,
    summary_channels: Vec<(usize, u16, ChannelDef)>,
    summary_ok: bool,
    /// Where the data end record ends (the summary starts), once read.
    data_end: Option<usize>,
    /// Channels checked against [`CHANNELS`]: our topic's index, or `None` for a foreign topic.
    topics: BTreeMap<u16, Option<usize>>,
    slots: Vec<Slot>,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
    limits: &'a ReadLimits,
    /// Bytes held: the file and the messages decoded (or kept to decode) so far.
    held: u64,
}

impl<'a> Reader<'a> {
    /// Counts `bytes` more held for good (`keep`) or for a while (a chunk being decompressed);
    /// past the limit the whole read is refused: a session with a part silently left out
    /// would replay or train as if it were the whole.
    fn hold(&mut self, bytes: u64, keep: bool, what: impl FnOnce() -> String) -> Result<(), McapIoError> {
        let needed = self.held.saturating_add(bytes);
        if needed > self.limits.max_bytes {
            return Err(McapIoError::TooLarge { file: self.file.to_owned(), needed, allowed: self.limits.max_bytes, what: what(), basis: self.limits.basis.clone() });
        }
        if keep {
            self.held = needed;
        }
        Ok(())
    }

    fn damage(&mut self, offset: usize, reason: String) {
        self.damaged.push(Damage { offset: offset as u64, reason });
    }

    /// A record could start at `q`: a spec opcode, a length inside the file, room for the
    /// record's fixed-size fields, and after it a record or the end of the file (`strict`:
    /// a whole record, not the end). Constant time, so that resynchronising stays linear in
    /// the bytes skipped.
    fn plausible(&self, q: usize, strict: bool) -> bool {
        let buf = self.buf;
        let Some((opcode, body)) = framed(buf, q) else { return false };
        let end = q + RECORD_HEADER + body.len();
        let n = body.len();
        let ok = match opcode {
            op::HEADER => false, // only at the start
            op::FOOTER => return n == 20 && buf.get(end..end + MAGIC.len()) == Some(MAGIC.as_slice()),
            op::CHUNK => chunk_extent(body).flatten().is_some_and(|e| e <= n as u64),
            op::DATA_END => n == 4,
            op::SUMMARY_OFFSET => n == 17,
            // The sum of the fixed-size fields (lengths included) of each record.
            op::SCHEMA => n >= 14,
            op::CHANNEL => n >= 16,
            op::MESSAGE => n >= 22,
            op::MESSAGE_INDEX => n >= 6,
            op::CHUNK_INDEX => n >= 64,
            op::ATTACHMENT => n >= 36,
            op::ATTACHMENT_INDEX => n >= 48,
            op::STATISTICS => n >= 46,
            op::METADATA => n >= 8,
            op::METADATA_INDEX => n >= 20,
            _ => false,
        };
        ok && if strict { framed(buf, end).is_some() } else { end == buf.len() || buf.get(end).copied().is_some_and(is_opcode) }
    }

    /// The first offset after `from` where a record plausibly starts.
    fn resync(&self, from: usize, strict: bool) -> Option<usize> {
        (from + 1..self.buf.len()).find(|&q| self.plausible(q, strict))
    }

    /// What resynchronising from `from` to `next` skips, for a damage report.
    fn skipped(&self, from: usize, next: Option<usize>) -> String {
        match next {
            Some(q) => format!("{} bytes skipped to the next record, at offset {q}", q - from),
            None => format!("no record follows: the remaining {} bytes are lost", self.buf.len() - from),
        }
    }

    /// Reads the top-level records from the first one to the footer or the end of the file.
    fn scan(&mut self) -> Result<End, McapIoError> {
        let buf = self.buf;
        let len = buf.len();
        let mut p = MAGIC.len();
        let mut readable = p;
        let mut in_summary = false;
        loop {
            if p >= len {
                return Ok(End { readable, finished: false });
            }
            let opcode = buf[p];
            if len - p < RECORD_HEADER {
                if is_opcode(opcode) && !self.ends_with_magic {
                    return Ok(End { readable, finished: false }); // a torn record header
                }
                self.damage(p, format!("the last {} bytes of the file are no record", len - p));
                return Ok(End { readable, finished: false });
            }
            if !is_opcode(opcode) {
                let next = self.resync(p, false);
                let why = format!("byte 0x{opcode:02x} starts no MCAP record; {}", self.skipped(p, next));
                self.damage(p, why);
                match next {
                    Some(q) => {
                        p = q;
                        continue;
                    }
                    None => return Ok(End { readable, finished: false }),
                }
            }
            let record_len = le_u64(buf, p + 1).unwrap_or(u64::MAX);
            let body_left = len - p - RECORD_HEADER;
            let Some(n) = usize::try_from(record_len).ok().filter(|&n| n <= body_left) else {
                // Past the end of the file: the torn end of a killed recording, or a damaged length.
                let torn = !self.ends_with_magic && (opcode != op::CHUNK || torn_chunk(&buf[p + RECORD_HEADER..], record_len));
                if torn && opcode == op::CHUNK {
                    return Ok(End { readable, finished: false });
                }
                // Only a whole record after it proves a torn-looking record damaged.
                let next = self.resync(p, torn);
                if torn && next.is_none() {
                    return Ok(End { readable, finished: false });
                }
                let why = format!("{} record length {record_len} runs past the end of the file ({body_left} bytes left); {}", op_name(opcode), self.skipped(p, next));
                self.damage(p, why);
                match next {
                    Some(q) => {
                        p = q;
                        continue;
                    }
                    None => return Ok(End { readable, finished: false }),
                }
            };
            let body = &buf[p + RECORD_HEADER..p + RECORD_HEADER + n];
            let end = p + RECORD_HEADER + n;
            let in_data = !in_summary;
            match opcode {
                op::FOOTER => return Ok(self.footer(p, body)),
                op::DATA_END if in_summary => self.damage(p, "a second data end record, skipped".into()),
                op::DATA_END => {
                    in_summary = true;
                    self.data_end = Some(end);
                    let mut f = Fields::new("data end", body);
                    match f.u32("data_section_crc").and_then(|crc| f.end().map(|()| crc)) {
                        Ok(0) => {}
                        Ok(saved) => {
                            let crc = crc32(&buf[..p]);
                            if crc != saved {
                                self.damage(p, format!("data section CRC mismatch: offsets 0 to {p} hash to 0x{crc:08x}, the data end record says 0x{saved:08x}"));
                            }
                        }
                        Err(why) => self.damage(p, why),
                    }
                }
                op::CHUNK if in_data => self.chunk(p, &buf[p..end], body)?,
                op::SCHEMA | op::CHANNEL | op::MESSAGE => self.record(p, opcode, body, in_summary)?,
                op::METADATA if in_data => match metadata(body) {
                    Ok((name, values)) => {
                        // Decoded strings take at most their encoded bytes (and a map's nodes).
                        self.hold(body.len() as u64, true, || format!("the metadata record at offset {p}"))?;
                        self.metadata.insert(name, values);
                    }
                    Err(why) => self.damage(p, why),
                },
                op::ATTACHMENT if in_data => {
                    if let Err(why) = attachment(body) {
                        self.damage(p, why);
                    }
                }
                op::CHUNK | op::METADATA | op::ATTACHMENT => {
                    self.damage(p, format!("a {} record after the data end record, skipped", op_name(opcode)));
                }
                // Header, indexes, statistics, summary offsets: nothing the session needs.
                _ => {}
            }
            readable = end;
            p = end;
        }
    }

    /// The footer at `p`: the summary's CRC and the closing magic.
    fn footer(&mut self, p: usize, body: &[u8]) -> End {
        let buf = self.buf;
        let end = p + RECORD_HEADER + body.len();
        let mut f = Fields::new("footer", body);
        let fields = (|| Ok::<_, String>((f.u64("summary_start")?, f.u64("summary_offset_start")?, f.u32("summary_crc")?, f.end()?)))();
        // Where the summary starts is not covered by any CRC when the summary's CRC is zero,
        // and a changed opcode could hide the data end record: check the layout too.
        if let Ok((start, offsets, _, ())) = fields {
            // The summary offsets, when named, start with a summary offset record inside the
            // summary (also uncovered by a zero CRC).
            let offsets_ok = offsets == 0 || usize::try_from(offsets).is_ok_and(|o| o >= start as usize && o < p && buf.get(o) == Some(&op::SUMMARY_OFFSET));
            let why = match self.data_end {
                None => Some("footer: no data end record before it".to_string()),
                Some(e) if start == 0 && e != p => Some(format!("footer: no summary (summary_start 0), yet {} bytes lie between the data end record and the footer", p - e)),
                Some(e) if start != 0 && start != e as u64 => Some(format!("footer: summary_start {start}, but the data end record ends at {e}")),
                Some(_) if !offsets_ok => Some(format!("footer: summary_offset_start {offsets} is no summary offset record between the summary's start and the footer")),
                Some(_) => None,
            };
            if let Some(why) = why {
                self.summary_ok = false;
                self.damage(p, why);
            }
        }
        match fields {
            Ok((_, _, 0, ())) => {}
            Ok((start, _, saved, ())) => {
                let first = if start == 0 { p as u64 } else { start };
                if first < MAGIC.len() as u64 || first > p as u64 {
                    self.summary_ok = false;
                    self.damage(p, format!("footer: summary_start {start} is outside the file before the footer"));
                } else {
                    // From the summary's start through the footer's summary_offset_start.
                    let crc = crc32(&buf[first as usize..p + RECORD_HEADER + 16]);
                    if crc != saved {
                        self.summary_ok = false;
                        self.damage(p, format!("summary CRC mismatch: offsets {first} to {} hash to 0x{crc:08x}, the footer says 0x{saved:08x}", p + RECORD_HEADER + 16));
                    }
                }
            }
            Err(why) => {
                self.summary_ok = false;
                self.damage(p, why);
            }
        }
        let rest = &buf[end..];
        if rest.len() >= MAGIC.len() && rest[..MAGIC.len()] == MAGIC[..] {
            if rest.len() > MAGIC.len() {
                self.damage(end + MAGIC.len(), format!("{} bytes after the closing magic", rest.len() - MAGIC.len()));
            }
            return End { readable: end + MAGIC.len(), finished: true };
        }
        if rest.len() < MAGIC.len() && MAGIC.starts_with(rest) {
            return End { readable: end, finished: false }; // torn in the closing magic
        }
        self.damage(end, "the footer is not followed by the closing magic".into());
        End { readable: end, finished: false }
    }

    /// A chunk record at `p`: checked whole, then its records used; a damaged chunk is skipped
    /// whole.
    fn chunk(&mut self, p: usize, record: &[u8], body: &[u8]) -> Result<(), McapIoError> {
        if let Ok(h) = chunk_header(body) {
            // A size past belief is damage (the chunk is skipped below), not a reason to refuse.
            if !h.compression.is_empty() && h.uncompressed_size <= believable_size(&h) {
                let size = h.uncompressed_size;
                self.hold(size, false, || format!("the {} chunk at offset {p} decompresses to {size} bytes", h.compression))?;
            }
        }
        let checked = chunk_header(body).and_then(|h| {
            let bytes = if h.compression.is_empty() { std::borrow::Cow::Borrowed(h.records) } else { decompress(record, &h)?.into() };
            if h.uncompressed_crc != 0 {
                let crc = crc32(&bytes);
                if crc != h.uncompressed_crc {
                    return Err(format!("chunk CRC mismatch: its records hash to 0x{crc:08x}, its header says 0x{:08x}; chunk skipped", h.uncompressed_crc));
                }
            }
            Ok(bytes)
        });
        let bytes = match checked {
            Ok(b) => b,
            Err(why) => {
                self.damage(p, why);
                return Ok(());
            }
        };
        match chunk_records(&bytes) {
            Ok(records) => {
                for (opcode, rec) in records {
                    self.record(p, opcode, rec, false)?;
                }
            }
            Err(why) => self.damage(p, format!("{why}; chunk skipped")),
        }
        Ok(())
    }

    /// A schema, channel or message record; `at` is its offset, or its chunk's.
    fn record(&mut self, at: usize, opcode: u8, body: &[u8], in_summary: bool) -> Result<(), McapIoError> {
        match opcode {
            op::SCHEMA => match schema(body) {
                Ok((id, def)) if in_summary => self.summary_schemas.push((at, id, def)),
                Ok((id, def)) => self.define_schema(at, id, def),
                Err(why) => self.damage(at, why),
            },
            op::CHANNEL => match channel(body) {
                Ok((id, def)) if in_summary => self.summary_channels.push((at, id, def)),
                Ok((id, def)) => self.define_channel(at, id, def)?,
                Err(why) => self.damage(at, why),
            },
            _ if in_summary => self.damage(at, "a message record after the data end record, skipped".into()),
            _ => {
                let mut f = Fields::new("message", body);
                let header = (|| Ok::<_, String>((f.u16("channel_id")?, f.u32("sequence")?, f.u64("log_time")?, f.u64("publish_time")?)))();
                match header {
                    Ok((channel, sequence, log_time, _)) => {
                        let data = f.rest();
                        match self.topic(channel)? {
                            Some(Some(k)) => self.message(at, k, sequence, log_time, data)?,
                            Some(None) => {} // not ours
                            None => {
                                let bytes = (std::mem::size_of::<Slot>() + data.len()) as u64;
                                self.hold(bytes, true, || format!("message {sequence} at offset {at}, waiting for its channel"))?;
                                self.slots.push(Slot::Pending { offset: at, channel, sequence, log_time, data: data.to_vec() });
                            }
                        }
                    }
                    Err(why) => self.damage(at, why),
                }
            }
        }
        Ok(())
    }

    fn message(&mut self, at: usize, k: usize, sequence: u32, log_time: u64, data: &[u8]) -> Result<(), McapIoError> {
        match decode(k, data) {
            Ok(m) => {
                self.hold(m.memory_bytes(), true, || format!("message {sequence} on {} in the record at offset {at}", CHANNELS[k].0))?;
                self.slots.push(Slot::Decoded(log_time, m));
            }
            Err(why) => self.damage(at, format!("message {sequence} on {}: {why}; message skipped", CHANNELS[k].0)),
        }
        Ok(())
    }

    fn define_schema(&mut self, at: usize, id: u16, def: (String, String)) {
        match self.schemas.get(&id) {
            Some(first) if *first != def => {
                let why = format!("schema {id} redefined as {:?} ({}), first defined as {:?} ({}); the first kept", def.0, def.1, first.0, first.1);
                self.damage(at, why);
            }
            Some(_) => {}
            None => {
                self.schemas.insert(id, def);
            }
        }
    }

    fn define_channel(&mut self, at: usize, id: u16, def: ChannelDef) -> Result<(), McapIoError> {
        match self.channels.get(&id) {
            Some(first) if *first != def => {
                let why = format!("channel {id} redefined as {:?} (schema {}), first defined as {:?} (schema {}); the first kept", def.topic, def.schema_id, first.topic, first.schema_id);
                self.damage(at, why);
            }
            Some(_) => {}
            None => {
                self.channels.insert(id, def);
                self.topic(id)?;
            }
        }
        Ok(())
    }

    /// Channel `id` checked against [`CHANNELS`]: `None` while it (or its schema) is unknown,
    /// `Some(None)` for a foreign topic, `Some(Some(k))` for ours. Ours with another schema
    /// is an error.
    fn topic(&mut self, id: u16) -> Result<Option<Option<usize>>, McapIoError> {
        if let Some(t) = self.topics.get(&id) {
            return Ok(Some(*t));
        }
        let Some(ch) = self.channels.get(&id) else { return Ok(None) };
        let Some(k) = CHANNELS.iter().position(|(t, _, _)| *t == ch.topic) else {
            self.topics.insert(id, None);
            return Ok(Some(None));
        };
        let name = if ch.schema_id == 0 {
            String::new()
        } else {
            match self.schemas.get(&ch.schema_id) {
                Some((name, _)) => name.clone(),
                None => return Ok(None),
            }
        };
        if name != CHANNELS[k].1 || ch.encoding != "json" {
            return Err(McapIoError::Schema { file: self.file.to_owned(), topic: ch.topic.clone(), found: format!("{name} ({})", ch.encoding), expected: CHANNELS[k].1.into() });
        }
        self.topics.insert(id, Some(k));
        Ok(Some(Some(k)))
    }

    /// Fills in from the summary what the data section lost, checks every channel, decodes
    /// the messages that waited for theirs, and reports those whose channel stayed unknown.
    fn finish(mut self, end: End) -> Result<Session, McapIoError> {
        if self.summary_ok {
            for (at, id, def) in std::mem::take(&mut self.summary_schemas) {
                self.define_schema(at, id, def);
            }
            for (at, id, def) in std::mem::take(&mut self.summary_channels) {
                self.define_channel(at, id, def)?;
            }
        }
        let ids: Vec<u16> = self.channels.keys().copied().collect();
        for id in ids {
            self.topic(id)?;
        }
        let mut lost: BTreeMap<u16, (usize, usize)> = BTreeMap::new();
        let mut messages = Vec::with_capacity(self.slots.len());
        for slot in std::mem::take(&mut self.slots) {
            match slot {
                Slot::Decoded(t, m) => messages.push((t, m)),
                Slot::Pending { offset, channel, sequence, log_time, data } => match self.topics.get(&channel).copied() {
                    Some(Some(k)) => match decode(k, &data) {
                        Ok(m) => {
                            self.hold(m.memory_bytes(), true, || format!("message {sequence} on {} in the record at offset {offset}", CHANNELS[k].0))?;
                            messages.push((log_time, m));
                        }
                        Err(why) => self.damage(offset, format!("message {sequence} on {}: {why}; message skipped", CHANNELS[k].0)),
                    },
                    Some(None) => {}
                    None => lost.entry(channel).or_insert((offset, 0)).1 += 1,
                },
            }
        }
        for (channel, (offset, n)) in lost {
            let why = match self.channels.get(&channel) {
                Some(ch) => format!("{n} messages on channel {channel} ({}) skipped: its schema {} is in no readable record", ch.topic, ch.schema_id),
                None => format!("{n} messages on channel {channel} skipped: the channel is defined in no readable record"),
            };
            self.damage(offset, why);
        }
        let recovery =
            Recovery { file_bytes: self.buf.len() as u64, readable_bytes: end.readable as u64, complete: end.finished && self.damaged.is_empty(), finished: end.finished, damaged: self.damaged };
        Ok(Session { messages, metadata: self.metadata, recovery })
    }
}

fn schema(body: &[u8]) -> Result<(u16, (String, String)), String> {
    let mut f = Fields::new("schema", body);
    let id = f.u16("id")?;
    let name = f.str("name")?.to_owned();
    let encoding = f.str("encoding")?.to_owned();
    let n = f.u32("data length")?;
    f.bytes(n.into(), "data")?;
    f.end()?;
    if id == 0 {
        return Err("schema record: id 0 is reserved".into());
    }
    Ok((id, (name, encoding)))
}

fn channel(body: &[u8]) -> Result<(u16, ChannelDef), String> {
    let mut f = Fields::new("channel", body);
    let id = f.u16("id")?;
    let schema_id = f.u16("schema_id")?;
    let topic = f.str("topic")?.to_owned();
    let encoding = f.str("message_encoding")?.to_owned();
    f.string_map("metadata")?;
    f.end()?;
    Ok((id, ChannelDef { topic, schema_id, encoding }))
}

fn metadata(body: &[u8]) -> Result<(String, BTreeMap<String, String>), String> {
    let mut f = Fields::new("metadata", body);
    let name = f.str("name")?.to_owned();
    let values = f.string_map("metadata")?;
    f.end()?;
    Ok((name, values))
}

/// Checks an attachment's structure and, when non-zero, its CRC.
fn attachment(body: &[u8]) -> Result<(), String> {
    let mut f = Fields::new("attachment", body);
    f.u64("log_time")?;
    f.u64("create_time")?;
    f.str("name")?;
    f.str("media_type")?;
    let n = f.u64("data length")?;
    f.bytes(n, "data")?;
    let covered = f.pos;
    let saved = f.u32("crc")?;
    f.end()?;
    let crc = crc32(&body[..covered]);
    if saved != 0 && crc != saved {
        return Err(format!("attachment CRC mismatch: it hashes to 0x{crc:08x}, its record says 0x{saved:08x}"));
    }
    Ok(())
}

/// Reads a session, checking it as it goes, and recovers what a killed recorder left behind.
///
/// Checked: every record's length against the bytes present (the file's, or its chunk's for a
/// record inside a chunk); every chunk's `uncompressed_crc` when it is non-zero; the data
/// section's CRC (data end record) and the summary's (footer) when non-zero; that a footer
/// follows a data end record where its `summary_start` says; attachment CRCs; the closing
/// magic; every message against its schema, and for raw chunks 1 to [`MAX_RAW_CHANNELS`]
/// channels, a finite positive sample rate, `frames * channels` samples, `frames` labels,
/// `channels` `mean_abs` values and `seq + frames` within `u64`. No length field is trusted
/// before it is checked against the bytes actually there.
///
/// What fails is listed in [`Recovery::damaged`] (by file offset) and skipped; reading goes on:
/// - A chunk that fails any check is skipped whole, also the records in it before the fault;
///   the chunks after it are read.
/// - Bytes that are no record, or a record whose length runs past the end of the file:
///   reading resumes at the next offset where a record plausibly starts (a spec opcode, a
///   length inside the file, room for the record's fixed fields, and a record or the end of
///   the file after it). Everything in between is lost. A length damaged to a smaller value
///   makes the record fail its own checks and the next one start inside it; both are reported.
/// - Schemas and channels defined in a skipped chunk are taken from the summary of a finished
///   file, so that later chunks' messages still decode. Without a summary (a killed recorder)
///   the messages on them are lost, reported once per channel.
/// - A record that runs past the end of the file with no whole record after it, or a chunk
///   whose header agrees with its length, is taken as the torn end of a killed recording:
///   truncation, not damage, unless the file ends with the closing magic. So damage to the
///   length of one of the last records of an unfinished file can pass as truncation (it loses
///   those records all the same).
///
/// Not detectable: byte changes in chunks written without a CRC, and, in an unfinished file (no
/// data end record, so no data section CRC), changes outside the chunks' records that keep the
/// structure valid (chunk times, message indexes, the header, metadata values). The recorder's
/// chunks all carry CRCs, so no recorded sample changes without a report.
///
/// Errors (no session at all): the file cannot be read, does not start with the MCAP magic, or
/// gives one of our topics another schema.
pub fn read_session(path: impl AsRef<Path>) -> Result<Session, McapIoError> {
    read_session_with(path, &ReadLimits::from_available_memory())
}

/// [`read_session`] within the given memory bound.
pub fn read_session_with(path: impl AsRef<Path>, limits: &ReadLimits) -> Result<Session, McapIoError> {
    let path = path.as_ref();
    let file = path.display().to_string();
    let io = |source| McapIoError::Io { file: file.clone(), source };
    let len = std::fs::metadata(path).map_err(io)?.len();
    if len > limits.max_bytes {
        let what = format!("the file itself is {len} bytes");
        return Err(McapIoError::TooLarge { file, needed: len, allowed: limits.max_bytes, what, basis: limits.basis.clone() });
    }
    // The magic first, then at most one byte past the bound: a device or FIFO (`/dev/zero`)
    // reports no size and would otherwise be read until memory runs out.
    let mut f = std::fs::File::open(path).map_err(io)?;
    let mut buf = Vec::new();
    (&mut f).take(MAGIC.len() as u64).read_to_end(&mut buf).map_err(io)?;
    if buf.len() < MAGIC.len() || buf[..] != MAGIC[..] {
        return Err(McapIoError::NotMcap { file });
    }
    f.take(limits.max_bytes.saturating_sub(MAGIC.len() as u64).saturating_add(1)).read_to_end(&mut buf).map_err(io)?;
    if buf.len() as u64 > limits.max_bytes {
        let what = format!("the file holds more than {} bytes", limits.max_bytes);
        return Err(McapIoError::TooLarge { file, needed: buf.len() as u64, allowed: limits.max_bytes, what, basis: limits.basis.clone() });
    }
    let ends_with_magic = buf.len() >= 2 * MAGIC.len() + RECORD_HEADER && buf[buf.len() - MAGIC.len()..] == MAGIC[..];
    let mut r = Reader {
        file: &file,
        buf: &buf,
        ends_with_magic,
        damaged: Vec::new(),
        schemas: BTreeMap::new(),
        channels: BTreeMap::new(),
        summary_schemas: Vec::new(),
        summary_channels: Vec::new(),
        summary_ok: true,
        data_end: None,
        topics: BTreeMap::new(),
        slots: Vec::new(),
        metadata: BTreeMap::new(),
        limits,
        held: buf.len() as u64,
    };
    let end = r.scan()?;
    r.finish(end)
}

/// The longest gap between two raw chunks that a replayed session may have, seconds.
pub const MAX_GAP_S: f64 = 86_400.0;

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
    /// The raw chunks of `session` (copied), checked for a consistent shape.
    pub fn new(session: &Session) -> Result<Self, ReplayError> {
        Self::from_chunks(session.raw().cloned().collect())
    }

    /// The raw chunks of `session`, moved out of it rather than copied (a long session is
    /// not held twice), checked for a consistent shape.
    pub fn from_session(session: Session) -> Result<Self, ReplayError> {
        let raw = session.messages.into_iter().filter_map(|(_, m)| if let SessionMessage::Raw(r) = m { Some(r) } else { None });
        Self::from_chunks(raw.collect())
    }

    fn from_chunks(chunks: Vec<RawChunkMsg>) -> Result<Self, ReplayError> {
        let first = chunks.first().ok_or(ReplayError::NoRaw)?;
        let (c, fs) = (first.channels, first.sample_rate_hz);
        let mut end: Option<u64> = None;
        for ch in &chunks {
            let bad = |reason: String| Err(ReplayError::Inconsistent { seq: ch.seq, reason });
            // A session built by hand has not been through read_session's checks.
            if let Err(reason) = check_raw(ch) {
                return bad(reason);
            }
            if ch.channels != c || ch.sample_rate_hz != fs {
                return bad(format!("{} channels at {} Hz, the first chunk has {c} at {fs}", ch.channels, ch.sample_rate_hz));
            }
            // A gap longer than a day is not a pause in a recording but a broken or crafted
            // sequence number; played, it would be reported as frames the observer lost.
            if let Some(e) = end.filter(|e| ch.seq > *e) {
                let gap_s = (ch.seq - e) as f64 / fs;
                if gap_s > MAX_GAP_S {
                    return bad(format!("{} frames ({:.1} days at {fs} Hz) missing after sample {e}: longer than any pause a recording has (at most a day)", ch.seq - e, gap_s / 86_400.0));
                }
            }
            end = Some(ch.seq + u64::from(ch.frames));
        }
        let info = StreamInfo { channels: c as usize, sample_rate_hz: fs, units: "mV".into() };
        Ok(ReplaySource { info, chunks, next: 0, offset: 0 })
    }

    /// Back to the first chunk, copying nothing (a looped replay, in a real-time stage).
    pub fn rewind(&mut self) {
        self.next = 0;
        self.offset = 0;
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
        // Recorded chunks without frames are skipped, not taken for the end of the stream.
        while self.chunks.get(self.next).is_some_and(|ch| ch.frames == 0) {
            self.next += 1;
        }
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
        let timestamp_ns = ch.timestamp_ns.saturating_add((self.offset as f64 * self.info.frame_period_ns()).round() as u64);
        self.offset += n;
        if self.offset == ch.frames as usize {
            self.next += 1;
            self.offset = 0;
        }
        Ok(Some(Chunk { frames: n, first_seq, timestamp_ns }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What replay, calibration and training compute from a raw chunk cannot overflow or read a
    /// label as something else: such chunks are refused, naming the field.
    #[test]
    fn a_raw_chunk_with_a_sample_past_the_f32_range_is_refused_naming_it() {
        let json = r#"{"timestamp_ns":0,"seq":0,"frames":2,"channels":2,"sample_rate_hz":2000.0,"data":[0.1,1e39,0.2,0.3],"labels":[-1,-1],"mean_abs":[0.1,0.1]}"#;
        let r: RawChunkMsg = serde_json::from_str(json).unwrap();
        assert_eq!(check_raw(&r), Err("sample 1 (frame 0, channel 1) is inf: not a finite number of mV".to_string()));
    }

    #[test]
    fn a_raw_chunk_whose_time_overflows_or_whose_labels_are_not_classes_is_refused() {
        let ok = RawChunkMsg { seq: 0, timestamp_ns: 0, sample_rate_hz: 2000.0, channels: 2, frames: 3, data: vec![0.0; 6], labels: vec![-1, 0, 255], mean_abs: vec![0.0; 2] };
        assert_eq!(check_raw(&ok), Ok(()));
        let late = RawChunkMsg { timestamp_ns: u64::MAX - 1000, ..ok.clone() };
        assert_eq!(check_raw(&late), Err(format!("timestamp_ns {} + 3 frames at 2000 Hz overflows", u64::MAX - 1000)));
        let slow = RawChunkMsg { sample_rate_hz: 1e-300, ..ok.clone() };
        assert!(check_raw(&slow).unwrap_err().starts_with("timestamp_ns 0 + 3 frames at 0.000"), "{:?}", check_raw(&slow));
        for (bad, at) in [(-2, 0), (256, 2)] {
            let mut l = ok.clone();
            l.labels[at] = bad;
            assert_eq!(check_raw(&l), Err(format!("label {bad} at frame {at} (-1 for none, or a class 0 to 255)")));
        }
    }

    /// A small file that decodes to much more (zstd makes a flat signal tiny) is refused past
    /// the bound, naming the file and where, not read until an allocation fails; within the
    /// bound the same file reads whole.
    #[test]
    fn a_read_that_would_hold_more_than_its_bound_is_refused_naming_where() {
        use crate::session_write::{write_session, WriteOptions};
        let p = std::env::temp_dir().join(format!("emg-io-read-limits-{}.mcap", std::process::id()));
        let frames = 2000 * 30;
        let info = StreamInfo { channels: 8, sample_rate_hz: 2000.0, units: "mV".into() };
        write_session(&p, &info, &vec![0.0; frames * 8], &vec![Some(3); frames], None, &WriteOptions::default()).unwrap();
        let file = std::fs::metadata(&p).unwrap().len();
        let whole = read_session_with(&p, &ReadLimits { max_bytes: u64::MAX, basis: "none".into() }).unwrap();
        assert_eq!(whole.raw().map(|r| r.frames as usize).sum::<usize>(), frames);
        let held: u64 = whole.messages.iter().map(|(_, m)| m.memory_bytes()).sum();
        assert!(held > 4 * file, "{held} bytes decoded from a {file}-byte file: the case this guards");
        let limits = |max_bytes| ReadLimits { max_bytes, basis: "the test's bound".into() };
        assert!(read_session_with(&p, &limits(file + held + (64 << 20))).is_ok(), "the file, its messages and one chunk fit");
        match read_session_with(&p, &limits(file + held / 2)) {
            Err(e @ McapIoError::TooLarge { .. }) => {
                let m = e.to_string();
                assert!(m.starts_with(&format!("{}: reading it would hold at least ", p.display())), "{m}");
                assert!(m.contains("at offset") && m.contains("the test's bound"), "{m}");
            }
            other => panic!("{other:?}"),
        }
        match read_session_with(&p, &limits(file - 1)) {
            Err(McapIoError::TooLarge { needed, what, .. }) => assert_eq!((needed, what), (file, format!("the file itself is {file} bytes"))),
            other => panic!("{other:?}"),
        }
        // The default bound is half of what the machine has available: this file fits.
        assert!(read_session(&p).is_ok());
        std::fs::remove_file(&p).unwrap();
    }

    #[test]
    fn crc32_is_the_mcap_one() {
        assert_eq!(crc32(b""), 0);
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        // Every length around the eight-byte steps, against the bitwise definition.
        let data: Vec<u8> = (0..100u32).map(|i| (i * 37 + 11) as u8).collect();
        for n in 0..data.len() {
            let mut c = !0u32;
            for &b in &data[..n] {
                c ^= u32::from(b);
                for _ in 0..8 {
                    c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
                }
            }
            assert_eq!(crc32(&data[..n]), !c, "{n} bytes");
        }
    }
}
