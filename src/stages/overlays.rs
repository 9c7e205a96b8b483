//! `kind: overlays` — detections drawn on sampled colour frames, as PNG (a frame stage).
//!
//! Every `every_n_frames`-th frame of a session (up to `max_per_session`) is written to
//! `<run>/_overlays/<id>/<session>/frame_<n>.png`: each box of the first input with its
//! confidence (two decimals) above it, green when its `status` is `ok` (or the input has no
//! status), orange otherwise; with `show_ground_truth`, the simulator's visible apple boxes in
//! thin white. With a labels table as second input, boxes are coloured by the IK oracle's
//! verdict instead (paper Fig. 5): reachable cyan, unreachable purple, unlabelled orange. The
//! table lists the files written, with the counts of reachable and unreachable boxes.

use super::{Kind, Operator, Role};
use std::sync::Arc;

use datafusion::arrow::array::{
    Array, ArrayRef, BooleanArray, Float64Array, RecordBatch, StringArray, UInt32Array,
};
use datafusion::arrow::datatypes::{DataType, Field, SchemaRef};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::table::cols::{col, strs, u32s};
use super::{FrameStage, InputTable, Partition, SchemaProblem, StageContext, TableDecl};
use crate::io::frame::{Frame, Needs};
use crate::image::RgbImage;

/// One line for `reachflow stages`.
pub const SUMMARY: &str = "Draws the input's boxes with their confidences on sampled colour \
frames (green: status ok, orange: other statuses; optional ground truth in white) as PNG under \
<run>/_overlays/<id>/<session>/, listed in a table. Inputs: detections, candidates or points; \
with a labels table second, boxes are coloured by reachability (cyan reachable, purple \
unreachable, orange unlabelled).";

/// Config of an `overlays` stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct OverlaysConfig {
    /// Draw every n-th frame of a session (frame 0 first).
    #[schemars(range(min = 1))]
    pub every_n_frames: u32,
    /// At most this many frames per session.
    pub max_per_session: u32,
    /// Also draw the ground-truth visible boxes (simulated bags only).
    pub show_ground_truth: bool,
}

impl Default for OverlaysConfig {
    fn default() -> Self {
        OverlaysConfig {
            every_n_frames: 50,
            max_per_session: 4,
            show_ground_truth: false,
        }
    }
}

const BOX_COLUMNS: [(&str, DataType); 6] = [
    ("frame", DataType::UInt32),
    ("x0", DataType::Float64),
    ("y0", DataType::Float64),
    ("x1", DataType::Float64),
    ("y1", DataType::Float64),
    ("confidence", DataType::Float64),
];

impl OverlaysConfig {
    fn wanted(&self, frame: u32) -> bool {
        let every = self.every_n_frames.max(1);
        frame.is_multiple_of(every) && frame / every < self.max_per_session
    }
}

/// What a labels input must have.
const LABEL_COLUMNS: [(&str, DataType); 3] = [
    ("frame", DataType::UInt32),
    ("det", DataType::UInt32),
    ("reachable", DataType::Boolean),
];

/// Box colours: status ok / other status, and by the oracle's verdict (paper Fig. 5).
const OK: [u8; 3] = [40, 230, 60];
const NOT_OK: [u8; 3] = [255, 150, 0];
const REACHABLE: [u8; 3] = [0, 255, 255];
const UNREACHABLE: [u8; 3] = [190, 70, 255];

/// 3×5 glyphs for digits and '.', one row per `u8` (bit 2 = left column).
const GLYPHS: [[u8; 5]; 11] = [
    [7, 5, 5, 5, 7],
    [2, 6, 2, 2, 7],
    [7, 1, 7, 4, 7],
    [7, 1, 7, 1, 7],
    [5, 5, 7, 1, 1],
    [7, 4, 7, 1, 7],
    [7, 4, 7, 5, 7],
    [7, 1, 1, 1, 1],
    [7, 5, 7, 5, 7],
    [7, 5, 7, 1, 7],
    [0, 0, 0, 0, 2],
];

fn put(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as u32) < img.width && (y as u32) < img.height {
        let i = ((y as u32 * img.width + x as u32) * 3) as usize;
        img.data[i..i + 3].copy_from_slice(&c);
    }
}

fn rect(img: &mut RgbImage, b: [f64; 4], c: [u8; 3], thick: i64) {
    if !b.iter().all(|v| v.is_finite()) {
        return;
    }
    // Clamp first: a corrupt box must not become a loop over 2⁶³ pixels.
    let cx = |v: f64| v.clamp(-(thick as f64) - 1.0, img.width as f64 + thick as f64 + 1.0) as i64;
    let cy = |v: f64| {
        v.clamp(
            -(thick as f64) - 1.0,
            img.height as f64 + thick as f64 + 1.0,
        ) as i64
    };
    let (x0, y0, x1, y1) = (cx(b[0]), cy(b[1]), cx(b[2]) - 1, cy(b[3]) - 1);
    for t in 0..thick {
        for x in x0..=x1 {
            put(img, x, y0 + t, c);
            put(img, x, y1 - t, c);
        }
        for y in y0..=y1 {
            put(img, x0 + t, y, c);
            put(img, x1 - t, y, c);
        }
    }
}

/// Draw `text` (digits and '.') with its top-left at (x, y), each glyph pixel `scale` wide, on a
/// dark backing so it reads on any background.
fn text(img: &mut RgbImage, x: i64, y: i64, s: &str, c: [u8; 3], scale: i64) {
    let (x, y) = (
        x.clamp(-1000, img.width as i64 + 1000),
        y.clamp(-1000, img.height as i64 + 1000),
    );
    let w = s.len() as i64 * 4 * scale;
    for yy in y - scale..y + 6 * scale {
        for xx in x - scale..x + w {
            put(img, xx, yy, [0, 0, 0]);
        }
    }
    for (k, ch) in s.chars().enumerate() {
        let g = match ch {
            '0'..='9' => GLYPHS[ch as usize - '0' as usize],
            '.' => GLYPHS[10],
            _ => continue,
        };
        for (row, bits) in g.iter().enumerate() {
            for col in 0..3 {
                if bits & (4 >> col) != 0 {
                    for dy in 0..scale {
                        for dx in 0..scale {
                            put(
                                img,
                                x + (k as i64 * 4 + col) * scale + dx,
                                y + row as i64 * scale + dy,
                                c,
                            );
                        }
                    }
                }
            }
        }
    }
}

struct Drawn {
    frame: u32,
    boxes: u32,
    reachable: Option<u32>,
    unreachable: Option<u32>,
    png: String,
}

impl FrameStage for OverlaysConfig {
    fn needs(&self) -> Needs {
        Needs {
            rgb: true,
            depth: false,
            gt: self.show_ground_truth,
        }
    }

    fn run(
        &self,
        part: &Partition<'_>,
        schema: &SchemaRef,
        ctx: &StageContext,
    ) -> Result<RecordBatch, String> {
        let (input, labels) = match part.upstream {
            [one] => (*one, None),
            [b, l] => (*b, Some(*l)),
            _ => return Err("needs the rows of its boxes input (and of its labels)".into()),
        };
        // (frame, det) → reachable, from the labels input.
        let verdicts: Option<std::collections::HashMap<(u32, u32), bool>> = match labels {
            None => None,
            Some(l) => {
                let (f, d) = (
                    col::<UInt32Array>(l, "frame")?,
                    col::<UInt32Array>(l, "det")?,
                );
                let r = col::<BooleanArray>(l, "reachable")?;
                Some(
                    (0..l.num_rows())
                        .filter(|&i| !r.is_null(i))
                        .map(|i| ((f.value(i), d.value(i)), r.value(i)))
                        .collect(),
                )
            }
        };
        let det = match verdicts {
            Some(_) => Some(col::<UInt32Array>(input, "det")?),
            None => None,
        };
        let frame = col::<UInt32Array>(input, "frame")?;
        let b = crate::table::cols::box_columns(input)?;
        let conf = col::<Float64Array>(input, "confidence")?;
        let status = col::<StringArray>(input, "status").ok();
        let picked: Vec<&Frame> = part
            .frames
            .iter()
            .filter(|f| self.wanted(f.frame))
            .collect();
        let drawn: Vec<Result<Option<Drawn>, String>> = picked
            .par_iter()
            .map(|f| {
                let Some(rgb) = &f.rgb else { return Ok(None) };
                let mut img = rgb.clone();
                let scale = (img.width / 480).max(1) as i64;
                // Frames are decoded once for every stage, so another stage may have asked for
                // the ground truth this one was not told to draw.
                if let Some(gt) = f.gt.as_ref().filter(|_| self.show_ground_truth) {
                    for a in &gt.apples {
                        if let Some(v) = a.visible_bbox {
                            rect(&mut img, v, [255, 255, 255], 1);
                        }
                    }
                }
                let (mut n, mut reach, mut unreach) = (0u32, 0u32, 0u32);
                for i in (0..input.num_rows()).filter(|&i| frame.value(i) == f.frame) {
                    let c = match (&verdicts, det) {
                        (Some(v), Some(det)) => match v.get(&(f.frame, det.value(i))) {
                            Some(true) => {
                                reach += 1;
                                REACHABLE
                            }
                            Some(false) => {
                                unreach += 1;
                                UNREACHABLE
                            }
                            None => NOT_OK,
                        },
                        _ => {
                            let ok = status.is_none_or(|s| !s.is_null(i) && s.value(i) == "ok");
                            if ok { OK } else { NOT_OK }
                        }
                    };
                    let r = [b[0].value(i), b[1].value(i), b[2].value(i), b[3].value(i)];
                    rect(&mut img, r, c, scale);
                    let label = format!("{:.2}", conf.value(i));
                    text(
                        &mut img,
                        r[0] as i64,
                        r[1] as i64 - 7 * scale,
                        &label,
                        c,
                        scale,
                    );
                    n += 1;
                }
                let dir = ctx
                    .run_dir
                    .join("_overlays")
                    .join(&ctx.id)
                    .join(&*f.session);
                std::fs::create_dir_all(&dir)
                    .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
                let path = dir.join(format!("frame_{:06}.png", f.frame));
                super::previews::write_png(&path, &img)?;
                let labelled = verdicts.is_some();
                Ok(Some(Drawn {
                    frame: f.frame,
                    boxes: n,
                    reachable: labelled.then_some(reach),
                    unreachable: labelled.then_some(unreach),
                    png: path.display().to_string(),
                }))
            })
            .collect();
        let mut rows = Vec::new();
        for d in drawn {
            if let Some(d) = d? {
                rows.push(d);
            }
        }
        let cols: Vec<ArrayRef> = vec![
            u32s(&rows, |r| r.frame),
            u32s(&rows, |r| r.boxes),
            Arc::new(rows.iter().map(|r| r.reachable).collect::<UInt32Array>()),
            Arc::new(rows.iter().map(|r| r.unreachable).collect::<UInt32Array>()),
            strs(&rows, |r| r.png.as_str()),
            strs(&rows, |_| part.session),
        ];
        RecordBatch::try_new(schema.clone(), cols).map_err(|e| e.to_string())
    }
}


impl Kind for OverlaysConfig {
    const NAME: &'static str = "overlays";
    const ROLE: Role = Role::Frame;
    const SUMMARY: &'static str = SUMMARY;

    /// One input with boxes, optionally a labels table (frame, det, reachable) second.
    fn outputs(
        &self,
        id: &str,
        inputs: &[InputTable],
    ) -> Result<Vec<TableDecl>, SchemaProblem> {
        let (boxes, labels) = match inputs {
            [one] => (one, None),
            [b, l] => (b, Some(l)),
            _ => {
                return Err(SchemaProblem {
                    field: Some("inputs"),
                    message: format!(
                        "needs a table with boxes, optionally followed by a labels table; got \
                         {} inputs",
                        inputs.len()
                    ),
                });
            }
        };
        super::frames_input(std::slice::from_ref(boxes))?;
        super::require_columns(boxes, &BOX_COLUMNS)?;
        if let Some(l) = labels {
            super::frames_input(std::slice::from_ref(l))?;
            super::require_columns(boxes, &[("det", DataType::UInt32)])?;
            super::require_columns(l, &LABEL_COLUMNS)?;
        }
        Ok(vec![TableDecl::by_session(
            id,
            vec![
                Field::new("frame", DataType::UInt32, false),
                Field::new("boxes", DataType::UInt32, false),
                Field::new("reachable", DataType::UInt32, true),
                Field::new("unreachable", DataType::UInt32, true),
                Field::new("png", DataType::Utf8, false),
            ],
        )])
    }

    fn operator(&self) -> Result<Operator, String> {
        Ok(Operator::Frame(Box::new(self.clone())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxes_and_labels_land_on_the_image() {
        let mut img = RgbImage {
            width: 100,
            height: 60,
            data: vec![128; 100 * 60 * 3],
        };
        rect(&mut img, [10.0, 20.0, 30.0, 40.0], [0, 255, 0], 1);
        let px = |img: &RgbImage, x: u32, y: u32| {
            let i = ((y * img.width + x) * 3) as usize;
            [img.data[i], img.data[i + 1], img.data[i + 2]]
        };
        assert_eq!(px(&img, 10, 20), [0, 255, 0]);
        assert_eq!(px(&img, 29, 39), [0, 255, 0]);
        assert_eq!(px(&img, 20, 30), [128, 128, 128]);
        text(&mut img, 50, 5, "0.87", [255, 0, 0], 1);
        // The '0' glyph's top-left pixel is lit; drawing off the image does not panic.
        assert_eq!(px(&img, 50, 5), [255, 0, 0]);
        text(&mut img, 98, 58, "1.00", [255, 0, 0], 3);
        rect(&mut img, [-5.0, -5.0, 500.0, 500.0], [1, 2, 3], 2);
        // Corrupt boxes (a damaged ground-truth message) draw nothing or a clipped frame, fast.
        rect(&mut img, [0.0, 0.0, 1e30, 10.0], [1, 2, 3], 2);
        rect(&mut img, [-1e30, f64::NAN, 5.0, 5.0], [1, 2, 3], 2);
        text(&mut img, i64::MAX, i64::MIN, "0.5", [1, 2, 3], 2);
    }
}
