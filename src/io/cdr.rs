//! OMG CDR (XCDR1 / "plain CDR") encoding and decoding, as ROS 2 middlewares
//! (Fast-DDS, Cyclone DDS) put it on the wire and rosbag2 stores it in MCAP files.
//!
//! # Contract
//!
//! * A payload starts with a 4-byte encapsulation header: `[0x00, 0x01, _, _]` is
//!   CDR little-endian, `[0x00, 0x00, _, _]` is CDR big-endian. The two option bytes are
//!   written as zero and ignored on read. Parameter-list encodings (`PL_CDR`, `0x02`/`0x03`)
//!   and XCDR2 identifiers are rejected with a [`CdrError`] naming the identifier.
//! * Every primitive is aligned to its own size (1, 2, 4 or 8 bytes; `f64`/`u64`/`i64`
//!   align to 8), measured from the first byte **after** the encapsulation header.
//!   Padding bytes are written as zero and not checked on read.
//! * A string is a `u32` length that counts the trailing NUL, the UTF-8 bytes, then the
//!   NUL. On read a zero length is tolerated as the empty string.
//! * A sequence (`T[]`) is a `u32` element count followed by the elements; a fixed array
//!   (`T[N]`) is the elements alone.
//! * Decoding never panics and never allocates more than the input could describe: any
//!   byte input, however corrupt or truncated, yields either a value or a [`CdrError`]
//!   whose `offset` is the byte position in the payload (header included) where decoding
//!   failed. Trailing bytes after the last field are ignored (DDS implementations may pad
//!   a payload to a multiple of four).
//! * Encoding cannot fail, except that strings and sequences longer than `u32::MAX`
//!   bytes/elements are not representable in CDR and make the writer panic.

use std::fmt;

/// Size of the encapsulation header that precedes every CDR payload.
pub const ENCAPSULATION_HEADER_LEN: usize = 4;

/// Byte order of a CDR payload, chosen by the writer and announced in the header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Endianness {
    /// Little-endian (`CDR_LE`, header `00 01 00 00`); what ROS 2 writes on x86 and ARM.
    #[default]
    Little,
    /// Big-endian (`CDR_BE`, header `00 00 00 00`).
    Big,
}

impl Endianness {
    /// The 4-byte encapsulation header announcing this byte order.
    pub const fn header(self) -> [u8; ENCAPSULATION_HEADER_LEN] {
        match self {
            Endianness::Little => [0x00, 0x01, 0x00, 0x00],
            Endianness::Big => [0x00, 0x00, 0x00, 0x00],
        }
    }
}

impl fmt::Display for Endianness {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Endianness::Little => "little-endian",
            Endianness::Big => "big-endian",
        })
    }
}

/// A CDR decoding failure: where it happened and what was wrong.
///
/// Displays as e.g. `CDR decode failed at byte 37: string length 4000000 exceeds the 12
/// bytes left`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("CDR decode failed at byte {offset}: {what}")]
pub struct CdrError {
    /// Byte offset into the payload (counting the 4-byte encapsulation header) at which
    /// the failing item starts.
    pub offset: usize,
    /// Human-readable description of the problem.
    pub what: String,
}

impl CdrError {
    /// Creates an error at `offset` with the given description.
    pub fn new(offset: usize, what: impl Into<String>) -> Self {
        Self {
            offset,
            what: what.into(),
        }
    }
}

/// Converts a length to the `u32` CDR uses for string lengths and sequence counts.
fn wire_len(len: usize, what: &str) -> u32 {
    match u32::try_from(len) {
        Ok(n) => n,
        Err(_) => panic!("CDR cannot encode a {what} of {len} (more than u32::MAX)"),
    }
}

/// Serializes values into a CDR payload (encapsulation header included).
///
/// Methods append in call order; the caller is responsible for following the field order
/// of the message definition.
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
    endianness: Endianness,
}

macro_rules! write_primitive {
    ($(#[$doc:meta] $name:ident: $ty:ty;)*) => {
        $(
            #[$doc]
            pub fn $name(&mut self, value: $ty) {
                self.align(std::mem::size_of::<$ty>());
                match self.endianness {
                    Endianness::Little => self.buf.extend_from_slice(&value.to_le_bytes()),
                    Endianness::Big => self.buf.extend_from_slice(&value.to_be_bytes()),
                }
            }
        )*
    };
}

impl CdrWriter {
    /// Starts a payload in the given byte order, writing the encapsulation header.
    pub fn new(endianness: Endianness) -> Self {
        Self::with_capacity(endianness, 64)
    }

    /// Like [`CdrWriter::new`], reserving room for `capacity` payload bytes up front.
    pub fn with_capacity(endianness: Endianness, capacity: usize) -> Self {
        let mut buf = Vec::with_capacity(capacity.saturating_add(ENCAPSULATION_HEADER_LEN));
        buf.extend_from_slice(&endianness.header());
        Self { buf, endianness }
    }

    /// The byte order this writer encodes in.
    pub fn endianness(&self) -> Endianness {
        self.endianness
    }

    /// Bytes written so far, encapsulation header included.
    pub fn position(&self) -> usize {
        self.buf.len()
    }

    /// Pads with zeros so the next byte is `n`-aligned relative to the end of the header.
    fn align(&mut self, n: usize) {
        let body = self.buf.len() - ENCAPSULATION_HEADER_LEN;
        let pad = (n - body % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    write_primitive! {
        /// Writes an `uint8` / `byte` / `char`.
        u8: u8;
        /// Writes an `uint16`.
        u16: u16;
        /// Writes an `int16`.
        i16: i16;
        /// Writes an `uint32`.
        u32: u32;
        /// Writes an `int32`.
        i32: i32;
        /// Writes an `uint64`.
        u64: u64;
        /// Writes an `int64`.
        i64: i64;
        /// Writes a `float32`.
        f32: f32;
        /// Writes a `float64`.
        f64: f64;
    }

    /// Writes a `bool` as one byte, `0` or `1`.
    pub fn bool(&mut self, value: bool) {
        self.buf.push(u8::from(value));
    }

    /// Writes a `string`: `u32` length counting the NUL, the bytes, the NUL.
    ///
    /// # Panics
    ///
    /// If the string is `u32::MAX` bytes or longer.
    pub fn string(&mut self, value: &str) {
        let len = wire_len(value.len().saturating_add(1), "string length");
        self.u32(len);
        self.buf.extend_from_slice(value.as_bytes());
        self.buf.push(0);
    }

    /// Writes a `uint8[]` sequence: `u32` count then the raw bytes.
    ///
    /// # Panics
    ///
    /// If `data` is longer than `u32::MAX` bytes.
    pub fn bytes(&mut self, data: &[u8]) {
        self.seq_len(data.len());
        self.buf.extend_from_slice(data);
    }

    /// Writes a fixed-size `float64[N]` array: the elements only, no length prefix.
    pub fn f64_array(&mut self, values: &[f64]) {
        if values.is_empty() {
            return;
        }
        self.align(8);
        self.buf.reserve(values.len().saturating_mul(8));
        for &v in values {
            match self.endianness {
                Endianness::Little => self.buf.extend_from_slice(&v.to_le_bytes()),
                Endianness::Big => self.buf.extend_from_slice(&v.to_be_bytes()),
            }
        }
    }

    /// Writes a `float64[]` sequence: `u32` count then the elements.
    ///
    /// # Panics
    ///
    /// If `values` has more than `u32::MAX` elements.
    pub fn f64_seq(&mut self, values: &[f64]) {
        self.seq_len(values.len());
        self.f64_array(values);
    }

    /// Writes the `u32` element count that starts a sequence; the caller writes the
    /// elements next.
    ///
    /// # Panics
    ///
    /// If `len` exceeds `u32::MAX`.
    pub fn seq_len(&mut self, len: usize) {
        let len = wire_len(len, "sequence length");
        self.u32(len);
    }

    /// Ends the payload and returns its bytes, header included.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Deserializes values from a CDR payload, borrowing strings and byte sequences from it.
///
/// Every read checks bounds and returns a [`CdrError`] instead of panicking.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
    endianness: Endianness,
}

macro_rules! read_primitive {
    ($(#[$doc:meta] $name:ident: $ty:ty;)*) => {
        $(
            #[$doc]
            pub fn $name(&mut self) -> Result<$ty, CdrError> {
                const N: usize = std::mem::size_of::<$ty>();
                self.align(N, stringify!($ty))?;
                let bytes: [u8; N] = self.take_array(stringify!($ty))?;
                Ok(match self.endianness {
                    Endianness::Little => <$ty>::from_le_bytes(bytes),
                    Endianness::Big => <$ty>::from_be_bytes(bytes),
                })
            }
        )*
    };
}

impl<'a> CdrReader<'a> {
    /// Reads the encapsulation header of `payload` and prepares to decode its body.
    ///
    /// Fails on payloads shorter than the header and on encapsulations other than plain
    /// CDR (big- or little-endian).
    pub fn new(payload: &'a [u8]) -> Result<Self, CdrError> {
        let Some(header) = payload.get(..ENCAPSULATION_HEADER_LEN) else {
            return Err(CdrError::new(
                0,
                format!(
                    "payload is {} bytes, shorter than the 4-byte encapsulation header",
                    payload.len()
                ),
            ));
        };
        let endianness = match header {
            [0x00, 0x00, _, _] => Endianness::Big,
            [0x00, 0x01, _, _] => Endianness::Little,
            [0x00, kind @ (0x02 | 0x03), _, _] => {
                return Err(CdrError::new(
                    0,
                    format!(
                        "unsupported encapsulation 0x00{kind:02x} (PL_CDR {}, parameter-list \
                         encoding); only plain CDR (0x0000 / 0x0001) is supported",
                        if *kind == 0x02 { "BE" } else { "LE" }
                    ),
                ));
            }
            [a, b, _, _] => {
                return Err(CdrError::new(
                    0,
                    format!(
                        "unsupported encapsulation 0x{a:02x}{b:02x}; only plain CDR \
                         (0x0000 big-endian / 0x0001 little-endian) is supported"
                    ),
                ));
            }
            _ => {
                return Err(CdrError::new(0, "malformed encapsulation header"));
            }
        };
        Ok(Self {
            buf: payload,
            pos: ENCAPSULATION_HEADER_LEN,
            endianness,
        })
    }

    /// The byte order announced by the payload's header.
    pub fn endianness(&self) -> Endianness {
        self.endianness
    }

    /// Current read offset into the payload, encapsulation header included.
    pub fn position(&self) -> usize {
        self.pos
    }

    /// Bytes not yet read.
    pub fn remaining(&self) -> usize {
        self.buf.len().saturating_sub(self.pos)
    }

    fn err(&self, what: impl Into<String>) -> CdrError {
        CdrError::new(self.pos, what)
    }

    /// Skips padding so the next read is `n`-aligned relative to the end of the header.
    fn align(&mut self, n: usize, what: &str) -> Result<(), CdrError> {
        let body = self.pos.saturating_sub(ENCAPSULATION_HEADER_LEN);
        let pad = (n - body % n) % n;
        if pad > self.remaining() {
            return Err(self.err(format!(
                "truncated: {pad} bytes of alignment padding before {what}, only {} bytes left",
                self.remaining()
            )));
        }
        self.pos += pad;
        Ok(())
    }

    /// Takes the next `n` bytes, or fails without moving.
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], CdrError> {
        let slice = self
            .pos
            .checked_add(n)
            .and_then(|end| self.buf.get(self.pos..end));
        match slice {
            Some(s) => {
                self.pos += n;
                Ok(s)
            }
            None => Err(self.err(format!(
                "truncated: {what} needs {n} bytes, only {} left",
                self.remaining()
            ))),
        }
    }

    fn take_array<const N: usize>(&mut self, what: &str) -> Result<[u8; N], CdrError> {
        let start = self.pos;
        let slice = self.take(N, what)?;
        slice.try_into().map_err(|_| {
            CdrError::new(
                start,
                format!("internal: short read of {N} bytes for {what}"),
            )
        })
    }

    read_primitive! {
        /// Reads an `uint8` / `byte` / `char`.
        u8: u8;
        /// Reads an `uint16`.
        u16: u16;
        /// Reads an `int16`.
        i16: i16;
        /// Reads an `uint32`.
        u32: u32;
        /// Reads an `int32`.
        i32: i32;
        /// Reads an `uint64`.
        u64: u64;
        /// Reads an `int64`.
        i64: i64;
        /// Reads a `float32`.
        f32: f32;
        /// Reads a `float64`.
        f64: f64;
    }

    /// Reads a `bool`; any byte other than `0` or `1` is an error (it usually means the
    /// reader is misaligned with the data).
    pub fn bool(&mut self) -> Result<bool, CdrError> {
        let start = self.pos;
        match self.u8()? {
            0 => Ok(false),
            1 => Ok(true),
            other => Err(CdrError::new(
                start,
                format!("invalid bool value {other} (expected 0 or 1)"),
            )),
        }
    }

    /// Reads a `string`, borrowing it from the payload.
    ///
    /// Checks that the length fits in the remaining bytes, that the last byte is the NUL
    /// terminator and that the rest is UTF-8. A zero length is read as the empty string.
    pub fn string(&mut self) -> Result<&'a str, CdrError> {
        let start = self.pos;
        let len = self.u32()? as usize;
        if len == 0 {
            return Ok("");
        }
        if len > self.remaining() {
            return Err(CdrError::new(
                start,
                format!(
                    "string length {len} exceeds the {} bytes left",
                    self.remaining()
                ),
            ));
        }
        let bytes = self.take(len, "string")?;
        let Some((&last, text)) = bytes.split_last() else {
            return Err(CdrError::new(start, "empty string body"));
        };
        if last != 0 {
            return Err(CdrError::new(
                start,
                format!("string of length {len} is not NUL-terminated (last byte 0x{last:02x})"),
            ));
        }
        std::str::from_utf8(text).map_err(|e| {
            CdrError::new(
                start + 4 + e.valid_up_to(),
                format!("string is not valid UTF-8: {e}"),
            )
        })
    }

    /// Reads a sequence's `u32` element count, checking that `count` elements of at least
    /// one byte each fit in the remaining bytes.
    pub fn seq_len(&mut self) -> Result<usize, CdrError> {
        self.seq_len_min(1)
    }

    /// Reads a sequence's `u32` element count, checking that `count` elements of at least
    /// `min_elem_size` encoded bytes each fit in the remaining bytes, so a corrupt count
    /// can never trigger a large allocation.
    pub fn seq_len_min(&mut self, min_elem_size: usize) -> Result<usize, CdrError> {
        let start = self.pos;
        let count = self.u32()? as usize;
        let needed = count.saturating_mul(min_elem_size.max(1));
        if needed > self.remaining() {
            return Err(CdrError::new(
                start,
                format!(
                    "sequence length {count} exceeds the {} bytes left",
                    self.remaining()
                ),
            ));
        }
        Ok(count)
    }

    /// Reads a `uint8[]` sequence, borrowing the bytes from the payload (zero copy).
    pub fn bytes(&mut self) -> Result<&'a [u8], CdrError> {
        let count = self.seq_len()?;
        self.take(count, "uint8[] data")
    }

    fn f64_elems(&mut self, count: usize, what: &str) -> Result<&'a [u8], CdrError> {
        if count == 0 {
            return Ok(&[]);
        }
        self.align(8, what)?;
        let len = count.checked_mul(8).ok_or_else(|| {
            self.err(format!(
                "{what} of {count} elements overflows the address space"
            ))
        })?;
        self.take(len, what)
    }

    fn f64_from(&self, chunk: &[u8]) -> f64 {
        // `chunks_exact(8)` guarantees the length; the fallback is unreachable.
        let bytes: [u8; 8] = chunk.try_into().unwrap_or([0; 8]);
        match self.endianness {
            Endianness::Little => f64::from_le_bytes(bytes),
            Endianness::Big => f64::from_be_bytes(bytes),
        }
    }

    /// Reads a fixed-size `float64[N]` array (no length prefix).
    pub fn f64_array<const N: usize>(&mut self) -> Result<[f64; N], CdrError> {
        let raw = self.f64_elems(N, "float64 array")?;
        let mut out = [0.0; N];
        for (slot, chunk) in out.iter_mut().zip(raw.chunks_exact(8)) {
            *slot = self.f64_from(chunk);
        }
        Ok(out)
    }

    /// Reads a `float64[]` sequence.
    pub fn f64_seq(&mut self) -> Result<Vec<f64>, CdrError> {
        let count = self.seq_len_min(8)?;
        let raw = self.f64_elems(count, "float64 sequence")?;
        Ok(raw.chunks_exact(8).map(|c| self.f64_from(c)).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_selects_endianness() {
        let le = CdrWriter::new(Endianness::Little).finish();
        assert_eq!(le, [0, 1, 0, 0]);
        let be = CdrWriter::new(Endianness::Big).finish();
        assert_eq!(be, [0, 0, 0, 0]);
        assert_eq!(
            CdrReader::new(&le).map(|r| r.endianness()),
            Ok(Endianness::Little)
        );
        assert_eq!(
            CdrReader::new(&be).map(|r| r.endianness()),
            Ok(Endianness::Big)
        );
    }

    #[test]
    fn bad_headers_are_errors() {
        for bad in [
            &[][..],
            &[0],
            &[0, 1, 0],
            &[0, 2, 0, 0],
            &[0, 3, 0, 0],
            &[1, 1, 0, 0],
        ] {
            let err = CdrReader::new(bad).expect_err("bad header must fail");
            assert_eq!(err.offset, 0);
        }
        let err = CdrReader::new(&[0, 3, 0, 0]).expect_err("PL_CDR");
        assert!(err.what.contains("PL_CDR LE"), "{err}");
    }

    #[test]
    fn primitives_round_trip_with_alignment() {
        for e in [Endianness::Little, Endianness::Big] {
            let mut w = CdrWriter::new(e);
            w.u8(0xab);
            w.u64(0x0102_0304_0506_0708);
            w.bool(true);
            w.i16(-2);
            w.u16(65000);
            w.i32(-7);
            w.f32(1.5);
            w.u8(9);
            w.f64(-0.25);
            w.i64(i64::MIN);
            w.u32(42);
            w.string("odd");
            w.bytes(b"xyz");
            w.f64_array(&[1.0, 2.0]);
            w.f64_seq(&[3.0]);
            w.f64_seq(&[]);
            w.string("");
            let buf = w.finish();
            // u8 at 4, u64 padded to 8 (body offset 8 -> byte 12).
            let mut r = CdrReader::new(&buf).expect("header");
            assert_eq!(r.u8(), Ok(0xab));
            assert_eq!(r.u64(), Ok(0x0102_0304_0506_0708));
            assert_eq!(r.position(), 4 + 16);
            assert_eq!(r.bool(), Ok(true));
            assert_eq!(r.i16(), Ok(-2));
            assert_eq!(r.u16(), Ok(65000));
            assert_eq!(r.i32(), Ok(-7));
            assert_eq!(r.f32(), Ok(1.5));
            assert_eq!(r.u8(), Ok(9));
            assert_eq!(r.f64(), Ok(-0.25));
            assert_eq!(r.i64(), Ok(i64::MIN));
            assert_eq!(r.u32(), Ok(42));
            assert_eq!(r.string(), Ok("odd"));
            assert_eq!(r.bytes(), Ok(&b"xyz"[..]));
            assert_eq!(r.f64_array::<2>(), Ok([1.0, 2.0]));
            assert_eq!(r.f64_seq(), Ok(vec![3.0]));
            assert_eq!(r.f64_seq(), Ok(vec![]));
            assert_eq!(r.string(), Ok(""));
            assert_eq!(r.remaining(), 0);
            assert!(r.u8().is_err());
        }
    }

    #[test]
    fn big_endian_bytes_are_big_endian() {
        let mut w = CdrWriter::new(Endianness::Big);
        w.u32(0x0102_0304);
        assert_eq!(w.finish(), [0, 0, 0, 0, 1, 2, 3, 4]);
    }

    #[test]
    fn zero_length_string_is_empty() {
        let buf = [0, 1, 0, 0, 0, 0, 0, 0];
        let mut r = CdrReader::new(&buf).expect("header");
        assert_eq!(r.string(), Ok(""));
    }

    #[test]
    fn string_errors() {
        // Length larger than the data.
        let mut buf = vec![0, 1, 0, 0];
        buf.extend_from_slice(&4_000_000u32.to_le_bytes());
        buf.extend_from_slice(&[b'a'; 12]);
        let err = CdrReader::new(&buf)
            .and_then(|mut r| r.string().map(str::to_owned))
            .expect_err("too long");
        assert_eq!(
            err.to_string(),
            "CDR decode failed at byte 4: string length 4000000 exceeds the 12 bytes left"
        );
        // Missing NUL.
        let buf = [0, 1, 0, 0, 2, 0, 0, 0, b'a', b'b'];
        let err = CdrReader::new(&buf)
            .and_then(|mut r| r.string().map(str::to_owned))
            .expect_err("no NUL");
        assert!(err.what.contains("NUL"), "{err}");
        // Invalid UTF-8.
        let buf = [0, 1, 0, 0, 3, 0, 0, 0, 0xff, 0xfe, 0];
        let err = CdrReader::new(&buf)
            .and_then(|mut r| r.string().map(str::to_owned))
            .expect_err("bad utf8");
        assert!(err.what.contains("UTF-8"), "{err}");
    }

    #[test]
    fn huge_sequence_lengths_are_rejected_before_allocating() {
        let mut buf = vec![0, 1, 0, 0];
        buf.extend_from_slice(&u32::MAX.to_le_bytes());
        buf.extend_from_slice(&[0; 16]);
        let mut r = CdrReader::new(&buf).expect("header");
        let err = r.f64_seq().expect_err("huge f64 seq");
        assert!(err.what.contains("sequence length 4294967295"), "{err}");
        let mut r = CdrReader::new(&buf).expect("header");
        assert!(r.bytes().is_err());
        let mut r = CdrReader::new(&buf).expect("header");
        assert!(r.seq_len().is_err());
        // A count that fits one byte per element but not eight.
        let mut buf = vec![0, 1, 0, 0];
        buf.extend_from_slice(&3u32.to_le_bytes());
        buf.extend_from_slice(&[0; 12]);
        let mut r = CdrReader::new(&buf).expect("header");
        assert!(r.f64_seq().is_err());
    }

    #[test]
    fn invalid_bool_is_error() {
        let buf = [0, 1, 0, 0, 2];
        let mut r = CdrReader::new(&buf).expect("header");
        assert!(r.bool().is_err());
    }

    #[test]
    fn truncated_padding_is_error() {
        // u8 then a u64 whose padding runs past the end.
        let buf = [0, 1, 0, 0, 7, 0, 0];
        let mut r = CdrReader::new(&buf).expect("header");
        assert_eq!(r.u8(), Ok(7));
        let err = r.u64().expect_err("truncated");
        assert!(err.what.contains("padding"), "{err}");
        assert_eq!(err.offset, 5);
    }
}
