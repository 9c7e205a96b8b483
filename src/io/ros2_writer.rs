//! Writing MCAP files in the ROS 2 profile, the way rosbag2 lays them out, for tests and
//! for the simulator.
//!
//! # Contract
//!
//! * The header record has profile `ros2` and library `reachflow`.
//! * A ROS channel ([`Ros2Writer::add_ros_channel`]) has message encoding `cdr` and a
//!   schema with encoding `ros2msg`, named `pkg/msg/Type` (or `pkg/Type` with
//!   [`Ros2WriterOptions::short_schema_names`]) whose data is [`MsgType::schema_text`].
//!   Each type's schema record is written once, however many channels use it. Channel
//!   metadata is `{"offered_qos_profiles": ""}` like rosbag2's, or empty.
//! * A JSON channel ([`Ros2Writer::add_json_channel`]) has message encoding `json` and a
//!   `jsonschema` schema, by default the permissive schema `{}`; its metadata is empty.
//! * Each channel has its own message sequence counter, starting at 0.
//! * Payloads are written as given: encode them with the `encode` methods of
//!   [`super::ros2`] in [`Ros2Writer::endianness`].
//! * With [`Ros2WriterOptions::summary`] off the file has no summary section, no summary
//!   offsets and no message indexes (what a recorder that died before closing the file, or
//!   a streaming writer, leaves behind — minus the truncation). With
//!   [`Ros2WriterOptions::chunked`] off messages are written straight into the data
//!   section, uncompressed.
//! * Errors are those of the `mcap` crate ([`mcap::McapError`]); I/O errors of the sink
//!   surface there as `McapError::Io`.

use super::cdr::Endianness;
use super::ros2::MsgType;
use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, McapError, WriteOptions};
use std::collections::{BTreeMap, HashMap};
use std::io::{Seek, Write};

/// How a [`Ros2Writer`] lays out its file.
#[derive(Debug, Clone)]
pub struct Ros2WriterOptions {
    /// Chunk compression; `None` stores chunks uncompressed. Default: Zstd. Ignored when
    /// [`chunked`](Self::chunked) is off.
    pub compression: Option<Compression>,
    /// Group records into chunks (default `true`). Off: messages go directly into the
    /// data section, uncompressed and unindexed.
    pub chunked: bool,
    /// Target uncompressed chunk size in bytes; `None` uses the mcap crate's default
    /// ([`WriteOptions::DEFAULT_CHUNK_SIZE`], 1 MiB).
    pub chunk_size: Option<u64>,
    /// Write the summary section (schemas, channels, statistics, chunk and metadata
    /// indexes), summary offsets and message indexes (default `true`). Off: a file with
    /// no summary section at all.
    pub summary: bool,
    /// Name schemas `pkg/Type` instead of `pkg/msg/Type` (default `false`).
    pub short_schema_names: bool,
    /// Give ROS channels rosbag2's `{"offered_qos_profiles": ""}` metadata (default
    /// `true`); off, their metadata is empty.
    pub channel_metadata: bool,
    /// Byte order payloads are expected to be encoded in (default little-endian). The
    /// writer does not re-encode payloads; this is reported by
    /// [`Ros2Writer::endianness`] for callers to encode with.
    pub endianness: Endianness,
}

impl Default for Ros2WriterOptions {
    fn default() -> Self {
        Self {
            compression: Some(Compression::Zstd),
            chunked: true,
            chunk_size: None,
            summary: true,
            short_schema_names: false,
            channel_metadata: true,
            endianness: Endianness::Little,
        }
    }
}

impl Ros2WriterOptions {
    /// The `mcap` writer options these settings translate to.
    pub fn to_write_options(&self) -> WriteOptions {
        let options = WriteOptions::new()
            .profile("ros2")
            .library("reachflow")
            .compression(self.compression)
            .use_chunks(self.chunked)
            .chunk_size(Some(
                self.chunk_size.unwrap_or(WriteOptions::DEFAULT_CHUNK_SIZE),
            ));
        if self.summary {
            options
        } else {
            options
                .emit_summary_records(false)
                .emit_summary_offsets(false)
                .emit_message_indexes(false)
        }
    }
}

/// A ROS 2 profile MCAP writer over any seekable sink.
///
/// Call [`finish`](Self::finish) to complete the file; dropping the writer without it
/// lets the `mcap` crate finish the file on drop and swallow any error.
pub struct Ros2Writer<W: Write + Seek> {
    inner: mcap::Writer<W>,
    options: Ros2WriterOptions,
    ros_schemas: HashMap<MsgType, u16>,
    json_schemas: HashMap<(String, String), u16>,
    sequences: BTreeMap<u16, u32>,
}

impl<W: Write + Seek> Ros2Writer<W> {
    /// Starts a file on `writer`, writing the magic and the `ros2` header record.
    pub fn new(writer: W, options: Ros2WriterOptions) -> Result<Self, McapError> {
        let inner = options.to_write_options().create(writer)?;
        Ok(Self {
            inner,
            options,
            ros_schemas: HashMap::new(),
            json_schemas: HashMap::new(),
            sequences: BTreeMap::new(),
        })
    }

    /// The options this writer was created with.
    pub fn options(&self) -> &Ros2WriterOptions {
        &self.options
    }

    /// The byte order callers should encode CDR payloads in.
    pub fn endianness(&self) -> Endianness {
        self.options.endianness
    }

    /// The schema name used for `msg_type` under the current options.
    pub fn schema_name(&self, msg_type: MsgType) -> &'static str {
        if self.options.short_schema_names {
            msg_type.short_name()
        } else {
            msg_type.canonical_name()
        }
    }

    /// Adds a CDR channel for `msg_type` on `topic` and returns its channel id. The
    /// type's `ros2msg` schema is written the first time the type is used. Adding the same
    /// topic and type twice returns the same id.
    pub fn add_ros_channel(&mut self, topic: &str, msg_type: MsgType) -> Result<u16, McapError> {
        let schema_id = match self.ros_schemas.get(&msg_type) {
            Some(&id) => id,
            None => {
                let id = self.inner.add_schema(
                    self.schema_name(msg_type),
                    "ros2msg",
                    msg_type.schema_text().as_bytes(),
                )?;
                self.ros_schemas.insert(msg_type, id);
                id
            }
        };
        let mut metadata = BTreeMap::new();
        if self.options.channel_metadata {
            metadata.insert("offered_qos_profiles".to_owned(), String::new());
        }
        self.register_channel(schema_id, topic, "cdr", &metadata)
    }

    /// Adds a JSON channel on `topic` whose schema is named `schema_name`, with the
    /// permissive JSON Schema `{}`, and returns its channel id.
    pub fn add_json_channel(&mut self, topic: &str, schema_name: &str) -> Result<u16, McapError> {
        self.add_json_channel_with_schema(topic, schema_name, "{}")
    }

    /// Adds a JSON channel on `topic` with an explicit JSON Schema document
    /// (`json_schema`, stored verbatim) and returns its channel id.
    pub fn add_json_channel_with_schema(
        &mut self,
        topic: &str,
        schema_name: &str,
        json_schema: &str,
    ) -> Result<u16, McapError> {
        let key = (schema_name.to_owned(), json_schema.to_owned());
        let schema_id = match self.json_schemas.get(&key) {
            Some(&id) => id,
            None => {
                let id =
                    self.inner
                        .add_schema(schema_name, "jsonschema", json_schema.as_bytes())?;
                self.json_schemas.insert(key, id);
                id
            }
        };
        self.register_channel(schema_id, topic, "json", &BTreeMap::new())
    }

    fn register_channel(
        &mut self,
        schema_id: u16,
        topic: &str,
        message_encoding: &str,
        metadata: &BTreeMap<String, String>,
    ) -> Result<u16, McapError> {
        let id = self
            .inner
            .add_channel(schema_id, topic, message_encoding, metadata)?;
        self.sequences.entry(id).or_insert(0);
        Ok(id)
    }

    /// Writes one message on `channel` (an id returned by one of the `add_*_channel`
    /// methods). The channel's sequence counter is stamped on it and advanced.
    pub fn write(
        &mut self,
        channel: u16,
        log_time_ns: u64,
        publish_time_ns: u64,
        payload: &[u8],
    ) -> Result<(), McapError> {
        let Some(sequence) = self.sequences.get(&channel).copied() else {
            return Err(McapError::UnknownChannel(0, channel));
        };
        let header = MessageHeader {
            channel_id: channel,
            sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        self.inner.write_to_known_channel(&header, payload)?;
        self.sequences.insert(channel, sequence.wrapping_add(1));
        Ok(())
    }

    /// Serializes `value` as compact JSON and writes it on `channel` (see
    /// [`write`](Self::write)).
    pub fn write_json(
        &mut self,
        channel: u16,
        log_time_ns: u64,
        publish_time_ns: u64,
        value: &serde_json::Value,
    ) -> Result<(), McapError> {
        let payload = serde_json::to_vec(value).map_err(std::io::Error::other)?;
        self.write(channel, log_time_ns, publish_time_ns, &payload)
    }

    /// Writes an MCAP Metadata record named `name` (reachflow uses `session`, with key
    /// `name`). Closes the current chunk first.
    pub fn write_metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), McapError> {
        self.inner.write_metadata(&Metadata {
            name: name.to_owned(),
            metadata,
        })
    }

    /// Closes the last chunk, writes the data end, the summary (if enabled) and the footer,
    /// and returns the sink.
    pub fn finish(mut self) -> Result<W, McapError> {
        self.inner.finish()?;
        Ok(self.inner.into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::super::cdr::{CdrError, CdrReader};
    use super::super::ros2::{
        CameraInfo, CompressedImage, Header, Image, TfMessage, Time, TransformStamped,
    };
    use super::*;
    use mcap::records::Record;
    use std::io::Cursor;

    fn header(frame: &str, ns: i64) -> Header {
        Header {
            stamp: Time::from_ns(ns),
            frame_id: frame.to_owned(),
        }
    }

    /// All 2^5 combinations of the boolean options (plus compression and endianness
    /// varied along).
    fn option_matrix() -> Vec<Ros2WriterOptions> {
        let mut out = Vec::new();
        for bits in 0u32..32 {
            let bit = |n: u32| bits & (1 << n) != 0;
            out.push(Ros2WriterOptions {
                compression: match bits % 3 {
                    0 => Some(Compression::Zstd),
                    1 => Some(Compression::Lz4),
                    _ => None,
                },
                chunked: bit(0),
                chunk_size: if bit(1) { Some(256) } else { None },
                summary: bit(2),
                short_schema_names: bit(3),
                channel_metadata: bit(4),
                endianness: if bits % 2 == 0 {
                    Endianness::Little
                } else {
                    Endianness::Big
                },
            });
        }
        out
    }

    struct Written {
        bytes: Vec<u8>,
        pixels: Vec<u8>,
    }

    const FRAMES: u64 = 5;

    fn write_file(options: &Ros2WriterOptions) -> Written {
        let pixels: Vec<u8> = (0..48u8).collect();
        let mut w = Ros2Writer::new(Cursor::new(Vec::new()), options.clone()).expect("new");
        let e = w.endianness();
        let color = w
            .add_ros_channel(
                "/camera/color/image_raw/compressed",
                MsgType::CompressedImage,
            )
            .expect("color");
        let depth = w
            .add_ros_channel("/camera/depth/image_rect_raw", MsgType::Image)
            .expect("depth");
        let info = w
            .add_ros_channel("/camera/color/camera_info", MsgType::CameraInfo)
            .expect("info");
        let info2 = w
            .add_ros_channel("/camera/depth/camera_info", MsgType::CameraInfo)
            .expect("info2");
        let tf = w.add_ros_channel("/tf", MsgType::TfMessage).expect("tf");
        let det = w
            .add_json_channel("/detections", "reachflow.Detections")
            .expect("json");
        assert_eq!(
            w.add_ros_channel("/tf", MsgType::TfMessage).expect("again"),
            tf
        );
        w.write_metadata(
            "session",
            BTreeMap::from([("name".to_owned(), "orchard-row-7".to_owned())]),
        )
        .expect("metadata");
        for i in 0..FRAMES {
            let t = 1_700_000_000_000_000_000 + i * 33_333_333;
            let h = header("camera_color_optical_frame", t as i64);
            let c = CompressedImage {
                header: h.clone(),
                format: "jpeg".to_owned(),
                data: &pixels[..(i as usize + 3)],
            };
            w.write(color, t, t, &c.encode(e)).expect("write color");
            let d = Image {
                header: h.clone(),
                height: 4,
                width: 6,
                encoding: "16UC1".to_owned(),
                is_bigendian: 0,
                step: 12,
                data: &pixels,
            };
            w.write(depth, t, t + 1, &d.encode(e)).expect("write depth");
            let ci = CameraInfo {
                header: h.clone(),
                height: 4,
                width: 6,
                distortion_model: "plumb_bob".to_owned(),
                d: vec![0.0; 5],
                ..CameraInfo::default()
            };
            w.write(info, t, t, &ci.encode(e)).expect("write info");
            w.write(info2, t, t, &ci.encode(e)).expect("write info2");
            let tfm = TfMessage {
                transforms: vec![TransformStamped {
                    header: header("world", t as i64),
                    child_frame_id: "camera_link".to_owned(),
                    ..TransformStamped::default()
                }],
            };
            w.write(tf, t, t, &tfm.encode(e)).expect("write tf");
            w.write_json(
                det,
                t,
                t,
                &serde_json::json!({"frame": i, "apples": [1, 2]}),
            )
            .expect("write json");
        }
        assert!(w.write(999, 0, 0, b"x").is_err());
        let bytes = w.finish().expect("finish").into_inner();
        Written { bytes, pixels }
    }

    fn decode_check(schema: &str, payload: &[u8], pixels: &[u8]) -> Result<(), CdrError> {
        match MsgType::from_schema_name(schema) {
            Some(MsgType::CompressedImage) => {
                let m = CompressedImage::decode(payload)?;
                assert_eq!(m.format, "jpeg");
                assert!(pixels.starts_with(m.data));
            }
            Some(MsgType::Image) => {
                let m = Image::decode(payload)?;
                assert_eq!(m.data, pixels);
                assert_eq!(m.encoding, "16UC1");
            }
            Some(MsgType::CameraInfo) => {
                let m = CameraInfo::decode(payload)?;
                assert_eq!(m.d.len(), 5);
                assert_eq!(m.header.frame_id, "camera_color_optical_frame");
            }
            Some(MsgType::TfMessage) => {
                let m = TfMessage::decode(payload)?;
                assert_eq!(m.transforms.len(), 1);
            }
            None => panic!("unexpected schema {schema}"),
        }
        Ok(())
    }

    #[test]
    fn every_option_combination_reads_back() {
        for options in option_matrix() {
            let Written { bytes, pixels } = write_file(&options);
            let ctx = format!("{options:?}");

            let mut per_topic: BTreeMap<String, Vec<u32>> = BTreeMap::new();
            for message in mcap::MessageStream::new(&bytes).expect(&ctx) {
                let message = message.expect(&ctx);
                let channel = &message.channel;
                let schema = channel.schema.as_ref().expect("schema");
                per_topic
                    .entry(channel.topic.clone())
                    .or_default()
                    .push(message.sequence);
                if channel.topic == "/detections" {
                    assert_eq!(channel.message_encoding, "json");
                    assert_eq!(schema.encoding, "jsonschema");
                    assert_eq!(schema.name, "reachflow.Detections");
                    assert_eq!(&schema.data[..], b"{}");
                    assert!(channel.metadata.is_empty());
                    let v: serde_json::Value =
                        serde_json::from_slice(&message.data).expect("json payload");
                    assert_eq!(v["apples"], serde_json::json!([1, 2]));
                    continue;
                }
                assert_eq!(channel.message_encoding, "cdr", "{ctx}");
                assert_eq!(schema.encoding, "ros2msg");
                let msg_type = MsgType::from_schema_name(&schema.name).expect("known schema");
                let expected_name = if options.short_schema_names {
                    msg_type.short_name()
                } else {
                    msg_type.canonical_name()
                };
                assert_eq!(schema.name, expected_name, "{ctx}");
                assert_eq!(&schema.data[..], msg_type.schema_text().as_bytes());
                if options.channel_metadata {
                    assert_eq!(
                        channel.metadata,
                        BTreeMap::from([("offered_qos_profiles".to_owned(), String::new())])
                    );
                } else {
                    assert!(channel.metadata.is_empty());
                }
                let endianness = payload_endianness(&message.data);
                assert_eq!(endianness, Some(options.endianness), "{ctx}");
                decode_check(&schema.name, &message.data, &pixels).expect(&ctx);
            }
            let expected_seq: Vec<u32> = (0..FRAMES as u32).collect();
            assert_eq!(per_topic.len(), 6, "{ctx}");
            for (topic, seqs) in &per_topic {
                assert_eq!(seqs, &expected_seq, "{ctx}: {topic}");
            }

            // Summary present or absent.
            let summary = mcap::read::Summary::read(&bytes).expect(&ctx);
            if options.summary {
                let summary = summary.expect("summary");
                assert_eq!(summary.channels.len(), 6, "{ctx}");
                // One schema per type, even with two CameraInfo channels.
                assert_eq!(summary.schemas.len(), 5, "{ctx}");
                let stats = summary.stats.expect("stats");
                assert_eq!(stats.message_count, 6 * FRAMES);
                assert_eq!(summary.metadata_indexes.len(), 1);
                assert_eq!(summary.chunk_indexes.is_empty(), !options.chunked, "{ctx}");
            } else {
                assert!(summary.is_none(), "{ctx}");
            }

            // Top-level records: chunks or bare messages, the header profile, metadata.
            let mut top_messages = 0;
            let mut chunks = 0;
            let mut schemas_in_data = 0;
            let mut metadata = Vec::new();
            let mut profile = None;
            for record in mcap::read::LinearReader::new(&bytes).expect(&ctx) {
                match record.expect(&ctx) {
                    Record::Header(h) => profile = Some((h.profile, h.library)),
                    Record::Message { .. } => top_messages += 1,
                    Record::Chunk { .. } => chunks += 1,
                    Record::Schema { .. } => schemas_in_data += 1,
                    Record::Metadata(m) => metadata.push(m),
                    _ => {}
                }
            }
            assert_eq!(profile, Some(("ros2".to_owned(), "reachflow".to_owned())));
            assert_eq!(metadata.len(), 1);
            assert_eq!(metadata[0].name, "session");
            assert_eq!(
                metadata[0].metadata.get("name").map(String::as_str),
                Some("orchard-row-7")
            );
            if options.chunked {
                assert_eq!(top_messages, 0, "{ctx}");
                assert!(chunks >= 2, "{ctx}");
            } else {
                assert_eq!(top_messages, 6 * FRAMES, "{ctx}");
                assert_eq!(chunks, 0, "{ctx}");
                // Schemas in the data section only, once each (the summary repeats them).
                let expected = if options.summary { 10 } else { 5 };
                assert_eq!(schemas_in_data, expected, "{ctx}");
            }
        }
    }

    #[test]
    fn small_chunk_size_makes_many_chunks() {
        let options = Ros2WriterOptions {
            chunk_size: Some(64),
            ..Ros2WriterOptions::default()
        };
        let small = write_file(&options).bytes;
        let default = write_file(&Ros2WriterOptions::default()).bytes;
        let count = |bytes: &[u8]| {
            mcap::read::Summary::read(bytes)
                .expect("summary")
                .expect("present")
                .chunk_indexes
                .len()
        };
        assert!(
            count(&small) > count(&default),
            "{} vs {}",
            count(&small),
            count(&default)
        );
    }

    /// The byte order announced by a CDR payload's header.
    fn payload_endianness(payload: &[u8]) -> Option<Endianness> {
        CdrReader::new(payload).ok().map(|r| r.endianness())
    }
}
