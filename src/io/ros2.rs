//! The ROS 2 message types reachflow reads from and writes to MCAP files, with their CDR
//! codecs and `ros2msg` schema texts.
//!
//! # Contract
//!
//! * Field order, types and names follow the ROS 2 Humble `.msg` definitions exactly;
//!   nested types are written inline, as CDR does.
//! * `encode(&self, Endianness)` returns a complete CDR payload (encapsulation header
//!   included) and cannot fail. `decode(&[u8])` accepts either byte order and returns a
//!   [`CdrError`] for any malformed, truncated or corrupt input; it never panics and never
//!   allocates more than the input could describe.
//! * Images ([`CompressedImage`], [`Image`]) borrow their pixel data from the payload
//!   (zero copy); every other field is owned.
//! * The `*_SCHEMA` constants hold the complete message definitions in the `ros2msg`
//!   encoding as rosbag2's MCAP storage writes them: the type's own `.msg` text first,
//!   then every dependency (depth first, dependencies of one type in sorted order, each
//!   once) preceded by a newline, a line of 80 `=` and a line `MSG: <name>`, where
//!   `<name>` is the type as the referencing field spells it (`std_msgs/Header`,
//!   `builtin_interfaces/Time`, `sensor_msgs/RegionOfInterest`, ...). Comments and blank
//!   lines of the original `.msg` files are stripped; fields, constants and defaults are
//!   kept.

use super::cdr::{CdrError, CdrReader, CdrWriter, Endianness};
use std::fmt;

/// `builtin_interfaces/msg/Time`: a ROS time stamp.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, PartialOrd, Ord)]
pub struct Time {
    /// Seconds since the epoch (or since the clock's origin).
    pub sec: i32,
    /// Nanoseconds within the second, normally in `0..1_000_000_000`.
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the epoch. Exact for every `sec`/`nanosec` pair (no overflow,
    /// also when `nanosec` is out of its nominal range).
    pub fn to_ns(&self) -> i64 {
        i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec)
    }

    /// The time `ns` nanoseconds after the epoch, with `nanosec` in `0..1_000_000_000`
    /// (negative times round the seconds down). Times outside the `int32` seconds range
    /// (before 1901 or after 2038) saturate at its ends.
    pub fn from_ns(ns: i64) -> Self {
        let sec = ns.div_euclid(1_000_000_000);
        let nanosec = ns.rem_euclid(1_000_000_000);
        match (i32::try_from(sec), u32::try_from(nanosec)) {
            (Ok(sec), Ok(nanosec)) => Self { sec, nanosec },
            _ if sec < 0 => Self {
                sec: i32::MIN,
                nanosec: 0,
            },
            _ => Self {
                sec: i32::MAX,
                nanosec: 999_999_999,
            },
        }
    }

    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }

    /// Reads the fields from `r`.
    pub fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            sec: r.i32()?,
            nanosec: r.u32()?,
        })
    }
}

/// `std_msgs/msg/Header`: time stamp and coordinate frame of stamped data.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Default)]
pub struct Header {
    /// Acquisition time of the data.
    pub stamp: Time,
    /// Coordinate frame the data is expressed in.
    pub frame_id: String,
}

impl Header {
    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        self.stamp.write_cdr(w);
        w.string(&self.frame_id);
    }

    /// Reads the fields from `r`.
    pub fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            stamp: Time::read_cdr(r)?,
            frame_id: r.string()?.to_owned(),
        })
    }
}

/// `sensor_msgs/msg/CompressedImage`: an encoded (JPEG, PNG, ...) image, borrowing its
/// bytes from the payload it was decoded from.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct CompressedImage<'a> {
    /// Acquisition time and optical frame of the camera.
    pub header: Header,
    /// Image format, e.g. `jpeg`, `png`, or `rgb8; jpeg compressed bgr8`.
    pub format: String,
    /// The compressed image file bytes.
    pub data: &'a [u8],
}

impl<'a> CompressedImage<'a> {
    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        self.header.write_cdr(w);
        w.string(&self.format);
        w.bytes(self.data);
    }

    /// Reads the fields from `r`, borrowing `data`.
    pub fn read_cdr(r: &mut CdrReader<'a>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read_cdr(r)?,
            format: r.string()?.to_owned(),
            data: r.bytes()?,
        })
    }

    /// Encodes the message as a complete CDR payload.
    pub fn encode(&self, endianness: Endianness) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(endianness, self.data.len().saturating_add(128));
        self.write_cdr(&mut w);
        w.finish()
    }

    /// Decodes a complete CDR payload, borrowing `data` from it.
    pub fn decode(payload: &'a [u8]) -> Result<Self, CdrError> {
        Self::read_cdr(&mut CdrReader::new(payload)?)
    }
}

/// `sensor_msgs/msg/Image`: an uncompressed image, borrowing its pixels from the payload
/// it was decoded from.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Image<'a> {
    /// Acquisition time and optical frame of the camera.
    pub header: Header,
    /// Number of rows.
    pub height: u32,
    /// Number of columns.
    pub width: u32,
    /// Pixel encoding, e.g. `rgb8`, `16UC1`, `32FC1`.
    pub encoding: String,
    /// Non-zero if multi-byte pixel values are big-endian.
    pub is_bigendian: u8,
    /// Length of one row in bytes.
    pub step: u32,
    /// Pixel bytes, `step * height` of them in a well-formed message.
    pub data: &'a [u8],
}

impl<'a> Image<'a> {
    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        self.header.write_cdr(w);
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.encoding);
        w.u8(self.is_bigendian);
        w.u32(self.step);
        w.bytes(self.data);
    }

    /// Reads the fields from `r`, borrowing `data`.
    pub fn read_cdr(r: &mut CdrReader<'a>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read_cdr(r)?,
            height: r.u32()?,
            width: r.u32()?,
            encoding: r.string()?.to_owned(),
            is_bigendian: r.u8()?,
            step: r.u32()?,
            data: r.bytes()?,
        })
    }

    /// Encodes the message as a complete CDR payload.
    pub fn encode(&self, endianness: Endianness) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(endianness, self.data.len().saturating_add(128));
        self.write_cdr(&mut w);
        w.finish()
    }

    /// Decodes a complete CDR payload, borrowing `data` from it.
    pub fn decode(payload: &'a [u8]) -> Result<Self, CdrError> {
        Self::read_cdr(&mut CdrReader::new(payload)?)
    }
}

/// `sensor_msgs/msg/RegionOfInterest`: a sub-window of the full camera resolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct RegionOfInterest {
    /// Leftmost pixel of the ROI.
    pub x_offset: u32,
    /// Topmost pixel of the ROI.
    pub y_offset: u32,
    /// Height of the ROI.
    pub height: u32,
    /// Width of the ROI.
    pub width: u32,
    /// Whether a distinct rectified ROI should be computed from this raw ROI.
    pub do_rectify: bool,
}

impl RegionOfInterest {
    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        w.u32(self.x_offset);
        w.u32(self.y_offset);
        w.u32(self.height);
        w.u32(self.width);
        w.bool(self.do_rectify);
    }

    /// Reads the fields from `r`.
    pub fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            x_offset: r.u32()?,
            y_offset: r.u32()?,
            height: r.u32()?,
            width: r.u32()?,
            do_rectify: r.bool()?,
        })
    }
}

/// `sensor_msgs/msg/CameraInfo`: calibration and geometry of a camera.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CameraInfo {
    /// Acquisition time and optical frame of the camera.
    pub header: Header,
    /// Image height the camera was calibrated with.
    pub height: u32,
    /// Image width the camera was calibrated with.
    pub width: u32,
    /// Distortion model, e.g. `plumb_bob` or `rational_polynomial`.
    pub distortion_model: String,
    /// Distortion parameters; their number depends on the model.
    pub d: Vec<f64>,
    /// Intrinsic matrix of the raw image, 3x3 row-major.
    pub k: [f64; 9],
    /// Rectification matrix (stereo only), 3x3 row-major.
    pub r: [f64; 9],
    /// Projection matrix of the rectified image, 3x4 row-major.
    pub p: [f64; 12],
    /// Horizontal binning (0 and 1 both mean none).
    pub binning_x: u32,
    /// Vertical binning (0 and 1 both mean none).
    pub binning_y: u32,
    /// Region of interest in full-resolution coordinates.
    pub roi: RegionOfInterest,
}

impl CameraInfo {
    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        self.header.write_cdr(w);
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.distortion_model);
        w.f64_seq(&self.d);
        w.f64_array(&self.k);
        w.f64_array(&self.r);
        w.f64_array(&self.p);
        w.u32(self.binning_x);
        w.u32(self.binning_y);
        self.roi.write_cdr(w);
    }

    /// Reads the fields from `r`.
    pub fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read_cdr(r)?,
            height: r.u32()?,
            width: r.u32()?,
            distortion_model: r.string()?.to_owned(),
            d: r.f64_seq()?,
            k: r.f64_array()?,
            r: r.f64_array()?,
            p: r.f64_array()?,
            binning_x: r.u32()?,
            binning_y: r.u32()?,
            roi: RegionOfInterest::read_cdr(r)?,
        })
    }
}

/// `geometry_msgs/msg/Vector3`: a free vector in 3-space.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Vector3 {
    /// X component.
    pub x: f64,
    /// Y component.
    pub y: f64,
    /// Z component.
    pub z: f64,
}

impl Vector3 {
    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        w.f64(self.x);
        w.f64(self.y);
        w.f64(self.z);
    }

    /// Reads the fields from `r`.
    pub fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            x: r.f64()?,
            y: r.f64()?,
            z: r.f64()?,
        })
    }
}

/// `geometry_msgs/msg/Quaternion`: an orientation. Defaults to the identity (`w = 1`), as
/// in the `.msg` definition.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quaternion {
    /// X component.
    pub x: f64,
    /// Y component.
    pub y: f64,
    /// Z component.
    pub z: f64,
    /// W (scalar) component.
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

impl Quaternion {
    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        w.f64(self.x);
        w.f64(self.y);
        w.f64(self.z);
        w.f64(self.w);
    }

    /// Reads the fields from `r`.
    pub fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            x: r.f64()?,
            y: r.f64()?,
            z: r.f64()?,
            w: r.f64()?,
        })
    }
}

/// `geometry_msgs/msg/Transform`: a rigid transform between two frames.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Transform {
    /// Translation of the child frame's origin in the parent frame.
    pub translation: Vector3,
    /// Rotation of the child frame relative to the parent frame.
    pub rotation: Quaternion,
}

impl Transform {
    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        self.translation.write_cdr(w);
        self.rotation.write_cdr(w);
    }

    /// Reads the fields from `r`.
    pub fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            translation: Vector3::read_cdr(r)?,
            rotation: Quaternion::read_cdr(r)?,
        })
    }
}

/// `geometry_msgs/msg/TransformStamped`: the transform from `header.frame_id` to
/// `child_frame_id` at `header.stamp`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TransformStamped {
    /// Time stamp and parent frame.
    pub header: Header,
    /// Frame the transform points to.
    pub child_frame_id: String,
    /// The transform itself.
    pub transform: Transform,
}

impl TransformStamped {
    /// A pure translation (identity rotation) from `parent` to `child`, in metres.
    pub fn translation(stamp: Time, parent: &str, child: &str, t: [f64; 3]) -> Self {
        Self {
            header: Header {
                stamp,
                frame_id: parent.into(),
            },
            child_frame_id: child.into(),
            transform: Transform {
                translation: Vector3 {
                    x: t[0],
                    y: t[1],
                    z: t[2],
                },
                rotation: Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 1.0,
                },
            },
        }
    }

    /// Smallest possible encoded size (two empty strings with zero length, no padding):
    /// stamp 8 + two string lengths 8 + seven `float64` 56. Guards the sequence count of
    /// [`TfMessage`].
    const MIN_ENCODED_LEN: usize = 8 + 4 + 4 + 7 * 8;

    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        self.header.write_cdr(w);
        w.string(&self.child_frame_id);
        self.transform.write_cdr(w);
    }

    /// Reads the fields from `r`.
    pub fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read_cdr(r)?,
            child_frame_id: r.string()?.to_owned(),
            transform: Transform::read_cdr(r)?,
        })
    }
}

/// `tf2_msgs/msg/TFMessage`: a batch of transforms, as published on `/tf` and `/tf_static`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}

impl TfMessage {
    /// Appends the fields to `w`.
    ///
    /// # Panics
    ///
    /// If there are more than `u32::MAX` transforms.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        w.seq_len(self.transforms.len());
        for t in &self.transforms {
            t.write_cdr(w);
        }
    }

    /// Reads the fields from `r`.
    pub fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let count = r.seq_len_min(TransformStamped::MIN_ENCODED_LEN)?;
        let mut transforms = Vec::with_capacity(count);
        for _ in 0..count {
            transforms.push(TransformStamped::read_cdr(r)?);
        }
        Ok(Self { transforms })
    }
}

/// Implements `encode`/`decode` for message types that own all their fields.
macro_rules! owned_codec {
    ($($ty:ident),* $(,)?) => {
        $(
            impl $ty {
                /// Encodes the message as a complete CDR payload (encapsulation header
                /// included).
                pub fn encode(&self, endianness: Endianness) -> Vec<u8> {
                    let mut w = CdrWriter::new(endianness);
                    self.write_cdr(&mut w);
                    w.finish()
                }

                /// Decodes a complete CDR payload in either byte order. Trailing bytes
                /// after the last field are ignored.
                pub fn decode(payload: &[u8]) -> Result<Self, CdrError> {
                    Self::read_cdr(&mut CdrReader::new(payload)?)
                }
            }
        )*
    };
}

owned_codec!(
    Time,
    Header,
    RegionOfInterest,
    CameraInfo,
    Vector3,
    Quaternion,
    Transform,
    TransformStamped,
    TfMessage,
);

/// A line of 80 `=` followed by `MSG: <name>`, preceded by the newline rosbag2 inserts.
macro_rules! dependency {
    ($name:literal) => {
        concat!(
            "\n",
            "================================================================================\n",
            "MSG: ",
            $name,
            "\n"
        )
    };
}

macro_rules! time_msg {
    () => {
        "int32 sec\nuint32 nanosec\n"
    };
}

macro_rules! header_msg {
    () => {
        "builtin_interfaces/Time stamp\nstring frame_id\n"
    };
}

macro_rules! header_deps {
    () => {
        concat!(
            dependency!("std_msgs/Header"),
            header_msg!(),
            dependency!("builtin_interfaces/Time"),
            time_msg!()
        )
    };
}

/// Complete `ros2msg` definition of `sensor_msgs/msg/CompressedImage`.
pub const COMPRESSED_IMAGE_SCHEMA: &str = concat!(
    "std_msgs/Header header\n",
    "string format\n",
    "uint8[] data\n",
    header_deps!()
);

/// Complete `ros2msg` definition of `sensor_msgs/msg/Image`.
pub const IMAGE_SCHEMA: &str = concat!(
    "std_msgs/Header header\n",
    "uint32 height\n",
    "uint32 width\n",
    "string encoding\n",
    "uint8 is_bigendian\n",
    "uint32 step\n",
    "uint8[] data\n",
    header_deps!()
);

/// Complete `ros2msg` definition of `sensor_msgs/msg/CameraInfo`.
pub const CAMERA_INFO_SCHEMA: &str = concat!(
    "std_msgs/Header header\n",
    "uint32 height\n",
    "uint32 width\n",
    "string distortion_model\n",
    "float64[] d\n",
    "float64[9] k\n",
    "float64[9] r\n",
    "float64[12] p\n",
    "uint32 binning_x\n",
    "uint32 binning_y\n",
    "RegionOfInterest roi\n",
    dependency!("sensor_msgs/RegionOfInterest"),
    "uint32 x_offset\n",
    "uint32 y_offset\n",
    "uint32 height\n",
    "uint32 width\n",
    "bool do_rectify\n",
    header_deps!()
);

/// Complete `ros2msg` definition of `tf2_msgs/msg/TFMessage`.
pub const TF_MESSAGE_SCHEMA: &str = concat!(
    "geometry_msgs/TransformStamped[] transforms\n",
    dependency!("geometry_msgs/TransformStamped"),
    "std_msgs/Header header\n",
    "string child_frame_id\n",
    "Transform transform\n",
    dependency!("geometry_msgs/Transform"),
    "Vector3 translation\n",
    "Quaternion rotation\n",
    dependency!("geometry_msgs/Quaternion"),
    "float64 x 0\n",
    "float64 y 0\n",
    "float64 z 0\n",
    "float64 w 1\n",
    dependency!("geometry_msgs/Vector3"),
    "float64 x\n",
    "float64 y\n",
    "float64 z\n",
    header_deps!()
);

/// The top-level ROS 2 message types reachflow understands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum MsgType {
    /// `sensor_msgs/msg/CompressedImage`
    CompressedImage,
    /// `sensor_msgs/msg/Image`
    Image,
    /// `sensor_msgs/msg/CameraInfo`
    CameraInfo,
    /// `tf2_msgs/msg/TFMessage`
    TfMessage,
}

impl MsgType {
    /// Every variant, in declaration order.
    pub const ALL: [MsgType; 4] = [
        MsgType::CompressedImage,
        MsgType::Image,
        MsgType::CameraInfo,
        MsgType::TfMessage,
    ];

    /// Recognises an MCAP schema name in either the ROS 2 form (`sensor_msgs/msg/Image`)
    /// or the short form (`sensor_msgs/Image`) some writers use. Matching is exact
    /// (case-sensitive, no surrounding whitespace).
    pub fn from_schema_name(name: &str) -> Option<MsgType> {
        Self::ALL
            .into_iter()
            .find(|t| t.canonical_name() == name || t.short_name() == name)
    }

    /// The ROS 2 type name, `package/msg/Type`.
    pub const fn canonical_name(self) -> &'static str {
        match self {
            MsgType::CompressedImage => "sensor_msgs/msg/CompressedImage",
            MsgType::Image => "sensor_msgs/msg/Image",
            MsgType::CameraInfo => "sensor_msgs/msg/CameraInfo",
            MsgType::TfMessage => "tf2_msgs/msg/TFMessage",
        }
    }

    /// The short type name, `package/Type`.
    pub const fn short_name(self) -> &'static str {
        match self {
            MsgType::CompressedImage => "sensor_msgs/CompressedImage",
            MsgType::Image => "sensor_msgs/Image",
            MsgType::CameraInfo => "sensor_msgs/CameraInfo",
            MsgType::TfMessage => "tf2_msgs/TFMessage",
        }
    }

    /// The complete `ros2msg` definition stored as the MCAP schema data.
    pub const fn schema_text(self) -> &'static str {
        match self {
            MsgType::CompressedImage => COMPRESSED_IMAGE_SCHEMA,
            MsgType::Image => IMAGE_SCHEMA,
            MsgType::CameraInfo => CAMERA_INFO_SCHEMA,
            MsgType::TfMessage => TF_MESSAGE_SCHEMA,
        }
    }
}

impl fmt::Display for MsgType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.canonical_name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BOTH: [Endianness; 2] = [Endianness::Little, Endianness::Big];

    fn header(frame: &str) -> Header {
        Header {
            stamp: Time {
                sec: 1_700_000_123,
                nanosec: 456_789,
            },
            frame_id: frame.to_owned(),
        }
    }

    fn camera_info() -> CameraInfo {
        CameraInfo {
            header: header("camera_color_optical_frame"),
            height: 480,
            width: 640,
            distortion_model: "plumb_bob".to_owned(),
            d: vec![0.1, -0.2, 0.001, 0.002, 0.05],
            k: [615.0, 0.0, 320.5, 0.0, 615.5, 240.25, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [
                615.0, 0.0, 320.5, 0.0, 0.0, 615.5, 240.25, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
            binning_x: 1,
            binning_y: 2,
            roi: RegionOfInterest {
                x_offset: 3,
                y_offset: 4,
                height: 5,
                width: 6,
                do_rectify: true,
            },
        }
    }

    fn tf_message() -> TfMessage {
        TfMessage {
            transforms: vec![
                TransformStamped {
                    header: header("world"),
                    child_frame_id: "arm".to_owned(),
                    transform: Transform {
                        translation: Vector3 {
                            x: 1.0,
                            y: -2.0,
                            z: 0.5,
                        },
                        rotation: Quaternion {
                            x: 0.0,
                            y: 0.0,
                            z: std::f64::consts::FRAC_1_SQRT_2,
                            w: std::f64::consts::FRAC_1_SQRT_2,
                        },
                    },
                },
                TransformStamped {
                    header: header("arm"),
                    child_frame_id: "gripper_x".to_owned(),
                    transform: Transform::default(),
                },
            ],
        }
    }

    /// Deterministic xorshift64 so the fuzz-ish tests need no `rand`.
    struct XorShift(u64);

    impl XorShift {
        fn next(&mut self) -> u64 {
            let mut x = self.0;
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            self.0 = x;
            x
        }
    }

    #[test]
    fn time_ns_conversions() {
        let t = Time {
            sec: 12,
            nanosec: 345,
        };
        assert_eq!(t.to_ns(), 12_000_000_345);
        assert_eq!(Time::from_ns(12_000_000_345), t);
        assert_eq!(
            Time::from_ns(-1),
            Time {
                sec: -1,
                nanosec: 999_999_999
            }
        );
        assert_eq!(Time::from_ns(-1).to_ns(), -1);
        assert_eq!(Time::from_ns(i64::MAX).sec, i32::MAX);
        assert_eq!(Time::from_ns(i64::MIN).sec, i32::MIN);
        let odd = Time {
            sec: i32::MAX,
            nanosec: u32::MAX,
        };
        assert_eq!(
            odd.to_ns(),
            i64::from(i32::MAX) * 1_000_000_000 + i64::from(u32::MAX)
        );
    }

    #[test]
    fn time_and_header_little_endian_layout() {
        let t = Time {
            sec: 0x0102_0304,
            nanosec: 0x0a0b_0c0d,
        };
        assert_eq!(
            t.encode(Endianness::Little),
            [
                0x00, 0x01, 0x00, 0x00, 0x04, 0x03, 0x02, 0x01, 0x0d, 0x0c, 0x0b, 0x0a
            ]
        );
        let h = Header {
            stamp: Time { sec: 5, nanosec: 7 },
            frame_id: "ab".to_owned(),
        };
        let expected: [u8; 19] = [
            0x00, 0x01, 0x00, 0x00, // encapsulation: CDR_LE
            0x05, 0x00, 0x00, 0x00, // stamp.sec
            0x07, 0x00, 0x00, 0x00, // stamp.nanosec
            0x03, 0x00, 0x00, 0x00, // frame_id length incl. NUL
            b'a', b'b', 0x00, // frame_id
        ];
        assert_eq!(h.encode(Endianness::Little), expected);
        assert_eq!(Header::decode(&expected), Ok(h.clone()));
        let be = h.encode(Endianness::Big);
        assert_eq!(
            be,
            [
                0, 0, 0, 0, 0, 0, 0, 5, 0, 0, 0, 7, 0, 0, 0, 3, b'a', b'b', 0
            ]
        );
        assert_eq!(Header::decode(&be), Ok(h));
    }

    #[test]
    fn compressed_image_round_trip() {
        let data = [0xff_u8, 0xd8, 0xff, 0xe0, 0x00];
        for frame in ["c", "cam", "camera_1"] {
            let msg = CompressedImage {
                header: header(frame),
                format: "jpeg".to_owned(),
                data: &data,
            };
            for e in BOTH {
                let bytes = msg.encode(e);
                assert_eq!(CompressedImage::decode(&bytes), Ok(msg.clone()));
            }
        }
    }

    #[test]
    fn image_round_trip() {
        let pixels: Vec<u8> = (0..=255).collect();
        for encoding in ["rgb8", "mono16", "16UC1", "32FC1"] {
            let msg = Image {
                header: header("depth_optical"),
                height: 8,
                width: 16,
                encoding: encoding.to_owned(),
                is_bigendian: 1,
                step: 32,
                data: &pixels,
            };
            for e in BOTH {
                let bytes = msg.encode(e);
                let back = Image::decode(&bytes).expect("decodes");
                assert_eq!(back, msg);
                // Zero copy: the decoded data points into the payload.
                assert!(bytes.as_ptr_range().contains(&back.data.as_ptr()));
            }
        }
    }

    #[test]
    fn camera_info_round_trip() {
        for e in BOTH {
            let mut msg = camera_info();
            assert_eq!(CameraInfo::decode(&msg.encode(e)), Ok(msg.clone()));
            msg.d.clear();
            msg.distortion_model = "rational_polynomial".to_owned();
            assert_eq!(CameraInfo::decode(&msg.encode(e)), Ok(msg));
        }
    }

    #[test]
    fn camera_info_k_is_eight_aligned() {
        for e in BOTH {
            // frame "cam" (16 body bytes of header), height+width (24), "plumb_bob"
            // (4 + 10 = 38), d count padded to 40..44; k must then pad from 44 to 48.
            let msg = CameraInfo {
                header: header("cam"),
                distortion_model: "plumb_bob".to_owned(),
                d: vec![],
                k: [1.0; 9],
                ..camera_info()
            };
            let bytes = msg.encode(e);
            let mut r = CdrReader::new(&bytes).expect("header");
            Header::read_cdr(&mut r).expect("header");
            r.u32().expect("height");
            r.u32().expect("width");
            r.string().expect("distortion_model");
            assert_eq!(r.f64_seq(), Ok(vec![]));
            assert_eq!(r.position(), 4 + 44);
            r.f64_array::<9>().expect("k");
            let k_start = r.position() - 9 * 8;
            assert_eq!(k_start, 4 + 48);
            assert_eq!((k_start - 4) % 8, 0);
            assert_eq!(bytes.get(4 + 44..4 + 48), Some(&[0u8; 4][..]));
            let one = match e {
                Endianness::Little => 1.0f64.to_le_bytes(),
                Endianness::Big => 1.0f64.to_be_bytes(),
            };
            assert_eq!(bytes.get(k_start..k_start + 8), Some(&one[..]));

            // With a non-empty d, k still starts 8-aligned.
            let msg = camera_info();
            let bytes = msg.encode(e);
            let mut r = CdrReader::new(&bytes).expect("header");
            Header::read_cdr(&mut r).expect("header");
            r.u32().expect("height");
            r.u32().expect("width");
            r.string().expect("distortion_model");
            r.f64_seq().expect("d");
            r.f64_array::<9>().expect("k");
            assert_eq!((r.position() - 9 * 8 - 4) % 8, 0);
        }
    }

    #[test]
    fn tf_message_round_trip() {
        for e in BOTH {
            let msg = tf_message();
            assert_eq!(TfMessage::decode(&msg.encode(e)), Ok(msg));
            let empty = TfMessage::default();
            assert_eq!(TfMessage::decode(&empty.encode(e)), Ok(empty));
        }
    }

    #[test]
    fn trailing_padding_is_ignored() {
        let mut bytes = header("abc").encode(Endianness::Little);
        bytes.extend_from_slice(&[0, 0]);
        assert_eq!(Header::decode(&bytes), Ok(header("abc")));
    }

    #[test]
    fn every_strict_prefix_is_an_error() {
        let pixels = [7u8; 33];
        let image = Image {
            header: header("frame"),
            height: 3,
            width: 11,
            encoding: "mono8".to_owned(),
            is_bigendian: 0,
            step: 11,
            data: &pixels,
        };
        for e in BOTH {
            let info = camera_info().encode(e);
            for n in 0..info.len() {
                assert!(CameraInfo::decode(&info[..n]).is_err(), "prefix {n}");
            }
            let img = image.encode(e);
            for n in 0..img.len() {
                assert!(Image::decode(&img[..n]).is_err(), "prefix {n}");
            }
            let tf = tf_message().encode(e);
            for n in 0..tf.len() {
                assert!(TfMessage::decode(&tf[..n]).is_err(), "prefix {n}");
            }
        }
    }

    #[test]
    fn random_byte_flips_never_panic() {
        let pixels = [1u8, 2, 3, 4, 5, 6];
        let image = Image {
            header: header("f"),
            height: 2,
            width: 3,
            encoding: "mono8".to_owned(),
            is_bigendian: 0,
            step: 3,
            data: &pixels,
        }
        .encode(Endianness::Little);
        let compressed = CompressedImage {
            header: header("frame"),
            format: "png".to_owned(),
            data: &pixels,
        }
        .encode(Endianness::Big);
        let info = camera_info().encode(Endianness::Little);
        let tf = tf_message().encode(Endianness::Big);
        let mut rng = XorShift(0x9e37_79b9_7f4a_7c15);
        let mut outcomes = [0usize; 2];
        for round in 0..400 {
            for original in [&image, &compressed, &info, &tf] {
                let mut bytes = original.clone();
                let flips = 1 + (rng.next() % 4) as usize;
                for _ in 0..flips {
                    let at = (rng.next() % bytes.len() as u64) as usize;
                    if let Some(b) = bytes.get_mut(at) {
                        *b ^= 1 << (rng.next() % 8);
                        if round % 3 == 0 {
                            *b = (rng.next() & 0xff) as u8;
                        }
                    }
                }
                let results = [
                    Image::decode(&bytes).is_ok(),
                    CompressedImage::decode(&bytes).is_ok(),
                    CameraInfo::decode(&bytes).is_ok(),
                    TfMessage::decode(&bytes).is_ok(),
                ];
                for ok in results {
                    outcomes[usize::from(ok)] += 1;
                }
            }
        }
        // Both outcomes occur: flips in padding or payload bytes still decode.
        assert!(outcomes[0] > 0 && outcomes[1] > 0, "{outcomes:?}");
    }

    #[test]
    fn huge_counts_are_errors_without_allocating() {
        for e in BOTH {
            let mut w = CdrWriter::new(e);
            w.u32(u32::MAX);
            let bytes = w.finish();
            let err = TfMessage::decode(&bytes).expect_err("huge transforms count");
            assert!(err.what.contains("sequence length 4294967295"), "{err}");

            // A plausible-looking image whose data length is far too big.
            let mut w = CdrWriter::new(e);
            header("x").write_cdr(&mut w);
            w.u32(1);
            w.u32(1);
            w.string("rgb8");
            w.u8(0);
            w.u32(3);
            w.u32(0xffff_fff0);
            w.u8(1);
            let bytes = w.finish();
            assert!(Image::decode(&bytes).is_err());

            let mut w = CdrWriter::new(e);
            header("x").write_cdr(&mut w);
            w.u32(1);
            w.u32(1);
            w.string("plumb_bob");
            w.u32(500_000_000);
            let bytes = w.finish();
            assert!(CameraInfo::decode(&bytes).is_err());
        }
    }

    #[test]
    fn schema_names_resolve_in_both_forms() {
        for t in MsgType::ALL {
            assert_eq!(MsgType::from_schema_name(t.canonical_name()), Some(t));
            assert_eq!(MsgType::from_schema_name(t.short_name()), Some(t));
            assert_eq!(t.to_string(), t.canonical_name());
        }
        assert_eq!(
            MsgType::from_schema_name("tf2_msgs/TFMessage"),
            Some(MsgType::TfMessage)
        );
        assert_eq!(
            MsgType::from_schema_name("sensor_msgs/msg/Image"),
            Some(MsgType::Image)
        );
        assert_eq!(MsgType::from_schema_name("sensor_msgs/msg/Imu"), None);
        assert_eq!(MsgType::from_schema_name(""), None);
    }

    /// Splits a `ros2msg` text into (dependency name, definition) sections.
    fn sections(text: &str) -> Vec<(String, String)> {
        let separator = format!("\n{}\n", "=".repeat(80));
        let mut out = Vec::new();
        let mut parts = text.split(separator.as_str());
        if let Some(first) = parts.next() {
            out.push((String::new(), first.to_owned()));
        }
        for part in parts {
            let (name_line, body) = part.split_once('\n').expect("MSG line");
            let name = name_line.strip_prefix("MSG: ").expect("MSG: prefix");
            out.push((name.to_owned(), body.to_owned()));
        }
        out
    }

    #[test]
    fn schema_texts_follow_rosbag2_layout() {
        let expected: [(MsgType, &[&str]); 4] = [
            (
                MsgType::CompressedImage,
                &["", "std_msgs/Header", "builtin_interfaces/Time"],
            ),
            (
                MsgType::Image,
                &["", "std_msgs/Header", "builtin_interfaces/Time"],
            ),
            (
                MsgType::CameraInfo,
                &[
                    "",
                    "sensor_msgs/RegionOfInterest",
                    "std_msgs/Header",
                    "builtin_interfaces/Time",
                ],
            ),
            (
                MsgType::TfMessage,
                &[
                    "",
                    "geometry_msgs/TransformStamped",
                    "geometry_msgs/Transform",
                    "geometry_msgs/Quaternion",
                    "geometry_msgs/Vector3",
                    "std_msgs/Header",
                    "builtin_interfaces/Time",
                ],
            ),
        ];
        for (t, names) in expected {
            let text = t.schema_text();
            assert!(text.ends_with('\n'));
            let secs = sections(text);
            let got: Vec<&str> = secs.iter().map(|(n, _)| n.as_str()).collect();
            assert_eq!(got, names, "{t}");
            for (name, body) in &secs {
                assert!(!body.trim().is_empty(), "{t}: empty section {name}");
                for line in body.lines() {
                    let mut words = line.split_whitespace();
                    let (Some(_ty), Some(field)) = (words.next(), words.next()) else {
                        panic!("{t}: malformed line {line:?}");
                    };
                    assert!(
                        field.chars().all(|c| c.is_ascii_lowercase() || c == '_'),
                        "{t}: {line:?}"
                    );
                }
            }
        }
        assert!(COMPRESSED_IMAGE_SCHEMA.starts_with("std_msgs/Header header\nstring format\n"));
        assert!(TF_MESSAGE_SCHEMA.starts_with("geometry_msgs/TransformStamped[] transforms\n\n"));
        assert!(CAMERA_INFO_SCHEMA.contains("\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\n"));
    }
}
