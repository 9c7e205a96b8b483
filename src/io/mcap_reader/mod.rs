//! ROS 2 MCAP sessions: index a file (pass 1), then stream its paired frames (pass 2).
//!
//! Pass 1 ([`index_file`]) walks every message once, decodes only the CDR headers it needs
//! (stamps, encodings, sizes, calibration, /tf_static) and pairs colour with depth by stamp. The
//! frames table is built from that index alone, so replay never decodes an image. Pass 2
//! ([`stream_frames`]) walks the file again and hands each paired frame's two payloads to a
//! callback, holding only frames whose partner has not arrived yet: memory stays bounded by the
//! pairing window, not the file. Each file is read behind an error boundary: damage becomes a
//! [`ReadError`] (or counted loss in recover mode), never a panic.

use std::path::PathBuf;

use thiserror::Error;

use super::mcap_scan::{Mode, WalkReport};
use super::ros2::MsgType;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

mod index;
mod pair;
mod stream;

pub use index::{index_file, index_file_with};
pub use pair::pair;
pub use stream::{RawFrame, stream_frames};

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
    /// Session name (metadata record `session`/`name`, else the file stem; when a damaged
    /// metadata record may have named it, the fallback is a place in the report's damage).
    pub session: String,
    /// The orchard configuration it was recorded in (metadata record `session`/`config`), when
    /// the file says.
    pub config: Option<String>,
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
    /// Frames those messages cost: one for each colour or depth message of the session's topics,
    /// but one for a colour and a depth message logged within `sync_tolerance_ms` of each other
    /// (the two halves of one frame, paired by log time: their stamps are lost with them).
    pub lost_frames: u64,
    /// First and last log time.
    pub time_range: Option<(i64, i64)>,
}

impl SessionIndex {
    /// Bytes (of the file), chunks, messages (whose CDR did not decode, or whose record inside
    /// a chunk did not parse) and frames lost, for the manifest and stderr.
    pub fn lost(&self) -> (u64, u64, u64, u64) {
        (
            self.report.lost_bytes(),
            self.report.lost_chunks,
            self.lost_messages + self.report.lost_message_records,
            self.lost_frames,
        )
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
