//! `kind: previews` — PNG images of sampled frames for a person to look at (a frame stage).
//!
//! Every `every_n_frames`-th frame of each session (up to `max_per_session`) is written as
//! `<run>/_previews/<id>/<session>/frame_<n>_rgb.png` and `frame_<n>_depth.png`, the depth as a
//! colour map from `min_depth_m` (blue) to `max_depth_m` (red), invalid pixels black. The table
//! lists the files written.

use super::{Kind, Operator, Role};
use std::path::Path;
use std::sync::Arc;

use datafusion::arrow::array::{ArrayRef, RecordBatch, StringBuilder, UInt32Builder};
use datafusion::arrow::datatypes::{DataType, Field, SchemaRef};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{FrameStage, InputTable, SchemaProblem, StageContext, TableDecl};
use crate::io::frame::{Frame, Needs};
use crate::image::{DepthImage, RgbImage};

/// One line for `reachflow stages`.
pub const SUMMARY: &str = "Writes PNG previews of sampled frames (colour, and depth as a colour \
map) under <run>/_previews/<id>/<session>/ and lists them in a table.";

/// Config of a `previews` stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct PreviewsConfig {
    /// Write every n-th frame of a session (frame 0 first).
    #[schemars(range(min = 1))]
    pub every_n_frames: u32,
    /// At most this many frames per session.
    pub max_per_session: u32,
    /// Depth shown as blue, in metres.
    pub min_depth_m: f64,
    /// Depth shown as red, in metres.
    pub max_depth_m: f64,
}

impl Default for PreviewsConfig {
    fn default() -> Self {
        PreviewsConfig {
            every_n_frames: 50,
            max_per_session: 4,
            min_depth_m: 0.5,
            max_depth_m: 4.5,
        }
    }
}

impl PreviewsConfig {
    fn wanted(&self, frame: u32) -> bool {
        let every = self.every_n_frames.max(1);
        frame.is_multiple_of(every) && frame / every < self.max_per_session
    }
}

/// A blue → cyan → green → yellow → red ramp for t in [0, 1].
fn ramp(t: f32) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0) * 4.0;
    let (r, g, b) = match t as u32 {
        0 => (0.0, t, 1.0),
        1 => (0.0, 1.0, 2.0 - t),
        2 => (t - 2.0, 1.0, 0.0),
        _ => (1.0, (4.0 - t).max(0.0), 0.0),
    };
    [(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8]
}

fn depth_colour(d: &DepthImage, lo: f32, hi: f32) -> RgbImage {
    let data =
        d.m.iter()
            .flat_map(|&z| {
                if z <= 0.0 {
                    [0, 0, 0]
                } else {
                    ramp((z - lo) / (hi - lo))
                }
            })
            .collect();
    RgbImage {
        width: d.width,
        height: d.height,
        data,
    }
}

pub(crate) fn write_png(path: &Path, img: &RgbImage) -> Result<(), String> {
    let f = std::fs::File::create(path)
        .map_err(|e| format!("cannot create {}: {e}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(f), img.width, img.height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc
        .write_header()
        .map_err(|e| format!("{}: {e}", path.display()))?;
    w.write_image_data(&img.data)
        .map_err(|e| format!("{}: {e}", path.display()))
}

impl FrameStage for PreviewsConfig {
    fn needs(&self) -> Needs {
        Needs {
            rgb: true,
            depth: true,
            gt: false,
        }
    }

    fn run(
        &self,
        part: &super::Partition<'_>,
        schema: &SchemaRef,
        ctx: &StageContext,
    ) -> Result<RecordBatch, String> {
        let frames = part.frames;
        let picked: Vec<&Frame> = frames.iter().filter(|f| self.wanted(f.frame)).collect();
        let written: Vec<Result<(String, String), String>> = picked
            .par_iter()
            .map(|f| {
                let dir = ctx
                    .run_dir
                    .join("_previews")
                    .join(&ctx.id)
                    .join(&*f.session);
                std::fs::create_dir_all(&dir)
                    .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
                let rgb_path = dir.join(format!("frame_{:06}_rgb.png", f.frame));
                let depth_path = dir.join(format!("frame_{:06}_depth.png", f.frame));
                if let Some(c) = &f.rgb {
                    write_png(&rgb_path, c)?;
                }
                if let Some(d) = &f.depth {
                    write_png(
                        &depth_path,
                        &depth_colour(d, self.min_depth_m as f32, self.max_depth_m as f32),
                    )?;
                }
                Ok((
                    rgb_path.display().to_string(),
                    depth_path.display().to_string(),
                ))
            })
            .collect();
        let mut frame = UInt32Builder::new();
        let mut rgb = StringBuilder::new();
        let mut depth = StringBuilder::new();
        let mut session = StringBuilder::new();
        for (f, w) in picked.iter().zip(written) {
            let (r, d) = w?;
            frame.append_value(f.frame);
            rgb.append_value(r);
            depth.append_value(d);
            session.append_value(&f.session);
        }
        let cols: Vec<ArrayRef> = vec![
            Arc::new(frame.finish()),
            Arc::new(rgb.finish()),
            Arc::new(depth.finish()),
            Arc::new(session.finish()),
        ];
        RecordBatch::try_new(schema.clone(), cols).map_err(|e| e.to_string())
    }
}

impl Kind for PreviewsConfig {
    const NAME: &'static str = "previews";
    const ROLE: Role = Role::Frame;
    const SUMMARY: &'static str = SUMMARY;

    /// One input, a frames table.
    fn outputs(
        &self,
        id: &str,
        inputs: &[InputTable],
    ) -> Result<Vec<TableDecl>, SchemaProblem> {
        super::frames_input(inputs)?;
        if self.max_depth_m.partial_cmp(&self.min_depth_m) != Some(std::cmp::Ordering::Greater) {
            return Err(SchemaProblem {
                field: Some("max_depth_m"),
                message: "max_depth_m must be above min_depth_m".into(),
            });
        }
        Ok(vec![TableDecl::by_session(
            id,
            vec![
                Field::new("frame", DataType::UInt32, false),
                Field::new("rgb_png", DataType::Utf8, false),
                Field::new("depth_png", DataType::Utf8, false),
            ],
        )])
    }

    fn operator(&self) -> Result<Operator, String> {
        Ok(Operator::Frame(Box::new(self.clone())))
    }
}
