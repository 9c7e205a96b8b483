//! Pass 1: index a session file — every message walked once, only the CDR headers it needs
//! decoded (stamps, encodings, sizes, calibration, /tf_static) — and its transforms chosen.

use std::path::Path;

use super::*;
use crate::io::mcap_scan::{self, Event, Mode, WalkError};
use crate::io::ros2::{self, MsgType};

pub(super) fn map_file(path: &Path) -> Result<memmap2::Mmap, ReadError> {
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
pub(super) fn guarded<T>(
    file: &Path,
    f: impl FnOnce() -> Result<T, ReadError>,
) -> Result<T, ReadError> {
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
    let mut config: Option<String> = None;
    // The first `session` metadata record that names no session (a damaged `name` key, say).
    let mut nameless: Option<u64> = None;
    let mut rgb: Vec<(String, MsgMeta)> = Vec::new();
    let mut depth: Vec<(String, MsgMeta)> = Vec::new();
    // Colour and depth messages whose CDR did not decode, stamped with their log times.
    let mut lost_rgb: Vec<(String, MsgMeta)> = Vec::new();
    let mut lost_depth: Vec<(String, MsgMeta)> = Vec::new();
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
            Event::Metadata {
                name,
                entries,
                offset,
            } => {
                if name == "session" {
                    if let Some(c) = entries.get("config").filter(|c| !c.is_empty()) {
                        config = Some(c.clone());
                    }
                    match entries.get("name").filter(|n| !n.is_empty()) {
                        Some(n) => session_name = Some(n.clone()),
                        None => {
                            nameless = nameless.or(Some(offset));
                            bad_messages.push(mcap_scan::Damage {
                                offset,
                                bytes: 0,
                                records: 1,
                                what: format!(
                                    "the `session` metadata record at byte {offset} names no \
                                     session: it has no `name` entry (damaged?)"
                                ),
                            });
                        }
                    }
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
        // The message was read; what is lost is one record (its bytes, in a chunk, are not the
        // file's to count).
        let bad = |what: String| mcap_scan::Damage {
            offset: m.offset,
            bytes: 0,
            records: 1,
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
                    let meta = MsgMeta {
                        ordinal: m.ordinal,
                        offset: m.offset,
                        rank,
                        stamp_ns: lt,
                        log_time_ns: lt,
                        encoding: String::new(),
                        width: None,
                        height: None,
                        bytes: m.data.len() as u64,
                        msg_type,
                    };
                    let list = if role == RoleKind::Rgb {
                        &mut lost_rgb
                    } else {
                        &mut lost_depth
                    };
                    list.push((m.channel.topic.clone(), meta));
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
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "session".into());
    if session_name.is_none() {
        // A name the file meant to give may have been lost with a damaged metadata record:
        // the fallback is said at that place, not taken silently.
        let damaged = report
            .lost_metadata
            .first()
            .copied()
            .into_iter()
            .chain(nameless)
            .min();
        if let Some(at) = damaged {
            bad_messages.push(mcap_scan::Damage {
                offset: at,
                bytes: 0,
                records: 0,
                what: format!(
                    "the session is named `{stem}` after its file, not by its `session` \
                     metadata record: the metadata record at byte {at} is damaged"
                ),
            });
        }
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
    let lost_frames = frames_lost(
        on_topic(lost_rgb, &rgb_topic),
        on_topic(lost_depth, &depth_topic),
        opts.sync_tolerance_ms,
    );
    gt.sort_unstable();
    for f in &mut frames {
        let stamp = rgb[f.rgb].stamp_ns;
        let k = gt.partition_point(|g| g.0 < stamp);
        f.gt = gt.get(k).filter(|g| g.0 == stamp).map(|g| g.1);
    }
    let tf = pick_transform(&transforms);
    let depth_tf = pick_depth_transform(&transforms);
    let session = session_name.unwrap_or(stem);
    Ok(SessionIndex {
        config,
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
        lost_frames,
        time_range,
    })
}

/// The lost messages of one role on the topic its messages are taken from (`topic`; when none
/// of its messages decoded, the best-ranked topic among the lost), sorted by stamp.
fn on_topic(mut lost: Vec<(String, MsgMeta)>, topic: &str) -> Vec<MsgMeta> {
    if topic.is_empty() {
        return choose_topic(lost).1;
    }
    lost.retain(|(t, _)| t == topic);
    choose_topic(lost).1
}

/// Frames lost to colour and depth messages whose CDR did not decode (each stamped with its log
/// time, as its header stamp went with it): one for each such message, but one for a colour and
/// a depth message that pair by log time, the two halves of one frame.
fn frames_lost(rgb: Vec<MsgMeta>, depth: Vec<MsgMeta>, sync_tolerance_ms: f64) -> u64 {
    let (both, _) = pair(&rgb, &depth, sync_tolerance_ms);
    (rgb.len() + depth.len() - both.len()) as u64
}

pub(super) fn with_hint(what: String, mode: Mode) -> String {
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
