//! `kind: frame_quality` — per-frame image statistics (a frame stage).
//!
//! For each frame: the share of depth pixels valid within the configured range, the minimum,
//! median and maximum valid depth, and optionally the mean luma of the colour image. Useful to
//! find sunlit frames with depth dropouts before perception, and the smallest example of a frame
//! stage: it declares what it needs decoded, runs per frame in parallel and returns one row each.

use super::{Kind, Operator, Role};
use std::sync::Arc;

use datafusion::arrow::array::{
    ArrayRef, Float64Builder, RecordBatch, StringBuilder, UInt32Builder,
};
use datafusion::arrow::datatypes::{DataType, Field};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{FrameStage, InputTable, SchemaProblem, TableDecl};
use crate::io::frame::{Frame, Needs};

/// One line for `reachflow stages`.
pub const SUMMARY: &str = "Per-frame depth validity (share of pixels in range; min, median, max) \
and, with `color_stats`, mean colour luma. Input: a frames table. Output: one row per frame.";

/// Config of a `frame_quality` stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct FrameQualityConfig {
    /// Nearest depth counted as valid, in metres (Kinect v2: 0.5).
    #[schemars(range(min = 0.0, max = 100.0))]
    pub min_depth_m: f64,
    /// Farthest depth counted as valid, in metres (Kinect v2: 4.5).
    #[schemars(range(min = 0.0, max = 100.0))]
    pub max_depth_m: f64,
    /// Also decode the colour image and report its mean luma (costs a JPEG decode per frame).
    pub color_stats: bool,
}

impl Default for FrameQualityConfig {
    fn default() -> Self {
        Self {
            min_depth_m: 0.5,
            max_depth_m: 4.5,
            color_stats: false,
        }
    }
}

fn fields() -> Vec<Field> {
    vec![
        Field::new("frame", DataType::UInt32, false),
        Field::new("depth_valid_frac", DataType::Float64, false),
        Field::new("depth_min_m", DataType::Float64, true),
        Field::new("depth_median_m", DataType::Float64, true),
        Field::new("depth_max_m", DataType::Float64, true),
        Field::new("rgb_mean_luma", DataType::Float64, true),
    ]
}

impl FrameQualityConfig {
    fn row(&self, f: &Frame) -> Row {
        let (lo, hi) = (self.min_depth_m as f32, self.max_depth_m as f32);
        let mut vals: Vec<f32> = match &f.depth {
            Some(d) => {
                d.m.iter()
                    .copied()
                    .filter(|&z| z > 0.0 && z >= lo && z <= hi)
                    .collect()
            }
            None => Vec::new(),
        };
        let total = f.depth.as_ref().map(|d| d.m.len()).unwrap_or(0);
        let valid_frac = if total == 0 {
            0.0
        } else {
            vals.len() as f64 / total as f64
        };
        let (mut min, mut median, mut max) = (None, None, None);
        if !vals.is_empty() {
            let mid = vals.len() / 2;
            let (_, m, _) = vals.select_nth_unstable_by(mid, f32::total_cmp);
            median = Some(*m as f64);
            min = vals.iter().copied().reduce(f32::min).map(f64::from);
            max = vals.iter().copied().reduce(f32::max).map(f64::from);
        }
        let luma = f.rgb.as_ref().filter(|c| !c.data.is_empty()).map(|c| {
            let sum: u64 = c
                .data
                .chunks_exact(3)
                .map(|p| (299 * p[0] as u64 + 587 * p[1] as u64 + 114 * p[2] as u64) / 1000)
                .sum();
            sum as f64 / (c.data.len() / 3) as f64
        });
        Row {
            valid_frac,
            min,
            median,
            max,
            luma,
        }
    }
}

impl FrameStage for FrameQualityConfig {
    /// The images this stage reads.
    fn needs(&self) -> Needs {
        Needs {
            rgb: self.color_stats,
            depth: true,
            gt: false,
        }
    }

    /// Rows for a partition of frames (all of one session), in frame order.
    fn run(
        &self,
        part: &super::Partition<'_>,
        schema: &datafusion::arrow::datatypes::SchemaRef,
        _ctx: &super::StageContext,
    ) -> Result<RecordBatch, String> {
        let frames = part.frames;
        let rows: Vec<Row> = frames.par_iter().map(|f| self.row(f)).collect();
        let n = rows.len();
        let mut session = StringBuilder::with_capacity(n, n * 8);
        let mut frame = UInt32Builder::with_capacity(n);
        let mut valid = Float64Builder::with_capacity(n);
        let mut min = Float64Builder::with_capacity(n);
        let mut med = Float64Builder::with_capacity(n);
        let mut max = Float64Builder::with_capacity(n);
        let mut luma = Float64Builder::with_capacity(n);
        for (f, r) in frames.iter().zip(&rows) {
            session.append_value(&f.session);
            frame.append_value(f.frame);
            valid.append_value(r.valid_frac);
            min.append_option(r.min);
            med.append_option(r.median);
            max.append_option(r.max);
            luma.append_option(r.luma);
        }
        let cols: Vec<ArrayRef> = vec![
            Arc::new(frame.finish()),
            Arc::new(valid.finish()),
            Arc::new(min.finish()),
            Arc::new(med.finish()),
            Arc::new(max.finish()),
            Arc::new(luma.finish()),
            Arc::new(session.finish()),
        ];
        RecordBatch::try_new(schema.clone(), cols).map_err(|e| e.to_string())
    }
}

struct Row {
    valid_frac: f64,
    min: Option<f64>,
    median: Option<f64>,
    max: Option<f64>,
    luma: Option<f64>,
}


impl Kind for FrameQualityConfig {
    const NAME: &'static str = "frame_quality";
    const ROLE: Role = Role::Frame;
    const SUMMARY: &'static str = SUMMARY;

    /// One input, a frames table (frame-aligned, with `session` and `frame`).
    fn outputs(
        &self,
        id: &str,
        inputs: &[InputTable],
    ) -> Result<Vec<TableDecl>, SchemaProblem> {
        super::frames_input(inputs)?;
        if !(self.min_depth_m >= 0.0 && self.max_depth_m > self.min_depth_m) {
            return Err(SchemaProblem {
                field: Some("max_depth_m"),
                message: format!(
                    "max_depth_m ({}) must be above min_depth_m ({}) and both non-negative",
                    self.max_depth_m, self.min_depth_m
                ),
            });
        }
        Ok(vec![TableDecl::by_session(id, fields())])
    }

    fn operator(&self) -> Result<Operator, String> {
        Ok(Operator::Frame(Box::new(self.clone())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::DepthImage;

    #[test]
    fn counts_valid_depth_and_takes_the_median() {
        let cfg = FrameQualityConfig::default();
        let f = Frame {
            session: "s".into(),
            frame: 3,
            rgb: None,
            gt: None,
            depth: Some(DepthImage {
                width: 5,
                height: 1,
                m: vec![0.0, 1.0, 2.0, 3.0, 9.0],
            }),
        };
        let r = cfg.row(&f);
        assert_eq!(r.valid_frac, 0.6);
        assert_eq!((r.min, r.median, r.max), (Some(1.0), Some(2.0), Some(3.0)));
        assert_eq!(r.luma, None);
    }
}
