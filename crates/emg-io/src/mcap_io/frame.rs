//! MCAP's framing, taken on no trust: records, fields, chunk headers and their CRCs, decompression
//! within a bound.

use std::collections::BTreeMap;

use mcap::records::op;

/// Largest uncompressed chunk accepted (the recorder closes chunks at about 1 MiB; other MCAP
/// writers default to a few MiB): what a chunk's claimed size may make the reader allocate.
const MAX_CHUNK_BYTES: u64 = 64 << 20;
/// Largest compression ratio accepted for a chunk, so that a small file cannot claim gigabytes.
const MAX_CHUNK_RATIO: u64 = 1 << 16;
/// The bytes a file starts and ends with.
pub(super) const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
/// Opcode and length in front of every record.
pub(super) const RECORD_HEADER: usize = 9;

/// The spec's name of a record opcode.
pub(super) fn op_name(opcode: u8) -> &'static str {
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
pub(super) fn is_opcode(b: u8) -> bool {
    (op::HEADER..=op::DATA_END).contains(&b)
}

fn le_u32(buf: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(buf.get(at..at.checked_add(4)?)?.try_into().ok()?))
}

pub(super) fn le_u64(buf: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(buf.get(at..at.checked_add(8)?)?.try_into().ok()?))
}

/// The record at `p` if it is one: a spec opcode and a body that lies inside `buf`.
pub(super) fn framed(buf: &[u8], p: usize) -> Option<(u8, &[u8])> {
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

pub(super) fn crc32(bytes: &[u8]) -> u32 {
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
pub(super) struct Fields<'a> {
    pub(super) body: &'a [u8],
    pub(super) pos: usize,
    pub(super) record: &'static str,
}

impl<'a> Fields<'a> {
    pub(super) fn new(record: &'static str, body: &'a [u8]) -> Self {
        Fields { body, pos: 0, record }
    }

    pub(super) fn left(&self) -> usize {
        self.body.len() - self.pos
    }

    pub(super) fn bytes(&mut self, n: u64, field: &str) -> Result<&'a [u8], String> {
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

    pub(super) fn array<const N: usize>(&mut self, field: &str) -> Result<[u8; N], String> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.bytes(N as u64, field)?);
        Ok(a)
    }

    pub(super) fn u16(&mut self, field: &str) -> Result<u16, String> {
        self.array(field).map(u16::from_le_bytes)
    }

    pub(super) fn u32(&mut self, field: &str) -> Result<u32, String> {
        self.array(field).map(u32::from_le_bytes)
    }

    pub(super) fn u64(&mut self, field: &str) -> Result<u64, String> {
        self.array(field).map(u64::from_le_bytes)
    }

    pub(super) fn str(&mut self, field: &str) -> Result<&'a str, String> {
        let n = self.u32(field)?;
        let b = self.bytes(n.into(), field)?;
        std::str::from_utf8(b).map_err(|_| format!("{} record: {field} is not UTF-8", self.record))
    }

    pub(super) fn string_map(&mut self, field: &str) -> Result<BTreeMap<String, String>, String> {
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

    pub(super) fn rest(&mut self) -> &'a [u8] {
        let b = &self.body[self.pos..];
        self.pos = self.body.len();
        b
    }

    /// Fails if bytes are left over.
    pub(super) fn end(&self) -> Result<(), String> {
        match self.left() {
            0 => Ok(()),
            n => Err(format!("{} record: {n} bytes after its last field", self.record)),
        }
    }
}

/// The header of a chunk record.
pub(super) struct ChunkHeader<'a> {
    pub(super) uncompressed_size: u64,
    pub(super) uncompressed_crc: u32,
    pub(super) compression: &'a str,
    /// The compressed records.
    pub(super) records: &'a [u8],
}

pub(super) fn chunk_header(body: &[u8]) -> Result<ChunkHeader<'_>, String> {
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
pub(super) fn chunk_extent(avail: &[u8]) -> Option<Option<u64>> {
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
pub(super) fn torn_chunk(avail: &[u8], record_len: u64) -> bool {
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
pub(super) fn believable_size(h: &ChunkHeader<'_>) -> u64 {
    let compressed = h.records.len() as u64;
    MAX_CHUNK_BYTES.min(compressed.saturating_mul(MAX_CHUNK_RATIO).saturating_add(1 << 16))
}

/// A compressed chunk's records, decompressed by the `mcap` crate (which also checks the
/// chunk's CRC before handing out any record). `record` is the whole chunk record.
pub(super) fn decompress(record: &[u8], h: &ChunkHeader<'_>) -> Result<Vec<u8>, String> {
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
pub(super) fn chunk_records(bytes: &[u8]) -> Result<Vec<(u8, &[u8])>, String> {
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
