//! The recorder: chunks closed at least once a second, so a killed recorder loses about a second.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::time::{Duration, Instant};

use mcap::records::{MessageHeader, Metadata};
use serde::Serialize;

use super::error::McapIoError;
use super::schema::{EventMsg, FingersMsg, PredictionMsg, RawChunkMsg, VoteMsg, CHANNELS};
use crate::stream::{Chunk, Label, StreamInfo};

/// How often a chunk is closed at the latest: what a killed recorder loses.
const FLUSH_EVERY: Duration = Duration::from_secs(1);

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
