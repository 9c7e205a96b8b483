//! A linear, offset-aware walk over the records of an MCAP file, with damage recovery.
//!
//! reachflow never trusts a summary section: bags from other writers may lack one, and channels
//! may appear only inside chunks. The walk visits every top-level record in file order, opens
//! chunks (zstd and uncompressed here, lz4 through the `mcap` crate's chunk reader), checks chunk
//! CRCs, and hands schemas, channels, messages and metadata to a visitor with the byte offset of
//! the top-level record they came from. Record bodies are parsed with `mcap::parse_record`, once
//! their length prefixes are checked against the body (so none becomes a huge allocation).
//! [`walk_parallel`] is the same walk with the next chunks decompressed ahead on the rayon pool
//! (a file's index: zstd was a serial tenth of a 120-frame run before any stage started).
//!
//! On damage the walk either stops with the offset ([`Mode::Fail`]) or ([`Mode::Recover`]) counts
//! the damaged record as lost and continues: a bad chunk is skipped whole (its CRC can't vouch for
//! any of it), a bad length is re-synchronised by searching forward for the next record that
//! parses, and a truncated tail is counted as lost (a chunk cut short is a lost chunk). Nothing here panics on any input.

use std::collections::HashMap;
use std::sync::Arc;

use mcap::records::Record;

/// The MCAP magic bytes at both ends of a file.
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

const OP_HEADER: u8 = 0x01;
const OP_FOOTER: u8 = 0x02;
const OP_SCHEMA: u8 = 0x03;
const OP_CHANNEL: u8 = 0x04;
const OP_MESSAGE: u8 = 0x05;
const OP_CHUNK: u8 = 0x06;
const OP_METADATA: u8 = 0x0C;
const OP_DATA_END: u8 = 0x0F;

/// What the walk does when it meets damage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Stop at the first damage with its offset.
    Fail,
    /// Skip damaged records, count them, go on.
    Recover,
}

/// A schema as the visitor sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct SchemaInfo {
    /// Schema name, e.g. `sensor_msgs/msg/Image`.
    pub name: String,
    /// Schema encoding, e.g. `ros2msg`.
    pub encoding: String,
}

/// A channel with its schema resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelInfo {
    /// Channel id in the file.
    pub id: u16,
    /// Topic name.
    pub topic: String,
    /// Message encoding, e.g. `cdr`.
    pub message_encoding: String,
    /// The schema, when the channel names one that was seen.
    pub schema: Option<Arc<SchemaInfo>>,
}

/// One message handed to the visitor.
pub struct MessageRef<'a> {
    /// Its channel.
    pub channel: &'a Arc<ChannelInfo>,
    /// Log time in ns.
    pub log_time: u64,
    /// Publish time in ns.
    pub publish_time: u64,
    /// The serialized payload.
    pub data: &'a [u8],
    /// Byte offset of the top-level record (the chunk, or the message itself).
    pub offset: u64,
    /// Position of this message in the walk (0, 1, 2, ...), stable across walks of one file.
    pub ordinal: u64,
}

/// What a visitor receives.
pub enum Event<'a> {
    /// A message on a known channel.
    Message(MessageRef<'a>),
    /// A metadata record.
    Metadata {
        /// Its name.
        name: &'a str,
        /// Its key–value pairs.
        entries: &'a std::collections::BTreeMap<String, String>,
        /// Byte offset of the record.
        offset: u64,
    },
}

/// One damaged place, with what was given up there in the unit that applies: the file's bytes
/// (`bytes`), or records (`records`) where the file's bytes were read but records in them were
/// not usable. Inside a chunk a record's bytes are the chunk's uncompressed ones, which are not
/// the file's, so they are counted in records.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Damage {
    /// Byte offset in the file.
    pub offset: u64,
    /// Bytes of the file given up at that place (0 where records are counted instead).
    pub bytes: u64,
    /// Records given up at that place whose bytes the walk read: a record inside a chunk that
    /// opened, or (for the ROS 2 reader) a message whose payload does not decode.
    pub records: u64,
    /// What was wrong.
    pub what: String,
}

/// What a walk read and what it had to give up.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct WalkReport {
    /// Messages handed to the visitor.
    pub messages: u64,
    /// Messages on channels never defined (skipped, counted).
    pub orphan_messages: u64,
    /// Damaged places, in file order.
    pub damage: Vec<Damage>,
    /// Message records inside chunks that opened, given up (they did not parse, or overran the
    /// chunk): messages lost, whose channel is not known.
    pub lost_message_records: u64,
    /// Offsets of the metadata records given up, in file order: what they held (a session's
    /// name, say) is missing, and a reader taking it from them can say so.
    pub lost_metadata: Vec<u64>,
    /// Chunks given up: ones that do not open (header, decompression, size or CRC), and ones
    /// whose record runs past the end of the file (cut short, or a damaged length).
    pub lost_chunks: u64,
    /// Whether the data section ended properly (DataEnd or Footer seen).
    pub complete: bool,
}

impl WalkReport {
    /// Bytes of the file given up in all.
    pub fn lost_bytes(&self) -> u64 {
        self.damage.iter().map(|d| d.bytes).sum()
    }

    /// Records given up in all whose bytes were read (see [`Damage::records`]).
    pub fn lost_records(&self) -> u64 {
        self.damage.iter().map(|d| d.records).sum()
    }
}

/// The walk stopped on damage (in [`Mode::Fail`]), or the visitor stopped it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum WalkError {
    /// Damage at `offset`.
    Corrupt {
        /// Byte offset in the file.
        offset: u64,
        /// What is wrong there.
        what: String,
    },
    /// The visitor returned an error.
    Visitor(String),
}

/// Walk `buf` (a whole MCAP file), calling `visit` for every message and metadata record.
pub fn walk(
    buf: &[u8],
    mode: Mode,
    visit: &mut dyn FnMut(Event<'_>) -> Result<(), String>,
) -> Result<WalkReport, WalkError> {
    walk_with(buf, mode, false, visit)
}

/// [`walk`], with the chunks ahead of the walk decompressed in parallel (on the rayon pool, a
/// few at a time): the same events in the same order, the same report and the same errors,
/// sooner on a large file. For a walk that nothing else overlaps, such as the index of a
/// single file; a walk that feeds other work as it goes (the frame stream), or one of several
/// files indexed at once, gains nothing from it.
pub fn walk_parallel(
    buf: &[u8],
    mode: Mode,
    visit: &mut dyn FnMut(Event<'_>) -> Result<(), String>,
) -> Result<WalkReport, WalkError> {
    walk_with(buf, mode, true, visit)
}

fn walk_with(
    buf: &[u8],
    mode: Mode,
    ahead: bool,
    visit: &mut dyn FnMut(Event<'_>) -> Result<(), String>,
) -> Result<WalkReport, WalkError> {
    let mut w = Walker {
        buf,
        mode,
        schemas: HashMap::new(),
        channels: HashMap::new(),
        report: WalkReport::default(),
        ordinal: 0,
        ahead: ahead.then(std::collections::VecDeque::new),
        spare: Vec::new(),
    };
    w.run(visit)?;
    Ok(w.report)
}

/// Chunks opened ahead at most at once, and the most bytes they may hold opened, by their
/// headers' uncompressed sizes (at least one chunk is always opened, whatever its size).
const AHEAD_CHUNKS: usize = 8;
const AHEAD_BYTES: u64 = 256 << 20;
/// The largest chunk buffer kept for reuse.
const SPARE_MAX_BYTES: usize = (AHEAD_BYTES as usize) / (AHEAD_CHUNKS + 1);

/// A chunk opened ahead of the walk: its record's offset and what [`chunk_records`] gave.
type Opened = (usize, Result<Vec<u8>, String>);

struct Walker<'b> {
    buf: &'b [u8],
    mode: Mode,
    schemas: HashMap<u16, Arc<SchemaInfo>>,
    channels: HashMap<u16, Arc<ChannelInfo>>,
    report: WalkReport,
    ordinal: u64,
    /// Chunks opened ahead, in file order (`None`: each chunk is opened when reached).
    ahead: Option<std::collections::VecDeque<Opened>>,
    /// Buffers of chunks already walked, for the next chunks' bytes: fresh buffers cost a page
    /// fault per 4 KiB written, which made the parallel walk slower than the plain one.
    spare: Vec<Vec<u8>>,
}

/// A problem inside one record: the record is lost but framing is intact.
struct RecordProblem(String);

fn op_name(op: u8) -> &'static str {
    match op {
        OP_HEADER => "header",
        OP_FOOTER => "footer",
        OP_SCHEMA => "schema",
        OP_CHANNEL => "channel",
        OP_MESSAGE => "message",
        OP_CHUNK => "chunk",
        0x07 => "message index",
        0x08 => "chunk index",
        0x09 => "attachment",
        0x0A => "attachment index",
        0x0B => "statistics",
        OP_METADATA => "metadata",
        0x0D => "metadata index",
        0x0E => "summary offset",
        OP_DATA_END => "data end",
        _ => "unknown",
    }
}

fn read_u64(buf: &[u8], at: usize) -> Option<u64> {
    let b = buf.get(at..at.checked_add(8)?)?;
    Some(u64::from_le_bytes(b.try_into().ok()?))
}

/// The log times a chunk's header gives for its messages (its first two fields), as text, from
/// the start of its body; `None` when the body is too short to hold them.
fn chunk_span(body: &[u8]) -> Option<String> {
    let secs = |ns: u64| format!("{}.{:09} s", ns / 1_000_000_000, ns % 1_000_000_000);
    let (start, end) = (read_u64(body, 0)?, read_u64(body, 8)?);
    Some(format!(
        "logged {} to {} by its header",
        secs(start),
        secs(end)
    ))
}

impl<'b> Walker<'b> {
    /// The file's `bytes` at `offset` given up.
    fn damage(&mut self, offset: usize, bytes: usize, what: String) -> Result<(), WalkError> {
        self.give_up(Damage {
            offset: offset as u64,
            bytes: bytes as u64,
            records: 0,
            what,
        })
    }

    /// One record (opcode `op`) inside the chunk at `offset` given up, the chunk read.
    fn lost_record(&mut self, offset: usize, op: u8, what: String) -> Result<(), WalkError> {
        self.give_up(Damage {
            offset: offset as u64,
            bytes: 0,
            records: 1,
            what,
        })?;
        if op == OP_MESSAGE {
            self.report.lost_message_records += 1;
        }
        Ok(())
    }

    /// Stop on `d` ([`Mode::Fail`]), or count it and go on.
    fn give_up(&mut self, d: Damage) -> Result<(), WalkError> {
        match self.mode {
            Mode::Fail => Err(WalkError::Corrupt {
                offset: d.offset,
                what: d.what,
            }),
            Mode::Recover => {
                self.report.damage.push(d);
                Ok(())
            }
        }
    }

    fn run(
        &mut self,
        visit: &mut dyn FnMut(Event<'_>) -> Result<(), String>,
    ) -> Result<(), WalkError> {
        let buf = self.buf;
        if buf.len() < MAGIC.len() || &buf[..MAGIC.len()] != MAGIC {
            let looks_like_header = buf.get(8) == Some(&OP_HEADER);
            if self.mode == Mode::Fail || !looks_like_header {
                return Err(WalkError::Corrupt {
                    offset: 0,
                    what: "not an MCAP file: the magic bytes \\x89MCAP0\\r\\n are missing".into(),
                });
            }
            self.damage(0, 8, "bad magic bytes".into())?;
        }
        let mut pos = MAGIC.len();
        loop {
            let remaining = buf.len() - pos;
            if remaining == 0 {
                return self.damage(
                    pos,
                    0,
                    format!("file ends at byte {pos} without a footer (truncated?)"),
                );
            }
            if remaining < 9 {
                return self.damage(
                    pos,
                    remaining,
                    format!("file ends inside a record header at byte {pos} (truncated?)"),
                );
            }
            let op = buf[pos];
            let len = read_u64(buf, pos + 1).unwrap_or(u64::MAX);
            let body_start = pos + 9;
            let avail = (buf.len() - body_start) as u64;
            if len > avail {
                let mut what = format!(
                    "{} record at byte {pos} declares {len} bytes but only {avail} remain (truncated or corrupt length)",
                    op_name(op)
                );
                if op == OP_METADATA {
                    self.report.lost_metadata.push(pos as u64);
                }
                if op == OP_CHUNK {
                    // The chunk is given up whole, like one that does not open: count it, and
                    // say which messages went with it as far as its header still tells.
                    self.report.lost_chunks += 1;
                    if let Some(span) = chunk_span(&buf[body_start..]) {
                        what.push_str(&format!("; its messages, {span}, are lost"));
                    }
                }
                if self.mode == Mode::Fail {
                    return self.damage(pos, 0, what);
                }
                match self.resync(pos + 1) {
                    Some(next) => {
                        self.damage(pos, next - pos, what)?;
                        pos = next;
                        continue;
                    }
                    None => return self.damage(pos, buf.len() - pos, what),
                }
            }
            let body = &buf[body_start..body_start + len as usize];
            let next = body_start + len as usize;
            match op {
                OP_FOOTER | OP_DATA_END => {
                    self.report.complete = true;
                    return Ok(());
                }
                OP_SCHEMA | OP_CHANNEL | OP_MESSAGE | OP_METADATA => {
                    if let Err(RecordProblem(what)) = self.record(op, body, pos, visit)? {
                        if op == OP_METADATA {
                            self.report.lost_metadata.push(pos as u64);
                        }
                        self.damage(pos, next - pos, what)?;
                    }
                }
                OP_CHUNK => {
                    if let Err(RecordProblem(what)) = self.chunk(body, pos, visit)? {
                        self.report.lost_chunks += 1;
                        self.damage(pos, next - pos, what)?;
                    }
                }
                OP_HEADER | 0x07..=0x0B | 0x0D | 0x0E => {}
                _ if op >= 0x80 => {} // user-defined records: skipped per the spec
                other => {
                    let what = format!("unknown record opcode 0x{other:02x} at byte {pos}");
                    if self.mode == Mode::Fail {
                        return self.damage(pos, 0, what);
                    }
                    match self.resync(pos + 1) {
                        Some(n) => {
                            self.damage(pos, n - pos, what)?;
                            pos = n;
                            continue;
                        }
                        None => return self.damage(pos, buf.len() - pos, what),
                    }
                }
            }
            pos = next;
        }
    }

    /// Find the next offset after `from` where a chunk, message, data-end or footer record starts
    /// and parses, for recovery after a damaged length field.
    fn resync(&self, from: usize) -> Option<usize> {
        let buf = self.buf;
        let mut at = from;
        while at + 9 <= buf.len() {
            let op = buf[at];
            if matches!(op, OP_CHUNK | OP_MESSAGE | OP_DATA_END | OP_FOOTER) {
                let len = read_u64(buf, at + 1)?;
                let avail = (buf.len() - at - 9) as u64;
                if len <= avail {
                    let body = &buf[at + 9..at + 9 + len as usize];
                    let next = at + 9 + len as usize;
                    // The record after a candidate must start plausibly too (or be the end).
                    let next_ok = next == buf.len()
                        || (next + 9 <= buf.len()
                            && matches!(buf[next], OP_FOOTER..=OP_DATA_END)
                            && read_u64(buf, next + 1)
                                .is_some_and(|l| l <= (buf.len() - next - 9) as u64));
                    let ok = match op {
                        OP_CHUNK => next_ok && chunk_records(body, Vec::new()).is_ok(),
                        OP_MESSAGE => {
                            next_ok
                                && match parse_record(op, body) {
                                    Ok(Record::Message { header, .. }) => {
                                        len >= 22 && self.channels.contains_key(&header.channel_id)
                                    }
                                    _ => false,
                                }
                        }
                        OP_DATA_END => len == 4 && next_ok && next < buf.len(),
                        // A footer is 20 bytes and only the end magic follows it.
                        _ => len == 20 && next + MAGIC.len() == buf.len() && &buf[next..] == MAGIC,
                    };
                    if ok {
                        return Some(at);
                    }
                }
            }
            at += 1;
        }
        None
    }

    fn record(
        &mut self,
        op: u8,
        body: &[u8],
        offset: usize,
        visit: &mut dyn FnMut(Event<'_>) -> Result<(), String>,
    ) -> Result<Result<(), RecordProblem>, WalkError> {
        let rec = match parse_record(op, body) {
            Ok(r) => r,
            Err(e) => {
                return Ok(Err(RecordProblem(format!(
                    "{} record at byte {offset} does not parse: {e}",
                    op_name(op)
                ))));
            }
        };
        self.apply(rec, offset, visit)
    }

    /// The chunk record at `offset` (body `body`) opened: taken from the chunks opened ahead
    /// when walking in parallel, else opened now.
    fn open_chunk(&mut self, body: &[u8], offset: usize) -> Result<Vec<u8>, String> {
        let buf = self.buf;
        let Some(ahead) = self.ahead.as_mut() else {
            return chunk_records(body, self.spare.pop().unwrap_or_default());
        };
        if ahead.front().is_none_or(|(at, _)| *at != offset) {
            // Open the next chunks from here on, as far as their framing is sound: the records
            // (chunks, message indexes, ...) that follow each other by their lengths, up to the
            // first that does not fit in the file, or the data's end. A chunk is the same bytes
            // whether it is opened here or when the walk reaches it, so nothing changes but when.
            ahead.clear();
            let mut found: Vec<(usize, &[u8])> = Vec::new();
            let (mut pos, mut bytes) = (offset, 0u64);
            while found.len() < AHEAD_CHUNKS && pos + 9 <= buf.len() {
                let op = buf[pos];
                let Some(len) =
                    read_u64(buf, pos + 1).filter(|&l| l <= (buf.len() - pos - 9) as u64)
                else {
                    break;
                };
                let len = len as usize;
                if matches!(op, OP_FOOTER | OP_DATA_END) {
                    break;
                }
                if op == OP_CHUNK {
                    let body = &buf[pos + 9..pos + 9 + len];
                    // The header's uncompressed size follows the start and end times.
                    let opened = read_u64(body, 16).unwrap_or(0).max(len as u64);
                    if !found.is_empty() && bytes.saturating_add(opened) > AHEAD_BYTES {
                        break;
                    }
                    bytes = bytes.saturating_add(opened);
                    found.push((pos, body));
                }
                pos += 9 + len;
            }
            use rayon::prelude::*;
            let buffers: Vec<Vec<u8>> = (0..found.len())
                .map(|_| self.spare.pop().unwrap_or_default())
                .collect();
            let opened: Vec<Opened> = found
                .into_par_iter()
                .zip(buffers)
                .map(|((at, body), buf)| (at, chunk_records(body, buf)))
                .collect();
            ahead.extend(opened);
        }
        match ahead.pop_front() {
            Some((at, opened)) if at == offset => opened,
            _ => chunk_records(body, self.spare.pop().unwrap_or_default()),
        }
    }

    fn chunk(
        &mut self,
        body: &[u8],
        offset: usize,
        visit: &mut dyn FnMut(Event<'_>) -> Result<(), String>,
    ) -> Result<Result<(), RecordProblem>, WalkError> {
        let plain = match self.open_chunk(body, offset) {
            Ok(data) => data,
            Err(e) => return Ok(Err(RecordProblem(format!("chunk: {e}")))),
        };
        let (records, problems) = split_records(&plain);
        if let Some((_, what)) = problems.first()
            && self.mode == Mode::Fail
        {
            return Ok(Err(RecordProblem(format!("chunk: {what}"))));
        }
        for rec in records {
            if let Err(p) = self.apply(rec, offset, visit)? {
                return Ok(Err(p));
            }
        }
        // Damaged records inside a sound chunk cost only themselves (and what follows an
        // overrun); the chunk's other records have been handed out.
        for (op, what) in problems {
            let what = format!("chunk at byte {offset}: {what}; its other records were kept");
            self.lost_record(offset, op, what)?;
        }
        // Kept for the next chunks only up to a size, so that the buffers kept stay within
        // about `AHEAD_BYTES` whatever the chunks' sizes.
        if self.spare.len() <= AHEAD_CHUNKS && plain.capacity() <= SPARE_MAX_BYTES {
            self.spare.push(plain);
        }
        Ok(Ok(()))
    }

    fn apply(
        &mut self,
        rec: Record<'_>,
        offset: usize,
        visit: &mut dyn FnMut(Event<'_>) -> Result<(), String>,
    ) -> Result<Result<(), RecordProblem>, WalkError> {
        match rec {
            Record::Schema { header, .. } => {
                if header.id == 0 {
                    return Ok(Err(RecordProblem(format!(
                        "schema at byte {offset} has the reserved id 0"
                    ))));
                }
                self.schemas.insert(
                    header.id,
                    Arc::new(SchemaInfo {
                        name: header.name,
                        encoding: header.encoding,
                    }),
                );
            }
            Record::Channel(c) => {
                let schema = self.schemas.get(&c.schema_id).cloned();
                self.channels.insert(
                    c.id,
                    Arc::new(ChannelInfo {
                        id: c.id,
                        topic: c.topic,
                        message_encoding: c.message_encoding,
                        schema,
                    }),
                );
            }
            Record::Message { header, data } => match self.channels.get(&header.channel_id) {
                Some(ch) => {
                    let ch = ch.clone();
                    let ordinal = self.ordinal;
                    self.ordinal += 1;
                    self.report.messages += 1;
                    visit(Event::Message(MessageRef {
                        channel: &ch,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data: data.as_ref(),
                        offset: offset as u64,
                        ordinal,
                    }))
                    .map_err(WalkError::Visitor)?;
                }
                None => self.report.orphan_messages += 1,
            },
            Record::Metadata(m) => {
                visit(Event::Metadata {
                    name: &m.name,
                    entries: &m.metadata,
                    offset: offset as u64,
                })
                .map_err(WalkError::Visitor)?;
            }
            _ => {}
        }
        Ok(Ok(()))
    }
}

/// `mcap::parse_record`, after a check that every length inside the body fits in it: the
/// `mcap` crate reserves what a string's or map's length prefix declares before reading it, so
/// one flipped length byte in a metadata record became a 4 GiB allocation (found by
/// examples/fuzz.rs).
fn parse_record(op: u8, body: &[u8]) -> Result<Record<'_>, String> {
    lengths_fit(op, body)?;
    mcap::parse_record(op, body).map_err(|e| e.to_string())
}

/// Whether the length-prefixed fields of an `op` record (the MCAP spec's layouts) fit in `body`.
fn lengths_fit(op: u8, body: &[u8]) -> Result<(), String> {
    /// A cursor over a record body that checks lengths as it skips.
    struct C<'a>(&'a [u8], usize);
    impl C<'_> {
        fn skip(&mut self, n: u64, what: &str) -> Result<(), String> {
            let left = (self.0.len() - self.1) as u64;
            if n > left {
                return Err(format!(
                    "{what} of {n} bytes at record byte {} runs past the record's end ({left} bytes left)",
                    self.1
                ));
            }
            self.1 += n as usize;
            Ok(())
        }
        fn uint(&mut self, width: usize, what: &str) -> Result<u64, String> {
            let b = self
                .0
                .get(self.1..self.1 + width)
                .ok_or_else(|| format!("{what} is cut off"))?;
            self.1 += width;
            let mut v = [0u8; 8];
            v[..width].copy_from_slice(b);
            Ok(u64::from_le_bytes(v))
        }
        fn string(&mut self, what: &str) -> Result<(), String> {
            let n = self.uint(4, what)?;
            self.skip(n, what)
        }
        fn bytes64(&mut self, what: &str) -> Result<(), String> {
            let n = self.uint(8, what)?;
            self.skip(n, what)
        }
        /// A map or array: its byte length, then entries checked by `entry` within it.
        fn within(
            &mut self,
            what: &str,
            entry: impl Fn(&mut C<'_>) -> Result<(), String>,
        ) -> Result<(), String> {
            let n = self.uint(4, what)?;
            let start = self.1;
            self.skip(n, what)?;
            let mut inner = C(&self.0[start..start + n as usize], 0);
            while inner.1 < inner.0.len() {
                entry(&mut inner)?;
            }
            Ok(())
        }
    }
    let mut c = C(body, 0);
    let str_map = |c: &mut C<'_>| {
        c.string("a metadata key")?;
        c.string("a metadata value")
    };
    match op {
        0x01 => {
            c.string("the profile")?;
            c.string("the library")
        }
        0x03 => {
            c.skip(2, "the schema id")?;
            c.string("the schema name")?;
            c.string("the schema encoding")?;
            c.string("the schema data")
        }
        0x04 => {
            c.skip(4, "the channel and schema ids")?;
            c.string("the topic")?;
            c.string("the message encoding")?;
            c.within("the channel metadata", str_map)
        }
        0x06 => {
            c.skip(28, "the chunk's times, size and CRC")?;
            c.string("the compression")?;
            c.bytes64("the chunk's records")
        }
        0x07 => {
            c.skip(2, "the channel id")?;
            c.within("the message index", |c| c.skip(16, "an index entry"))
        }
        0x08 => {
            c.skip(32, "the chunk index's times and place")?;
            c.within("the message index offsets", |c| c.skip(10, "an offset"))?;
            c.skip(8, "the message index length")?;
            c.string("the compression")
        }
        0x09 => {
            c.skip(16, "the attachment's times")?;
            c.string("the attachment name")?;
            c.string("the media type")?;
            c.bytes64("the attachment data")
        }
        0x0A => {
            c.skip(40, "the attachment index's place, times and size")?;
            c.string("the attachment name")?;
            c.string("the media type")
        }
        0x0B => {
            c.skip(42, "the statistics' counts and times")?;
            c.within("the channel message counts", |c| c.skip(10, "a count"))
        }
        0x0C => {
            c.string("the metadata name")?;
            c.within("the metadata", str_map)
        }
        0x0D => {
            c.skip(16, "the metadata index's place")?;
            c.string("the metadata name")
        }
        _ => Ok(()),
    }
}

/// The largest uncompressed chunk a header may claim (1 GiB).
const MAX_CHUNK: u64 = 1 << 30;

/// Open a chunk record body: check its header, decompress (into `buf`'s memory, whatever it
/// holds) and check the CRC.
fn chunk_records(body: &[u8], mut buf: Vec<u8>) -> Result<Vec<u8>, String> {
    let (header, data) = match parse_record(OP_CHUNK, body) {
        Ok(Record::Chunk { header, data }) => (header, data),
        Ok(_) => return Err("not a chunk".into()),
        Err(e) => return Err(format!("header does not parse: {e}")),
    };
    // Writers chunk at a few MiB; a header claiming more than MAX_CHUNK is damage, and no
    // buffer is sized from it.
    if header.uncompressed_size > MAX_CHUNK {
        return Err(format!(
            "implausible uncompressed size {} (more than {} MiB)",
            header.uncompressed_size,
            MAX_CHUNK >> 20
        ));
    }
    let plain: Vec<u8> = match header.compression.as_str() {
        "" => {
            buf.clear();
            buf.extend_from_slice(&data);
            buf
        }
        "zstd" => {
            // Check the size the zstd frame itself declares before allocating what the chunk
            // header claims: a flipped bit there must not become a 4 GiB allocation.
            let sized = match zstd::zstd_safe::get_frame_content_size(&data) {
                Ok(Some(n)) if n != header.uncompressed_size => {
                    return Err(format!(
                        "header says {} uncompressed bytes, the zstd frame says {n}",
                        header.uncompressed_size
                    ));
                }
                Ok(Some(_)) => true,
                Ok(None) if header.uncompressed_size > (1 << 30) => {
                    return Err(format!(
                        "implausible uncompressed size {} for a zstd frame without a size",
                        header.uncompressed_size
                    ));
                }
                Ok(None) => false,
                Err(_) => return Err("zstd: not a zstd frame".into()),
            };
            let n = header.uncompressed_size as usize;
            // One frame, of the header's size, into a buffer that already holds that much: its
            // memory is written already, so it costs no page faults. Anything else (a frame
            // without its size, several frames, a buffer too small) takes zstd's own
            // allocation, which reserves without touching (a wrong size in the header costs
            // only the pages zstd writes), fails cleanly, and keeps zstd's messages.
            let one_frame =
                zstd::zstd_safe::find_frame_compressed_size(&data).is_ok_and(|c| c == data.len());
            if !(sized && one_frame && n <= buf.capacity()) {
                return finish_chunk(
                    &header,
                    zstd::bulk::decompress(&data, n).map_err(|e| format!("zstd: {e}"))?,
                );
            }
            // Only bytes beyond the buffer's length are zeroed; zstd writes the first `got`,
            // and the rest (an earlier chunk's) is cut off.
            buf.resize(n, 0);
            let got = zstd::bulk::Decompressor::new()
                .and_then(|mut d| d.decompress_to_buffer(&data, &mut buf[..]))
                .map_err(|e| format!("zstd: {e}"))?;
            buf.truncate(got);
            buf
        }
        "lz4" => {
            // Decompressed here, not by the `mcap` crate's chunk reader: that one sizes its
            // buffer from each record's declared length, so one flipped length byte became an
            // allocation of exabytes (found by examples/fuzz.rs). At most the header's size
            // plus one byte is read, so a chunk that inflates past its header fails its check.
            use std::io::Read;
            let mut out = Vec::new();
            lz4::Decoder::new(&data[..])
                .and_then(|d| d.take(header.uncompressed_size + 1).read_to_end(&mut out))
                .map_err(|e| format!("lz4: {e}"))?;
            out
        }
        other => {
            return Err(format!(
                "compression `{other}` is not one reachflow reads (zstd, lz4 or none)"
            ));
        }
    };
    finish_chunk(&header, plain)
}

/// A chunk's decompressed bytes checked against its header's size and CRC.
fn finish_chunk(header: &mcap::records::ChunkHeader, plain: Vec<u8>) -> Result<Vec<u8>, String> {
    if plain.len() as u64 != header.uncompressed_size {
        return Err(format!(
            "decompressed to {} bytes, header says {}",
            plain.len(),
            header.uncompressed_size
        ));
    }
    if header.uncompressed_crc != 0 {
        let crc = crc32fast::hash(&plain);
        if crc != header.uncompressed_crc {
            return Err(format!(
                "CRC mismatch (stored {:08x}, computed {crc:08x})",
                header.uncompressed_crc
            ));
        }
    }
    Ok(plain)
}

/// Split decompressed chunk bytes into records, borrowing from `plain`. A record that does not
/// parse is left out and the split goes on (its length framed it, and the chunk's CRC held); a
/// record that overruns the chunk ends the split. Either way the records before stay, and each
/// problem comes back as the opcode of the one record given up, and what was wrong.
fn split_records(plain: &[u8]) -> (Vec<Record<'_>>, Vec<(u8, String)>) {
    let mut out = Vec::new();
    let mut problems = Vec::new();
    let mut pos = 0usize;
    while pos < plain.len() {
        let op = plain[pos];
        let Some(len) = read_u64(plain, pos + 1) else {
            let what = format!("record header cut short at chunk byte {pos}");
            problems.push((op, what));
            break;
        };
        let start = pos + 9;
        if len > (plain.len() - start) as u64 {
            let what = format!(
                "inner {} record at chunk byte {pos} overruns the chunk",
                op_name(op)
            );
            problems.push((op, what));
            break;
        }
        let body = &plain[start..start + len as usize];
        if matches!(op, OP_SCHEMA | OP_CHANNEL | OP_MESSAGE) {
            match parse_record(op, body) {
                Ok(rec) => out.push(rec),
                Err(e) => problems.push((
                    op,
                    format!(
                        "inner {} record at chunk byte {pos} does not parse: {e}",
                        op_name(op)
                    ),
                )),
            }
        }
        pos = start + len as usize;
    }
    (out, problems)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A chunk record body by the MCAP spec: start and end times, the uncompressed size and
    /// CRC, the compression's name, then the (compressed) records.
    fn chunk_body(compression: &str, size: u64, records: &[u8]) -> Vec<u8> {
        let mut b = Vec::new();
        b.extend(0u64.to_le_bytes());
        b.extend(0u64.to_le_bytes());
        b.extend(size.to_le_bytes());
        b.extend(0u32.to_le_bytes()); // no CRC
        b.extend((compression.len() as u32).to_le_bytes());
        b.extend(compression.as_bytes());
        b.extend((records.len() as u64).to_le_bytes());
        b.extend(records);
        b
    }

    fn plain(opened: Result<Vec<u8>, String>) -> Result<Vec<u8>, String> {
        opened
    }

    fn record(op: u8, body: &[u8]) -> Vec<u8> {
        let mut r = vec![op];
        r.extend((body.len() as u64).to_le_bytes());
        r.extend(body);
        r
    }

    fn string(s: &str) -> Vec<u8> {
        let mut b = (s.len() as u32).to_le_bytes().to_vec();
        b.extend(s.as_bytes());
        b
    }

    fn message(seq: u32, data: &[u8]) -> Vec<u8> {
        let mut b = 1u16.to_le_bytes().to_vec();
        b.extend(seq.to_le_bytes());
        b.extend((seq as u64).to_le_bytes());
        b.extend((seq as u64).to_le_bytes());
        b.extend(data);
        record(OP_MESSAGE, &b)
    }

    #[test]
    fn a_length_prefix_past_its_record_is_damage_not_an_allocation() {
        // A metadata record whose name claims 4 GiB, and one whose map claims more than is left.
        let mut huge_name = u32::MAX.to_le_bytes().to_vec();
        huge_name.extend(b"session");
        let e = parse_record(OP_METADATA, &huge_name).unwrap_err();
        assert!(e.contains("the metadata name of 4294967295 bytes"), "{e}");
        let mut body = 7u32.to_le_bytes().to_vec();
        body.extend(b"session");
        body.extend(100u32.to_le_bytes());
        body.extend(4u32.to_le_bytes());
        body.extend(b"name");
        let e = parse_record(OP_METADATA, &body).unwrap_err();
        assert!(e.contains("the metadata of 100 bytes"), "{e}");
        // An entry inside the map that claims more than the map holds.
        let mut body = 7u32.to_le_bytes().to_vec();
        body.extend(b"session");
        body.extend(8u32.to_le_bytes());
        body.extend(0xffff_fff0u32.to_le_bytes());
        body.extend(b"name");
        let e = parse_record(OP_METADATA, &body).unwrap_err();
        assert!(e.contains("a metadata key of 4294967280 bytes"), "{e}");
        // A well-formed one parses.
        let mut body = 7u32.to_le_bytes().to_vec();
        body.extend(b"session");
        body.extend(17u32.to_le_bytes());
        body.extend(4u32.to_le_bytes());
        body.extend(b"name");
        body.extend(5u32.to_le_bytes());
        body.extend(b"north");
        assert!(matches!(
            parse_record(OP_METADATA, &body),
            Ok(Record::Metadata(_))
        ));
    }

    #[test]
    fn a_record_that_does_not_parse_costs_only_itself_not_its_chunk() {
        let mut schema = 1u16.to_le_bytes().to_vec();
        schema.extend(string("s"));
        schema.extend(string("ros2msg"));
        schema.extend(0u32.to_le_bytes());
        let mut channel = 1u16.to_le_bytes().to_vec();
        channel.extend(1u16.to_le_bytes());
        channel.extend(string("/t"));
        channel.extend(string("cdr"));
        channel.extend(0u32.to_le_bytes());
        let mut records = record(OP_SCHEMA, &schema);
        records.extend(record(OP_CHANNEL, &channel));
        records.extend(message(1, b"one"));
        records.extend(record(OP_MESSAGE, &[0; 10])); // too short for a message header
        records.extend(message(3, b"three"));
        let mut file = MAGIC.to_vec();
        file.extend(record(OP_HEADER, &[string(""), string("")].concat()));
        let chunk_at = file.len();
        file.extend(record(
            OP_CHUNK,
            &chunk_body("", records.len() as u64, &records),
        ));
        file.extend(record(OP_DATA_END, &0u32.to_le_bytes()));
        for parallel in [false, true] {
            let mut got = Vec::new();
            let report = walk_with(&file, Mode::Recover, parallel, &mut |e| {
                if let Event::Message(m) = e {
                    got.push(m.data.to_vec());
                }
                Ok(())
            })
            .unwrap();
            assert_eq!(got, [b"one".to_vec(), b"three".to_vec()]);
            assert_eq!(report.lost_chunks, 0);
            assert_eq!(report.damage.len(), 1, "{:?}", report.damage);
            assert_eq!(report.damage[0].offset, chunk_at as u64);
            // One message record given up, counted as one; its 19 bytes were the chunk's.
            assert_eq!((report.damage[0].records, report.damage[0].bytes), (1, 0));
            assert_eq!(report.lost_message_records, 1);
            assert!(report.damage[0].what.contains("does not parse"));
            let e = walk_with(&file, Mode::Fail, parallel, &mut |_| Ok(())).unwrap_err();
            assert!(matches!(e, WalkError::Corrupt { offset, .. } if offset == chunk_at as u64));
        }
    }

    #[test]
    fn a_reused_buffer_gives_exactly_the_chunks_bytes_whatever_it_held() {
        let data: Vec<u8> = (0..5000u32).map(|i| (i * 7 % 251) as u8).collect();
        let n = data.len() as u64;
        let sized = zstd::bulk::compress(&data, 3).unwrap();
        let no_size = {
            use std::io::Write;
            let mut e = zstd::stream::Encoder::new(Vec::new(), 3).unwrap();
            e.include_contentsize(false).unwrap();
            e.write_all(&data).unwrap();
            e.finish().unwrap()
        };
        assert_eq!(
            zstd::zstd_safe::get_frame_content_size(&no_size).ok(),
            Some(None),
            "the stream encoder was meant to leave the size out"
        );
        let stale = || vec![0xAB; 9000];
        for body in [
            chunk_body("zstd", n, &sized),
            chunk_body("zstd", n, &no_size),
            chunk_body("", n, &data),
        ] {
            assert_eq!(plain(chunk_records(&body, stale())).unwrap(), data);
            assert_eq!(plain(chunk_records(&body, Vec::new())).unwrap(), data);
            // A buffer smaller than the chunk is not used; one with room but a shorter length
            // is written past its length.
            assert_eq!(plain(chunk_records(&body, vec![1; 10])).unwrap(), data);
            let mut short = Vec::with_capacity(9000);
            short.extend([0xCD; 100]);
            assert_eq!(plain(chunk_records(&body, short)).unwrap(), data);
        }
        // Damaged compressed bytes are an error, not a partly stale result.
        let mut bad = sized.clone();
        let mid = bad.len() / 2;
        bad[mid] ^= 0x55;
        let mut body = chunk_body("zstd", n, &bad);
        // With the chunk's CRC in its header (bytes 24..28), whatever zstd makes of it is caught.
        body[24..28].copy_from_slice(&crc32fast::hash(&data).to_le_bytes());
        let damaged = plain(chunk_records(&body, stale())).unwrap_err();
        assert!(
            damaged.starts_with("zstd") || damaged.starts_with("CRC mismatch"),
            "{damaged}"
        );
        // A header that claims more than the frame holds is an error, with a stale buffer too.
        for body in [
            chunk_body("zstd", n + 10, &sized),
            chunk_body("zstd", n + 10, &no_size),
        ] {
            let err = plain(chunk_records(&body, stale())).unwrap_err();
            assert!(err.contains("says"), "{err}");
        }
    }
}
