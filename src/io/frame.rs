//! A decoded frame, the unit frame stages work on.
//!
//! The runner decodes each paired frame once ([`decode`]) and hands the same [`Frame`] to every
//! frame stage of the partition; stages say which images they need, so a stage that only reads
//! depth never pays for JPEG decoding.

use std::sync::Arc;

use super::cdr::CdrError;
use super::mcap_reader::RawFrame;
use super::ros2::{self, MsgType};
use crate::image::{self, DepthImage, ImageError, RgbImage};

/// Which images a frame stage needs decoded.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Needs {
    /// The colour image.
    pub rgb: bool,
    /// The depth image.
    pub depth: bool,
    /// The simulator's ground truth (when the bag has it).
    pub gt: bool,
}

impl Needs {
    /// Both needs together.
    pub fn union(self, o: Needs) -> Needs {
        Needs {
            rgb: self.rgb || o.rgb,
            depth: self.depth || o.depth,
            gt: self.gt || o.gt,
        }
    }
}

/// One frame with the images its stages need.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Session name.
    pub session: Arc<str>,
    /// Frame number in the session.
    pub frame: u32,
    /// The colour image, when needed.
    pub rgb: Option<RgbImage>,
    /// The depth image, when needed.
    pub depth: Option<DepthImage>,
    /// Ground truth, when needed and present.
    pub gt: Option<super::ground_truth::GtFrame>,
}

/// Why a frame could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// The CDR envelope did not decode.
    #[error("frame {frame}: {role} message does not decode: {what}")]
    Cdr {
        /// Frame number.
        frame: u32,
        /// `colour` or `depth`.
        role: &'static str,
        /// What is wrong.
        what: String,
    },
    /// The ground-truth message did not parse.
    #[error("frame {frame}: {source}")]
    GroundTruth {
        /// Frame number.
        frame: u32,
        /// What is wrong with it.
        #[source]
        source: super::ground_truth::GroundTruthError,
    },
    /// The image inside did not decode.
    #[error("frame {frame}: {source}")]
    Image {
        /// Frame number.
        frame: u32,
        /// The image error.
        source: ImageError,
    },
}

/// Decode the images `needs` asks for.
pub fn decode(session: Arc<str>, raw: &RawFrame, needs: Needs) -> Result<Frame, FrameError> {
    decode_reusing(session, raw, needs, Vec::new())
}

/// [`decode`], with the pixels of an earlier frame's colour image to decode a JPEG into (see
/// [`image::decode_rgb_compressed_into`]).
pub fn decode_reusing(
    session: Arc<str>,
    raw: &RawFrame,
    needs: Needs,
    spare: Vec<u8>,
) -> Result<Frame, FrameError> {
    let frame = raw.frame;
    let cdr = |role: &'static str| {
        move |e: CdrError| FrameError::Cdr {
            frame,
            role,
            what: e.to_string(),
        }
    };
    let img = |source| FrameError::Image { frame, source };
    let rgb = if needs.rgb {
        Some(match raw.rgb.0 {
            MsgType::CompressedImage => {
                let m = ros2::CompressedImage::decode(&raw.rgb.1).map_err(cdr("colour"))?;
                image::decode_rgb_compressed_into(&m.format, m.data, spare).map_err(img)?
            }
            _ => {
                let m = ros2::Image::decode(&raw.rgb.1).map_err(cdr("colour"))?;
                image::decode_rgb_raw(&m.encoding, m.width, m.height, m.step, m.data)
                    .map_err(img)?
            }
        })
    } else {
        None
    };
    let depth = if needs.depth {
        Some(match raw.depth.0 {
            MsgType::CompressedImage => {
                let m = ros2::CompressedImage::decode(&raw.depth.1).map_err(cdr("depth"))?;
                image::decode_depth_compressed(&m.format, m.data).map_err(img)?
            }
            _ => {
                let m = ros2::Image::decode(&raw.depth.1).map_err(cdr("depth"))?;
                image::decode_depth_raw(
                    &m.encoding,
                    m.width,
                    m.height,
                    m.step,
                    m.is_bigendian != 0,
                    m.data,
                )
                .map_err(img)?
            }
        })
    } else {
        None
    };
    let gt = match (&raw.gt, needs.gt) {
        (Some(data), true) => Some(
            super::ground_truth::parse(data)
                .map_err(|source| FrameError::GroundTruth { frame, source })?,
        ),
        _ => None,
    };
    Ok(Frame {
        session,
        frame,
        rgb,
        depth,
        gt,
    })
}
