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
//!
//! [`CdrError`]: super::cdr::CdrError

mod codec;
mod schema;
mod types;

pub use schema::{
    CAMERA_INFO_SCHEMA, COMPRESSED_IMAGE_SCHEMA, IMAGE_SCHEMA, MsgType, TF_MESSAGE_SCHEMA,
};
pub use types::{
    CameraInfo, CompressedImage, Header, Image, Quaternion, RegionOfInterest, TfMessage, Time,
    Transform, TransformStamped, Vector3,
};
