//! ROS 2 MCAP sessions: index a file (pass 1), then stream its paired frames (pass 2).
//!
//! Pass 1 ([`index_file`]) walks every message once, decodes only the CDR headers it needs
//! (stamps, encodings, sizes, calibration, /tf_static) and pairs colour with depth by stamp. The
//! frames table is built from that index alone, so replay never decodes an image. Pass 2
//! ([`stream_frames`]) walks the file again and hands each paired frame's two payloads to a
//! callback, holding only frames whose partner has not arrived yet: memory stays bounded by the
//! pairing window, not the file. Each file is read behind an error boundary: damage becomes a
//! [`ReadError`] (or counted loss in recover mode), never a panic.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use thiserror::Error;

use super::mcap_scan::{self, Event, Mode, WalkError, WalkReport};
use super::ros2::{self, MsgType};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// How to read a session.
#[derive(Debug, Clone)]
pub struct ReadOptions {
    /// Topics per role.
    pub topics: Topics,
    /// Fail on damage, or recover what is intact.
    pub mode: Mode,
    /// Pairing tolerance in milliseconds.
    pub sync_tolerance_ms: f64,
}

/// Why a session could not be read.
#[derive(Debug, Error)]
pub enum ReadError {
    /// The file could not be opened or mapped.
    #[error("cannot read {}: {source}", file.display())]
    Io {
        /// The file.
        file: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is damaged at `offset` (and the mode is `fail`).
    #[error("{}: corrupt at byte {offset}: {what}", file.display())]
    Corrupt {
        /// The file.
        file: PathBuf,
        /// Byte offset of the damaged record.
        offset: u64,
        /// What is wrong.
        what: String,
    },
    /// The file is intact but not what the source was configured for.
    #[error("{}: {what}", file.display())]
    Content {
        /// The file.
        file: PathBuf,
        /// What is wrong and what would fix it.
        what: String,
    },
    /// A bug: reading panicked. Caught so one bad file can't take the run down silently.
    #[error("internal error while reading {}: {what}; please report this with the file", file.display())]
    Panic {
        /// The file.
        file: PathBuf,
        /// The panic message.
        what: String,
    },
}

/// The role a topic plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RoleKind {
    /// Colour images.
    Rgb,
    /// Depth images.
    Depth,
    /// Colour calibration.
    RgbInfo,
    /// Depth calibration.
    DepthInfo,
    /// Static transforms.
    Tf,
    /// Simulator ground truth (JSON).
    Gt,
}

impl RoleKind {
    /// Lower-case name used in tables.
    pub fn name(self) -> &'static str {
        match self {
            RoleKind::Rgb => "rgb",
            RoleKind::Depth => "depth",
            RoleKind::RgbInfo => "rgb_info",
            RoleKind::DepthInfo => "depth_info",
            RoleKind::Tf => "tf",
            RoleKind::Gt => "ground_truth",
        }
    }
}

/// Metadata of one image message, from its CDR header.
#[derive(Debug, Clone, PartialEq)]
pub struct MsgMeta {
    /// Position of the message in the walk (stable for a file).
    pub ordinal: u64,
    /// Byte offset of the record that holds it.
    pub offset: u64,
    /// Preference rank of its topic in the role's list.
    pub rank: usize,
    /// Header stamp in ns.
    pub stamp_ns: i64,
    /// MCAP log time in ns.
    pub log_time_ns: i64,
    /// `format` of a CompressedImage, or `encoding` of an Image.
    pub encoding: String,
    /// Pixel width, when known without decoding pixels.
    pub width: Option<u32>,
    /// Pixel height, when known without decoding pixels.
    pub height: Option<u32>,
    /// Payload bytes (the image data, not the CDR envelope).
    pub bytes: u64,
    /// The ROS message type.
    pub msg_type: MsgType,
}

/// Topics per role. Each role lists accepted topics in order of preference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Topics {
    /// Colour images: sensor_msgs/CompressedImage (JPEG/PNG) or sensor_msgs/Image (bgr8/rgb8).
    #[schemars(length(min = 1))]
    pub rgb: Vec<String>,
    /// Depth images: sensor_msgs/Image 16UC1 (mm), 32FC1 (m), or CompressedImage `16UC1; png compressed`.
    #[schemars(length(min = 1))]
    pub depth: Vec<String>,
    /// Colour camera calibration (sensor_msgs/CameraInfo).
    pub rgb_info: Vec<String>,
    /// Depth camera calibration (sensor_msgs/CameraInfo).
    pub depth_info: Vec<String>,
    /// Static transforms (tf2_msgs/TFMessage), for `arm_base` → colour optical frame.
    pub tf: Vec<String>,
    /// Simulator ground truth (JSON, one message per colour frame); absent in real bags.
    pub ground_truth: Vec<String>,
}

impl Default for Topics {
    fn default() -> Self {
        let v = |s: &[&str]| s.iter().map(|t| t.to_string()).collect();
        Self {
            rgb: v(&[
                "/kinect2/hd/image_color/compressed",
                "/kinect2/hd/image_color",
            ]),
            depth: v(&[
                "/kinect2/sd/image_depth",
                "/kinect2/sd/image_depth/compressed",
            ]),
            rgb_info: v(&["/kinect2/hd/camera_info"]),
            depth_info: v(&["/kinect2/sd/camera_info"]),
            tf: v(&["/tf_static"]),
            ground_truth: v(&[crate::io::ground_truth::TOPIC]),
        }
    }
}

pub use crate::geometry::Intrinsics;

/// A transform from /tf_static: translation (m) and rotation quaternion (x, y, z, w).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Extrinsic {
    /// Translation in metres.
    pub t: [f64; 3],
    /// Rotation as x, y, z, w.
    pub q: [f64; 4],
}

/// A colour message paired with a depth message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FramePair {
    /// Index into [`SessionIndex::rgb`].
    pub rgb: usize,
    /// Index into [`SessionIndex::depth`].
    pub depth: usize,
    /// depth stamp − colour stamp, in ms.
    pub dt_ms: f64,
    /// Walk ordinal of the ground-truth message for this colour frame, when the bag has one.
    pub gt: Option<u64>,
}

/// A colour or depth message without a partner.
#[derive(Debug, Clone, PartialEq)]
pub struct Unpaired {
    /// `rgb` or `depth`.
    pub role: RoleKind,
    /// Its header stamp.
    pub stamp_ns: i64,
    /// Distance to the nearest message of the other role, if there is any.
    pub nearest_dt_ms: Option<f64>,
}

/// Everything pass 1 learns about one session.
#[derive(Debug, Clone)]
pub struct SessionIndex {
    /// Session name (metadata record `session`/`name`, else the file stem).
    pub session: String,
    /// The file.
    pub file: PathBuf,
    /// File size.
    pub file_bytes: u64,
    /// Colour topic used.
    pub rgb_topic: String,
    /// Depth topic used.
    pub depth_topic: String,
    /// Colour messages on the chosen topic, sorted by stamp.
    pub rgb: Vec<MsgMeta>,
    /// Depth messages on the chosen topic, sorted by stamp.
    pub depth: Vec<MsgMeta>,
    /// Colour calibration.
    pub rgb_info: Option<Intrinsics>,
    /// Depth calibration.
    pub depth_info: Option<Intrinsics>,
    /// `arm_base` → colour optical frame, when /tf_static has it.
    pub tf: Option<Extrinsic>,
    /// Colour optical ← depth optical frame (`p_rgb = R·p_depth + t`), when /tf_static has it.
    pub depth_tf: Option<Extrinsic>,
    /// Paired frames in colour-stamp order; the position is the frame number.
    pub frames: Vec<FramePair>,
    /// Messages left without a partner.
    pub unpaired: Vec<Unpaired>,
    /// What the walk read and lost.
    pub report: WalkReport,
    /// Role messages whose CDR payload did not decode (recover mode).
    pub lost_messages: u64,
    /// First and last log time.
    pub time_range: Option<(i64, i64)>,
}

impl SessionIndex {
    /// Bytes, chunks and messages lost, for the manifest and stderr.
    pub fn lost(&self) -> (u64, u64, u64) {
        (
            self.report.lost_bytes(),
            self.report.lost_chunks,
            self.lost_messages,
        )
    }
}

fn map_file(path: &Path) -> Result<memmap2::Mmap, ReadError> {
    let io = |source| ReadError::Io {
        file: path.to_path_buf(),
        source,
    };
    let f = std::fs::File::open(path).map_err(io)?;
    let len = f.metadata().map_err(io)?.len();
    if len == 0 {
        return Err(ReadError::Corrupt {
            file: path.to_path_buf(),
            offset: 0,
            what: "the file is empty".into(),
        });
    }
    // SAFETY: the file is opened read-only; reachflow does not modify inputs while reading, and
    // a concurrent external truncation is the documented hazard of memory-mapped reads.
    unsafe { memmap2::Mmap::map(&f) }.map_err(io)
}

/// Run `f` behind a panic boundary, turning a panic into [`ReadError::Panic`].
fn guarded<T>(file: &Path, f: impl FnOnce() -> Result<T, ReadError>) -> Result<T, ReadError> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(p) => {
            let what = p
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            Err(ReadError::Panic {
                file: file.to_path_buf(),
                what,
            })
        }
    }
}

fn role_of(topics: &Topics, topic: &str) -> Option<(RoleKind, usize)> {
    let lists = [
        (RoleKind::Rgb, &topics.rgb),
        (RoleKind::Depth, &topics.depth),
        (RoleKind::RgbInfo, &topics.rgb_info),
        (RoleKind::DepthInfo, &topics.depth_info),
        (RoleKind::Tf, &topics.tf),
        (RoleKind::Gt, &topics.ground_truth),
    ];
    for (role, list) in lists {
        if let Some(rank) = list.iter().position(|t| t == topic) {
            return Some((role, rank));
        }
    }
    None
}

fn accepted_types(role: RoleKind) -> &'static str {
    match role {
        RoleKind::Rgb => "sensor_msgs/msg/CompressedImage or sensor_msgs/msg/Image",
        RoleKind::Depth => "sensor_msgs/msg/Image or sensor_msgs/msg/CompressedImage",
        RoleKind::RgbInfo | RoleKind::DepthInfo => "sensor_msgs/msg/CameraInfo",
        RoleKind::Tf => "tf2_msgs/msg/TFMessage",
        RoleKind::Gt => "JSON",
    }
}

fn type_fits(role: RoleKind, t: MsgType) -> bool {
    match role {
        RoleKind::Rgb | RoleKind::Depth => {
            matches!(t, MsgType::CompressedImage | MsgType::Image)
        }
        RoleKind::RgbInfo | RoleKind::DepthInfo => t == MsgType::CameraInfo,
        RoleKind::Tf => t == MsgType::TfMessage,
        RoleKind::Gt => false,
    }
}

/// Decoded header fields of an image message.
struct ImageHeader {
    stamp_ns: i64,
    encoding: String,
    width: Option<u32>,
    height: Option<u32>,
    bytes: u64,
}

/// A stamp whose nanoseconds are out of their range is a damaged header, not a time: it would
/// leave the image unpaired, and no later table could say why.
fn checked_stamp(stamp: ros2::Time) -> Result<i64, String> {
    if stamp.nanosec >= 1_000_000_000 {
        return Err(format!(
            "header stamp has nanosec {}, beyond 999999999",
            stamp.nanosec
        ));
    }
    Ok(stamp.to_ns())
}

fn image_header(t: MsgType, data: &[u8]) -> Result<ImageHeader, String> {
    match t {
        MsgType::CompressedImage => {
            let m = ros2::CompressedImage::decode(data).map_err(|e| e.to_string())?;
            let size = crate::image::compressed_size(m.data);
            Ok(ImageHeader {
                stamp_ns: checked_stamp(m.header.stamp)?,
                encoding: m.format.clone(),
                width: size.map(|s| s.0),
                height: size.map(|s| s.1),
                bytes: m.data.len() as u64,
            })
        }
        MsgType::Image => {
            let m = ros2::Image::decode(data).map_err(|e| e.to_string())?;
            Ok(ImageHeader {
                stamp_ns: checked_stamp(m.header.stamp)?,
                encoding: m.encoding.clone(),
                width: Some(m.width),
                height: Some(m.height),
                bytes: m.data.len() as u64,
            })
        }
        _ => Err("not an image".into()),
    }
}

/// Pass 1: index one session file.
pub fn index_file(path: &Path, opts: &ReadOptions) -> Result<SessionIndex, ReadError> {
    index_file_with(path, opts, true)
}

/// [`index_file`], with the file's chunks decompressed in parallel (`chunks_in_parallel`) or
/// one after another (for one of several files indexed at once, which already use the cores).
pub fn index_file_with(
    path: &Path,
    opts: &ReadOptions,
    chunks_in_parallel: bool,
) -> Result<SessionIndex, ReadError> {
    guarded(path, || index_inner(path, opts, chunks_in_parallel))
}

fn index_inner(
    path: &Path,
    opts: &ReadOptions,
    chunks_in_parallel: bool,
) -> Result<SessionIndex, ReadError> {
    let map = map_file(path)?;
    let buf: &[u8] = &map;
    let file = path.to_path_buf();
    let mut session_name: Option<String> = None;
    let mut rgb: Vec<(String, MsgMeta)> = Vec::new();
    let mut depth: Vec<(String, MsgMeta)> = Vec::new();
    let mut rgb_info: Option<(usize, Intrinsics)> = None;
    let mut depth_info: Option<(usize, Intrinsics)> = None;
    let mut transforms: Vec<ros2::TransformStamped> = Vec::new();
    let mut lost_messages = 0u64;
    let mut bad_messages: Vec<mcap_scan::Damage> = Vec::new();
    let mut fatal: Option<ReadError> = None;
    let mut time_range: Option<(i64, i64)> = None;
    let mut seen_topics: std::collections::BTreeSet<String> = std::collections::BTreeSet::new();
    let mut gt: Vec<(i64, u64)> = Vec::new();

    let mut visit = |ev: Event<'_>| -> Result<(), String> {
        let m = match ev {
            Event::Metadata { name, entries } => {
                if name == "session"
                    && let Some(n) = entries.get("name")
                {
                    session_name = Some(n.clone());
                }
                return Ok(());
            }
            Event::Message(m) => m,
        };
        let lt = m.log_time as i64;
        time_range = Some(match time_range {
            None => (lt, lt),
            Some((a, b)) => (a.min(lt), b.max(lt)),
        });
        if !seen_topics.contains(&m.channel.topic) {
            seen_topics.insert(m.channel.topic.clone());
        }
        let Some((role, rank)) = role_of(&opts.topics, &m.channel.topic) else {
            return Ok(());
        };
        let schema_name = m
            .channel
            .schema
            .as_ref()
            .map(|s| s.name.as_str())
            .unwrap_or("");
        if role == RoleKind::Gt {
            // JSON ground truth, keyed by the colour stamp it describes (its log time).
            if m.channel.message_encoding == "json" {
                gt.push((lt, m.ordinal));
            }
            return Ok(());
        }
        let msg_type = MsgType::from_schema_name(schema_name).filter(|t| type_fits(role, *t));
        let Some(msg_type) = msg_type else {
            fatal = Some(ReadError::Content {
                file: file.clone(),
                what: format!(
                    "topic `{}` ({} role) has schema `{}`; expected {}",
                    m.channel.topic,
                    role.name(),
                    if schema_name.is_empty() {
                        "(none)"
                    } else {
                        schema_name
                    },
                    accepted_types(role)
                ),
            });
            return Err("stop".into());
        };
        if m.channel.message_encoding != "cdr" {
            fatal = Some(ReadError::Content {
                file: file.clone(),
                what: format!(
                    "topic `{}` has message encoding `{}`; ROS 2 bags use `cdr`",
                    m.channel.topic, m.channel.message_encoding
                ),
            });
            return Err("stop".into());
        }
        let bad = |what: String| mcap_scan::Damage {
            offset: m.offset,
            bytes: m.data.len() as u64,
            what: format!("{} message on `{}`: {what}", role.name(), m.channel.topic),
        };
        match role {
            RoleKind::Rgb | RoleKind::Depth => match image_header(msg_type, m.data) {
                Ok(h) => {
                    let meta = MsgMeta {
                        ordinal: m.ordinal,
                        offset: m.offset,
                        rank,
                        stamp_ns: h.stamp_ns,
                        log_time_ns: lt,
                        encoding: h.encoding,
                        width: h.width,
                        height: h.height,
                        bytes: h.bytes,
                        msg_type,
                    };
                    let list = if role == RoleKind::Rgb {
                        &mut rgb
                    } else {
                        &mut depth
                    };
                    list.push((m.channel.topic.clone(), meta));
                }
                Err(e) => {
                    lost_messages += 1;
                    bad_messages.push(bad(e));
                }
            },
            RoleKind::RgbInfo | RoleKind::DepthInfo => match ros2::CameraInfo::decode(m.data) {
                Ok(ci) => {
                    let k = ci.k;
                    let intr = Intrinsics {
                        width: ci.width,
                        height: ci.height,
                        fx: k[0],
                        fy: k[4],
                        cx: k[2],
                        cy: k[5],
                    };
                    // Calibration that cannot place a pixel is passed over: ROS drivers publish
                    // K all zero for an uncalibrated camera, which is no damage, and a valid
                    // message of a lower-ranked topic may follow.
                    if !intr.is_valid() {
                        return Ok(());
                    }
                    let slot = if role == RoleKind::RgbInfo {
                        &mut rgb_info
                    } else {
                        &mut depth_info
                    };
                    if slot.is_none_or(|(r, _)| rank < r) {
                        *slot = Some((rank, intr));
                    }
                }
                Err(e) => {
                    lost_messages += 1;
                    bad_messages.push(bad(e.to_string()));
                }
            },
            RoleKind::Tf => match ros2::TfMessage::decode(m.data) {
                Ok(tf) => {
                    // A transform that is no rotation (a zero or non-finite quaternion) or no
                    // place is damage here, where its byte is known.
                    let mut not_poses = Vec::new();
                    for t in tf.transforms {
                        let (v, q) = (&t.transform.translation, &t.transform.rotation);
                        let (tv, qv) = ([v.x, v.y, v.z], [q.x, q.y, q.z, q.w]);
                        // The test the calibration itself applies later; the transform is kept
                        // either way, so that the one chosen is the same (and gives no pose).
                        if crate::geometry::Pose::from_tq(tv, qv).is_none() {
                            not_poses.push(format!(
                                "transform {} → {} is not a pose (translation {tv:?}, \
                                 quaternion {qv:?})",
                                t.header.frame_id, t.child_frame_id,
                            ));
                        }
                        transforms.push(t);
                    }
                    if !not_poses.is_empty() {
                        lost_messages += 1;
                        bad_messages.push(bad(not_poses.join("; ")));
                    }
                }
                Err(e) => {
                    lost_messages += 1;
                    bad_messages.push(bad(e.to_string()));
                }
            },
            RoleKind::Gt => {} // handled above, before the CDR checks
        }
        Ok(())
    };

    let walked = if chunks_in_parallel {
        mcap_scan::walk_parallel(buf, opts.mode, &mut visit)
    } else {
        mcap_scan::walk(buf, opts.mode, &mut visit)
    };
    if let Some(e) = fatal {
        return Err(e);
    }
    let mut report = match walked {
        Ok(r) => r,
        Err(WalkError::Corrupt { offset, what }) => {
            return Err(ReadError::Corrupt {
                file,
                offset,
                what: with_hint(what, opts.mode),
            });
        }
        Err(WalkError::Visitor(what)) => return Err(ReadError::Content { file, what }),
    };
    if let Some(first) = bad_messages.first()
        && opts.mode == Mode::Fail
    {
        return Err(ReadError::Corrupt {
            file,
            offset: first.offset,
            what: with_hint(first.what.clone(), opts.mode),
        });
    }
    report.damage.extend(bad_messages);
    report.damage.sort_by_key(|d| d.offset);

    let (rgb_topic, rgb) = choose_topic(rgb);
    let (depth_topic, depth) = choose_topic(depth);
    if (rgb.is_empty() || depth.is_empty()) && report.damage.is_empty() {
        let (role, list) = if rgb.is_empty() {
            ("colour", &opts.topics.rgb)
        } else {
            ("depth", &opts.topics.depth)
        };
        let has = if seen_topics.is_empty() {
            "no messages on channels it defines".to_string()
        } else {
            seen_topics.iter().cloned().collect::<Vec<_>>().join(", ")
        };
        let orphans = match report.orphan_messages {
            0 => String::new(),
            n => format!(
                "; {n} messages refer to channels the file never defines (a damaged or unknown \
                 record where their channel should be; see `reachflow inspect`)"
            ),
        };
        return Err(ReadError::Content {
            file,
            what: format!(
                "no {role} messages on {}; the file has {has} (set `topics:` in the source){orphans}",
                list.join(", "),
            ),
        });
    }
    let (mut frames, unpaired) = pair(&rgb, &depth, opts.sync_tolerance_ms);
    gt.sort_unstable();
    for f in &mut frames {
        let stamp = rgb[f.rgb].stamp_ns;
        let k = gt.partition_point(|g| g.0 < stamp);
        f.gt = gt.get(k).filter(|g| g.0 == stamp).map(|g| g.1);
    }
    let tf = pick_transform(&transforms);
    let depth_tf = pick_depth_transform(&transforms);
    let session = session_name.unwrap_or_else(|| {
        path.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "session".into())
    });
    Ok(SessionIndex {
        session,
        file_bytes: buf.len() as u64,
        file,
        rgb_topic,
        depth_topic,
        rgb,
        depth,
        rgb_info: rgb_info.map(|x| x.1),
        depth_info: depth_info.map(|x| x.1),
        tf,
        depth_tf,
        frames,
        unpaired,
        report,
        lost_messages,
        time_range,
    })
}

fn with_hint(what: String, mode: Mode) -> String {
    match mode {
        Mode::Fail => format!("{what} (set `on_corrupt: recover` to use the intact part)"),
        Mode::Recover => what,
    }
}

/// Keep the messages of the best-ranked topic present, sorted by stamp.
fn choose_topic(mut msgs: Vec<(String, MsgMeta)>) -> (String, Vec<MsgMeta>) {
    let Some(best) = msgs.iter().map(|(_, m)| m.rank).min() else {
        return (String::new(), Vec::new());
    };
    msgs.retain(|(_, m)| m.rank == best);
    let topic = msgs.first().map(|(t, _)| t.clone()).unwrap_or_default();
    let mut v: Vec<MsgMeta> = msgs.into_iter().map(|(_, m)| m).collect();
    v.sort_by_key(|m| (m.stamp_ns, m.ordinal));
    (topic, v)
}

fn pick_transform(ts: &[ros2::TransformStamped]) -> Option<Extrinsic> {
    let want = ts
        .iter()
        .find(|t| {
            t.header.frame_id == "arm_base" && t.child_frame_id.ends_with("rgb_optical_frame")
        })
        .or_else(|| ts.iter().find(|t| t.header.frame_id == "arm_base"))?;
    let tr = &want.transform;
    Some(Extrinsic {
        t: [tr.translation.x, tr.translation.y, tr.translation.z],
        q: [tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w],
    })
}

/// The colour ← depth transform: a /tf_static entry between the colour optical frame and the
/// depth (`ir` or `depth`) optical frame, in either direction (inverted when published as
/// depth ← colour).
fn pick_depth_transform(ts: &[ros2::TransformStamped]) -> Option<Extrinsic> {
    let is_rgb = |f: &str| f.ends_with("rgb_optical_frame");
    let is_depth = |f: &str| f.ends_with("ir_optical_frame") || f.ends_with("depth_optical_frame");
    let to_ext = |t: &ros2::TransformStamped| Extrinsic {
        t: [
            t.transform.translation.x,
            t.transform.translation.y,
            t.transform.translation.z,
        ],
        q: [
            t.transform.rotation.x,
            t.transform.rotation.y,
            t.transform.rotation.z,
            t.transform.rotation.w,
        ],
    };
    if let Some(t) = ts
        .iter()
        .find(|t| is_rgb(&t.header.frame_id) && is_depth(&t.child_frame_id))
    {
        return Some(to_ext(t));
    }
    let t = ts
        .iter()
        .find(|t| is_depth(&t.header.frame_id) && is_rgb(&t.child_frame_id))?;
    let e = to_ext(t);
    let inv = crate::geometry::Pose::from_tq(e.t, e.q)?.inverse().0;
    let q = inv.rotation.quaternion();
    let v = inv.translation.vector;
    Some(Extrinsic {
        t: [v.x, v.y, v.z],
        q: [q.i, q.j, q.k, q.w],
    })
}

impl SessionIndex {
    /// The session's camera calibration as geometry types (invalid values become `None`).
    pub fn calib(&self) -> crate::geometry::SessionCalib {
        use crate::geometry::Pose;
        crate::geometry::SessionCalib {
            rgb: self.rgb_info.filter(|k| k.is_valid()),
            depth: self.depth_info.filter(|k| k.is_valid()),
            arm_from_rgb: self.tf.and_then(|e| Pose::from_tq(e.t, e.q)),
            rgb_from_depth: self.depth_tf.and_then(|e| Pose::from_tq(e.t, e.q)),
        }
    }
}

fn nearest(sorted: &[MsgMeta], stamp: i64) -> Option<(usize, i64)> {
    let i = sorted.partition_point(|m| m.stamp_ns < stamp);
    let mut best: Option<(usize, i64)> = None;
    for j in [i.wrapping_sub(1), i] {
        if let Some(m) = sorted.get(j) {
            let d = m.stamp_ns.saturating_sub(stamp);
            if best.is_none_or(|(_, bd)| d.saturating_abs() < bd.saturating_abs()) {
                best = Some((j, d));
            }
        }
    }
    best
}

/// Pair colour with depth: candidate pairs are each message's nearest neighbours of the other
/// role within tolerance (two per message, so the work stays linear even when stamps repeat),
/// taken greedily by smallest |Δt| so each message is used once (deterministic; ties by colour
/// order).
pub fn pair(rgb: &[MsgMeta], depth: &[MsgMeta], tol_ms: f64) -> (Vec<FramePair>, Vec<Unpaired>) {
    let tol_ns = if tol_ms.is_finite() && tol_ms > 0.0 {
        (tol_ms * 1e6).min(1e15) as i64
    } else {
        0
    };
    let mut cands: Vec<(i64, usize, usize)> = Vec::new();
    let mut consider = |i: usize, j: usize| {
        let d = depth[j]
            .stamp_ns
            .saturating_sub(rgb[i].stamp_ns)
            .saturating_abs();
        if d <= tol_ns {
            cands.push((d, i, j));
        }
    };
    for (i, r) in rgb.iter().enumerate() {
        let lb = depth.partition_point(|d| d.stamp_ns < r.stamp_ns);
        for j in [lb.wrapping_sub(1), lb] {
            if j < depth.len() {
                consider(i, j);
            }
        }
    }
    for (j, d) in depth.iter().enumerate() {
        let lb = rgb.partition_point(|r| r.stamp_ns < d.stamp_ns);
        for i in [lb.wrapping_sub(1), lb] {
            if i < rgb.len() {
                consider(i, j);
            }
        }
    }
    cands.sort_unstable();
    cands.dedup();
    let mut rgb_used = vec![false; rgb.len()];
    let mut depth_used = vec![false; depth.len()];
    let mut frames = Vec::new();
    for (_, i, j) in cands {
        if !rgb_used[i] && !depth_used[j] {
            rgb_used[i] = true;
            depth_used[j] = true;
            frames.push(FramePair {
                rgb: i,
                depth: j,
                dt_ms: depth[j].stamp_ns.saturating_sub(rgb[i].stamp_ns) as f64 / 1e6,
                gt: None,
            });
        }
    }
    frames.sort_by_key(|f| (rgb[f.rgb].stamp_ns, f.rgb));
    let mut unpaired = Vec::new();
    for (i, r) in rgb.iter().enumerate().filter(|(i, _)| !rgb_used[*i]) {
        let _ = i;
        unpaired.push(Unpaired {
            role: RoleKind::Rgb,
            stamp_ns: r.stamp_ns,
            nearest_dt_ms: nearest(depth, r.stamp_ns).map(|(_, d)| d as f64 / 1e6),
        });
    }
    for (_, d) in depth.iter().enumerate().filter(|(j, _)| !depth_used[*j]) {
        unpaired.push(Unpaired {
            role: RoleKind::Depth,
            stamp_ns: d.stamp_ns,
            nearest_dt_ms: nearest(rgb, d.stamp_ns).map(|(_, x)| -(x as f64) / 1e6),
        });
    }
    (frames, unpaired)
}

/// The two payloads of one paired frame, as serialized CDR messages.
#[derive(Debug, Clone)]
pub struct RawFrame {
    /// Frame number in the session.
    pub frame: u32,
    /// The colour message (CDR) and its type.
    pub rgb: (MsgType, Vec<u8>),
    /// The depth message (CDR) and its type.
    pub depth: (MsgType, Vec<u8>),
    /// Byte offsets of the records holding the colour and depth messages.
    pub offsets: (u64, u64),
    /// The ground-truth message (JSON), when the bag has one for this frame.
    pub gt: Option<Vec<u8>>,
}

/// Pass 2: walk the file again and call `on_frame` for every paired frame, in file order of
/// completion. Holds only frames still waiting for their partner.
pub fn stream_frames(
    index: &SessionIndex,
    mode: Mode,
    on_frame: &mut dyn FnMut(RawFrame) -> Result<(), String>,
) -> Result<(), ReadError> {
    guarded(&index.file, || stream_inner(index, mode, on_frame))
}

/// Most payload bytes held while waiting for partners during streaming (bounded memory).
pub const MAX_PENDING_BYTES: usize = 512 << 20;

/// The payloads of a frame gathered so far: colour, depth, ground truth.
#[derive(Default)]
struct Partial {
    rgb: Option<Vec<u8>>,
    depth: Option<Vec<u8>>,
    gt: Option<Vec<u8>>,
}

fn stream_inner(
    index: &SessionIndex,
    mode: Mode,
    on_frame: &mut dyn FnMut(RawFrame) -> Result<(), String>,
) -> Result<(), ReadError> {
    let map = map_file(&index.file)?;
    // ordinal -> (frame, part: 0 colour, 1 depth, 2 ground truth)
    let mut needed: HashMap<u64, (u32, u8)> = HashMap::with_capacity(index.frames.len() * 3);
    for (n, f) in index.frames.iter().enumerate() {
        needed.insert(index.rgb[f.rgb].ordinal, (n as u32, 0));
        needed.insert(index.depth[f.depth].ordinal, (n as u32, 1));
        if let Some(g) = f.gt {
            needed.insert(g, (n as u32, 2));
        }
    }
    let mut pending: HashMap<u32, Partial> = HashMap::new();
    let mut pending_bytes = 0usize;
    let mut visit = |ev: Event<'_>| -> Result<(), String> {
        let Event::Message(m) = ev else {
            return Ok(());
        };
        let Some(&(frame, part)) = needed.get(&m.ordinal) else {
            return Ok(());
        };
        let pair = &index.frames[frame as usize];
        let slot = pending.entry(frame).or_default();
        pending_bytes += m.data.len();
        match part {
            0 => slot.rgb = Some(m.data.to_vec()),
            1 => slot.depth = Some(m.data.to_vec()),
            _ => slot.gt = Some(m.data.to_vec()),
        }
        if pending_bytes > MAX_PENDING_BYTES {
            return Err(format!(
                "more than {} MiB of colour/depth messages wait for their partners; the file's \
                 colour and depth messages are too far apart in log order to stream",
                MAX_PENDING_BYTES >> 20
            ));
        }
        let complete =
            slot.rgb.is_some() && slot.depth.is_some() && (pair.gt.is_none() || slot.gt.is_some());
        if complete
            && let Some(Partial {
                rgb: Some(r),
                depth: Some(d),
                gt,
            }) = pending.remove(&frame)
        {
            pending_bytes =
                pending_bytes.saturating_sub(r.len() + d.len() + gt.as_ref().map_or(0, Vec::len));
            on_frame(RawFrame {
                frame,
                rgb: (index.rgb[pair.rgb].msg_type, r),
                depth: (index.depth[pair.depth].msg_type, d),
                offsets: (index.rgb[pair.rgb].offset, index.depth[pair.depth].offset),
                gt,
            })?;
        }
        Ok(())
    };
    match mcap_scan::walk(&map, mode, &mut visit) {
        Ok(_) => Ok(()),
        Err(WalkError::Corrupt { offset, what }) => Err(ReadError::Corrupt {
            file: index.file.clone(),
            offset,
            what: with_hint(what, mode),
        }),
        Err(WalkError::Visitor(what)) => Err(ReadError::Content {
            file: index.file.clone(),
            what,
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta(stamp_ns: i64, ordinal: u64) -> MsgMeta {
        MsgMeta {
            ordinal,
            offset: 0,
            rank: 0,
            stamp_ns,
            log_time_ns: stamp_ns,
            encoding: String::new(),
            width: None,
            height: None,
            bytes: 0,
            msg_type: MsgType::Image,
        }
    }

    #[test]
    fn pairs_nearest_within_tolerance_each_message_once() {
        let ms = 1_000_000;
        let rgb: Vec<MsgMeta> = [0, 66, 133, 200]
            .iter()
            .enumerate()
            .map(|(i, &t)| meta(t * ms, i as u64))
            .collect();
        let depth: Vec<MsgMeta> = [3, 70, 160]
            .iter()
            .enumerate()
            .map(|(i, &t)| meta(t * ms, 10 + i as u64))
            .collect();
        let (frames, unpaired) = pair(&rgb, &depth, 20.0);
        let got: Vec<(usize, usize)> = frames.iter().map(|f| (f.rgb, f.depth)).collect();
        assert_eq!(
            got,
            vec![(0, 0), (1, 1)],
            "160 ms is 27 ms from 133: beyond 20 ms"
        );
        assert_eq!(unpaired.len(), 3);
        assert_eq!(frames[0].dt_ms, 3.0);
    }

    #[test]
    fn equal_stamps_and_absurd_tolerances_stay_linear_and_never_overflow() {
        let rgb: Vec<MsgMeta> = (0..20_000).map(|i| meta(0, i)).collect();
        let depth: Vec<MsgMeta> = (0..20_000).map(|i| meta(0, 100_000 + i)).collect();
        let (frames, unpaired) = pair(&rgb, &depth, 20.0);
        assert_eq!(frames.len() * 2 + unpaired.len(), 40_000);
        let far = vec![meta(i64::MIN, 0), meta(i64::MAX, 1)];
        for tol in [f64::INFINITY, f64::NAN, -5.0, 1e300] {
            let (f, u) = pair(&far, &far, tol);
            assert_eq!(f.len() * 2 + u.len(), 4);
        }
    }
}
