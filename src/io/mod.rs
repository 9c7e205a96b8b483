//! Reading and writing recorded data.
//!
//! - [`mcap_scan`]: offset-aware record walk over MCAP files, with damage recovery.
//! - [`mcap_reader`]: ROS 2 sessions — index (pass 1) and paired-frame streaming (pass 2).
//! - [`cdr`], [`ros2`]: the CDR codec and the ROS 2 messages reachflow reads and writes.
//! - [`ros2_writer`]: writing ROS 2 profile MCAP files (tests, the simulator, `import`).
//! - [`ground_truth`]: the simulator's per-frame apple list on `/sim/apples`.
//! - [`frame`]: the decoded frame frame stages receive (images through [`crate::image`]).
//! - [`folders`]: Kinect image folders, their calibration files, lossless import into MCAP.

pub mod cdr;
pub mod folders;
pub mod frame;
pub mod ground_truth;
pub mod mcap_reader;
pub mod mcap_scan;
pub mod ros2;
pub mod ros2_writer;
