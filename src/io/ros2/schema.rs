//! The MCAP schema of each top-level message: its name in both spellings ([`MsgType`]) and
//! its complete `ros2msg` text (the `*_SCHEMA` constants).

use std::fmt;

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
