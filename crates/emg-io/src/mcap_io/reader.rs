//! The reader: every record and message checked, damage reported by offset and skipped.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;

use mcap::records::op;

use super::error::McapIoError;
use super::frame::{believable_size, chunk_extent, chunk_header, chunk_records, crc32, decompress, framed, is_opcode, le_u64, op_name, torn_chunk, Fields, MAGIC, RECORD_HEADER};
use super::schema::{decode, CHANNELS};
use super::session::{Damage, ReadLimits, Recovery, Session, SessionMessage};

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

    /// Records the damage at `p` (`why`, and what resynchronising to `next` skips); gives `next`,
    /// where reading goes on.
    fn damaged_to(&mut self, p: usize, next: Option<usize>, why: String) -> Option<usize> {
        let why = format!("{why}; {}", self.skipped(p, next));
        self.damage(p, why);
        next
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
                let Some(q) = self.damaged_to(p, next, format!("byte 0x{opcode:02x} starts no MCAP record")) else { return Ok(End { readable, finished: false }) };
                p = q;
                continue;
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
                let why = format!("{} record length {record_len} runs past the end of the file ({body_left} bytes left)", op_name(opcode));
                let Some(q) = self.damaged_to(p, next, why) else { return Ok(End { readable, finished: false }) };
                p = q;
                continue;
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
