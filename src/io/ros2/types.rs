//! The message structs, field for field as in the ROS 2 `.msg` definitions.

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
}

/// `std_msgs/msg/Header`: time stamp and coordinate frame of stamped data.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Default)]
pub struct Header {
    /// Acquisition time of the data.
    pub stamp: Time,
    /// Coordinate frame the data is expressed in.
    pub frame_id: String,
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

/// `geometry_msgs/msg/Transform`: a rigid transform between two frames.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Transform {
    /// Translation of the child frame's origin in the parent frame.
    pub translation: Vector3,
    /// Rotation of the child frame relative to the parent frame.
    pub rotation: Quaternion,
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
}

/// `tf2_msgs/msg/TFMessage`: a batch of transforms, as published on `/tf` and `/tf_static`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
