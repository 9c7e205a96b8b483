//! Finding apples in colour images: the detectors behind the `detect` stage.
//!
//! A detector turns one [`RgbImage`](crate::image::RgbImage) into [`Detection`]s in colour
//! pixels. `color` segments apple colours at reduced resolution and splits touching apples (its
//! [`refine`] and [`next_row`] passes use the depth image); `onnx`
//! runs a YOLOv8/YOLO11-format model with tract. Both share [`boxes`] (IoU, NMS); the colour
//! detector and its depth passes share `mask` (morphology, labelling and the distance
//! transform on the reduced grid).

pub mod boxes;
pub mod color;
mod mask;
pub mod next_row;
pub mod onnx;
pub mod refine;

pub use boxes::{Detection, iou, nms};
