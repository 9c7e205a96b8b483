//! `kind: detect` — apples in each colour frame (a frame stage).
//!
//! Two detectors: `color` (the default, [`crate::vision::color`]: colour segmentation at reduced
//! resolution, touching apples split by distance-transform peaks; with `depth_refine` (on by
//! default) the boxes are then refined with the frame's depth image, [`crate::vision::refine`])
//! and `onnx` ([`crate::vision::onnx`]: a YOLOv8/YOLO11-format model run with tract). One row per
//! detection with `confidence ≥ min_confidence`: the box in colour pixels (pixel-edge
//! coordinates: a box over pixels 10..=19 has x0 = 10, x1 = 20), the confidence, the class and the
//! detector. `det` numbers the detections of a frame from 0, highest confidence first.

use super::{Kind, Operator, Role};
use std::cell::RefCell;
use std::path::PathBuf;
use std::sync::Arc;

use datafusion::arrow::array::{ArrayRef, RecordBatch, StringArray};
use datafusion::arrow::datatypes::{DataType, Field, SchemaRef};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::table::cols::{f64s, strs, u32s};
use super::{FrameStage, InputTable, Partition, SchemaProblem, StageContext, TableDecl};
use crate::io::frame::Needs;
use crate::vision::Detection;
use crate::vision::color::{self, ColorParams};
use crate::vision::next_row::{self, NextRowParams};
use crate::vision::refine::{self, RefineParams};

/// One line for `reachflow stages`.
pub const SUMMARY: &str = "Detects apples in each colour frame: `detector: color` (default; \
colour segmentation, touching apples split, boxes refined with the depth image) or \
`detector: onnx` (a YOLOv8/YOLO11 ONNX model, e.g. COCO class 47 \"apple\"). Output: one row \
per detection with the box (x0, y0, x1, y1 in colour pixels), confidence, class and detector.";

/// Which detector runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum DetectorKind {
    /// Colour and shape; no model needed.
    #[default]
    Color,
    /// A YOLOv8/YOLO11-format ONNX model (`model:`).
    Onnx,
}

/// Config of a `detect` stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct DetectConfig {
    /// Which detector: `color` (default) or `onnx`.
    pub detector: DetectorKind,
    /// Detections below this confidence are dropped (paper: 0.5).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub min_confidence: f64,
    /// The colour detector's thresholds.
    pub color: ColorDetectorConfig,
    /// `onnx`: path of the model file (relative to the working directory).
    pub model: Option<String>,
    /// `onnx`: class indices to keep (COCO: 47 = apple). Empty keeps every class; a one-class
    /// model needs `[0]` or `[]`.
    pub classes: Vec<u32>,
    /// `onnx`: IoU above which a box of the same class is suppressed.
    #[schemars(range(min = 0.0, max = 1.0))]
    pub nms_iou: f64,
    /// At most this many detections per frame (highest confidence first).
    #[schemars(range(min = 1))]
    pub max_detections: u32,
}

/// The colour detector's thresholds (see `reachflow stages detect` and `vision::color`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ColorDetectorConfig {
    /// Block size of the downsampling before segmentation (2: 1080p is segmented at 960×540).
    #[schemars(range(min = 1, max = 8))]
    pub downsample: u32,
    /// Red/pink pixels: minimum r − g (0–255 units).
    #[schemars(range(min = -255, max = 255))]
    pub red_min: i32,
    /// Red/pink pixels: maximum g − b (keeps brown wood out).
    #[schemars(range(min = -255, max = 255))]
    pub pink_max: i32,
    /// Red/pink pixels need r − g ≥ red_min + brown_slope·max(0, g − b).
    #[schemars(range(min = 0, max = 64))]
    pub brown_slope: i32,
    /// Strongly red pixels: minimum r − g, whatever b is.
    #[schemars(range(min = -255, max = 255))]
    pub strong_red_min: i32,
    /// Yellow blush: minimum r − g.
    #[schemars(range(min = -255, max = 255))]
    pub yellow_red_min: i32,
    /// Yellow blush: minimum r − b.
    #[schemars(range(min = -255, max = 255))]
    pub yellow_blue_min: i32,
    /// Yellow blush: minimum r.
    #[schemars(range(min = -255, max = 255))]
    pub yellow_r_min: i32,
    /// Close the mask (3×3 dilation, then erosion) to fill highlights before labelling.
    pub close: bool,
    /// Smallest apple-coloured region kept, in downsampled pixels.
    pub min_area_px: u32,
    /// Smallest inscribed radius of an apple, in downsampled pixels.
    pub min_radius_px: f64,
    /// Inscribed radius from which size no longer lowers the confidence, downsampled pixels.
    pub full_radius_px: f64,
    /// Overlapping apples: an uncovered part whose inscribed radius reaches this share of the
    /// component's largest is one more apple; 0 turns it off.
    #[schemars(range(min = 0.0, max = 1.0))]
    pub split_ratio: f64,
    /// Apple centres and necks are looked for among pixels at least this share of the region's
    /// median brightness (the dark rims between touching apples drop out); 0 uses every pixel.
    #[schemars(range(min = 0.0, max = 1.0))]
    pub core_luma_ratio: f64,
    /// Peaks cover their disc of this many radii when looking for uncovered parts.
    #[schemars(range(min = 0.5, max = 3.0))]
    pub cover_scale: f64,
    /// Mean r − g of a region from which redness no longer lowers the confidence.
    pub full_red: f64,
    /// Two distance-transform peaks are two apples when the transform between them dips below
    /// this share of the smaller radius.
    #[schemars(range(min = 0.0, max = 1.0))]
    pub neck_ratio: f64,
    /// Cut the mask where the red channel's gradient reaches this (0–255 per pixel), to part
    /// overlapping apples at their rims; 0 turns it off.
    #[schemars(range(min = 0.0, max = 255.0))]
    pub edge_max: f64,
    /// Touching boxes whose union is about square and at most this many times the larger box
    /// are pieces of one apple and merge; 0 turns merging off.
    #[schemars(range(min = 0.0))]
    pub merge_area_ratio: f64,
    /// …and whose union's longer side is at most this many times the larger box's longer side.
    #[schemars(range(min = 1.0))]
    pub merge_side_ratio: f64,
    /// Refine boxes with the depth image (`vision::refine`): boxes too small for their depth
    /// are fitted to the whole apple disc, apples colour missed are added, duplicates go. Needs
    /// the session's CameraInfo for both cameras and the colour–depth transform; frames of a
    /// session without them keep the colour boxes.
    pub depth_refine: bool,
    /// Nominal apple radius for `depth_refine`, metres (the simulator's apples: 35–45 mm).
    #[schemars(range(min = 0.005, max = 0.5))]
    pub apple_radius_m: f64,
    /// With `depth_refine`: also find the next row's apples (`vision::next_row`), small red
    /// discs without depth seen through the front row's gaps. They get confidence 0.5, and
    /// mostly `no_depth` or `too_small` in the depth stage, so few join the pool.
    pub next_row: bool,
}

impl Default for DetectConfig {
    fn default() -> Self {
        DetectConfig {
            detector: DetectorKind::Color,
            min_confidence: 0.5,
            color: ColorDetectorConfig::default(),
            model: None,
            classes: vec![47],
            nms_iou: 0.45,
            max_detections: 300,
        }
    }
}

impl Default for ColorDetectorConfig {
    fn default() -> Self {
        let p = ColorParams::default();
        ColorDetectorConfig {
            downsample: p.factor,
            red_min: p.red_min,
            pink_max: p.pink_max,
            brown_slope: p.brown_slope,
            strong_red_min: p.strong_red_min,
            yellow_red_min: p.yellow_red_min,
            yellow_blue_min: p.yellow_blue_min,
            yellow_r_min: p.yellow_r_min,
            close: p.close,
            min_area_px: p.min_area_px,
            min_radius_px: p.min_radius_px as f64,
            full_radius_px: p.full_radius_px as f64,
            full_red: p.full_red as f64,
            split_ratio: p.split_ratio as f64,
            core_luma_ratio: p.core_luma_ratio as f64,
            cover_scale: p.cover_scale as f64,
            neck_ratio: p.neck_ratio as f64,
            edge_max: p.edge_max as f64,
            merge_area_ratio: p.merge_area_ratio as f64,
            merge_side_ratio: p.merge_side_ratio as f64,
            depth_refine: true,
            apple_radius_m: RefineParams::default().apple_radius_m,
            next_row: true,
        }
    }
}

/// The detections table's columns (besides `session`).
pub fn fields() -> Vec<Field> {
    let f = |n: &str| Field::new(n, DataType::Float64, false);
    vec![
        Field::new("frame", DataType::UInt32, false),
        Field::new("det", DataType::UInt32, false),
        f("x0"),
        f("y0"),
        f("x1"),
        f("y1"),
        f("confidence"),
        Field::new("class_id", DataType::UInt32, false),
        Field::new("class", DataType::Utf8, false),
        Field::new("detector", DataType::Utf8, false),
    ]
}

impl DetectConfig {
    fn color_params(&self) -> ColorParams {
        let c = &self.color;
        ColorParams {
            factor: c.downsample.max(1),
            red_min: c.red_min,
            pink_max: c.pink_max,
            brown_slope: c.brown_slope,
            strong_red_min: c.strong_red_min,
            yellow_red_min: c.yellow_red_min,
            yellow_blue_min: c.yellow_blue_min,
            yellow_r_min: c.yellow_r_min,
            close: c.close,
            min_area_px: c.min_area_px,
            min_radius_px: c.min_radius_px as f32,
            full_radius_px: c.full_radius_px as f32,
            full_red: c.full_red as f32,
            split_ratio: c.split_ratio as f32,
            core_luma_ratio: c.core_luma_ratio as f32,
            cover_scale: c.cover_scale as f32,
            neck_ratio: c.neck_ratio as f32,
            edge_max: c.edge_max as f32,
            merge_area_ratio: c.merge_area_ratio as f32,
            merge_side_ratio: c.merge_side_ratio as f32,
            min_confidence: self.min_confidence as f32,
            loose_rb_min: c.depth_refine.then(|| RefineParams::default().loose_rb_min),
        }
    }

    /// The runtime stage (loads the model for `onnx`).
    pub fn build(&self) -> Result<DetectStage, String> {
        let detector = match self.detector {
            DetectorKind::Color => Detector::Color(self.color_params()),
            DetectorKind::Onnx => {
                let path = PathBuf::from(self.model.clone().unwrap_or_default());
                let model =
                    crate::vision::onnx::YoloModel::load(&path).map_err(|e| e.to_string())?;
                let opts = crate::vision::onnx::YoloOptions {
                    classes: self.classes.clone(),
                    min_confidence: self.min_confidence as f32,
                    nms_iou: self.nms_iou as f32,
                    max_detections: self.max_detections as usize,
                };
                model.check_options(&opts).map_err(|e| e.to_string())?;
                let names = class_names(model.classes());
                Detector::Onnx {
                    model: Arc::new(model),
                    opts,
                    names,
                }
            }
        };
        let refine = (self.detector == DetectorKind::Color && self.color.depth_refine).then(|| {
            RefineParams {
                apple_radius_m: self.color.apple_radius_m,
                ..RefineParams::default()
            }
        });
        let next_row = (refine.is_some() && self.color.next_row).then(NextRowParams::default);
        Ok(DetectStage {
            detector,
            refine,
            next_row,
            min_confidence: self.min_confidence as f32,
            max_detections: self.max_detections as usize,
        })
    }
}

/// Class names for a model with `n` classes: COCO's for 80, "apple" for one.
fn class_names(n: usize) -> Vec<String> {
    match n {
        1 => vec!["apple".into()],
        80 => COCO.iter().map(|s| s.to_string()).collect(),
        _ => (0..n).map(|i| format!("class_{i}")).collect(),
    }
}

/// The 80 COCO class names in YOLO order (47 = apple).
const COCO: [&str; 80] = [
    "person",
    "bicycle",
    "car",
    "motorcycle",
    "airplane",
    "bus",
    "train",
    "truck",
    "boat",
    "traffic light",
    "fire hydrant",
    "stop sign",
    "parking meter",
    "bench",
    "bird",
    "cat",
    "dog",
    "horse",
    "sheep",
    "cow",
    "elephant",
    "bear",
    "zebra",
    "giraffe",
    "backpack",
    "umbrella",
    "handbag",
    "tie",
    "suitcase",
    "frisbee",
    "skis",
    "snowboard",
    "sports ball",
    "kite",
    "baseball bat",
    "baseball glove",
    "skateboard",
    "surfboard",
    "tennis racket",
    "bottle",
    "wine glass",
    "cup",
    "fork",
    "knife",
    "spoon",
    "bowl",
    "banana",
    "apple",
    "sandwich",
    "orange",
    "broccoli",
    "carrot",
    "hot dog",
    "pizza",
    "donut",
    "cake",
    "chair",
    "couch",
    "potted plant",
    "bed",
    "dining table",
    "toilet",
    "tv",
    "laptop",
    "mouse",
    "remote",
    "keyboard",
    "cell phone",
    "microwave",
    "oven",
    "toaster",
    "sink",
    "refrigerator",
    "book",
    "clock",
    "vase",
    "scissors",
    "teddy bear",
    "hair drier",
    "toothbrush",
];

enum Detector {
    Color(ColorParams),
    Onnx {
        model: Arc<crate::vision::onnx::YoloModel>,
        opts: crate::vision::onnx::YoloOptions,
        names: Vec<String>,
    },
}

/// The running `detect` stage.
pub struct DetectStage {
    detector: Detector,
    /// Depth refinement of the colour boxes, when on.
    refine: Option<RefineParams>,
    /// The next row's apples, when on (only with the refinement).
    next_row: Option<NextRowParams>,
    min_confidence: f32,
    max_detections: usize,
}

/// The passes after the colour detector that use the depth image, and the confidence the
/// stage keeps.
struct DepthPasses<'a> {
    refine: &'a RefineParams,
    next_row: Option<&'a NextRowParams>,
    min_confidence: f32,
}

/// Per-thread buffers of the colour detector and its depth passes.
#[derive(Default)]
struct Scratches {
    color: color::Scratch,
    refine: refine::Scratch,
    next_row: next_row::Scratch,
}

/// The colour boxes `dets` of one frame refined with its depth image ([`refine`]), the next
/// row's apples added ([`next_row`]), and those below the stage's confidence dropped; or the
/// colour boxes as they are when the session lacks a calibration or the images do not match it
/// (a resized stream would misregister).
fn depth_passes(
    dets: Vec<Detection>,
    (img, depth): (&crate::image::RgbImage, &crate::image::DepthImage),
    calib: &crate::geometry::SessionCalib,
    p: &ColorParams,
    passes: &DepthPasses<'_>,
    s: &mut Scratches,
) -> Vec<Detection> {
    let (Some(rgb_k), Some(depth_k), Some(pose)) = (calib.rgb, calib.depth, calib.rgb_from_depth)
    else {
        return dets;
    };
    let fct = p.factor.max(1);
    let (w, h) = ((img.width / fct) as usize, (img.height / fct) as usize);
    let sizes = (depth.width, depth.height) == (depth_k.width, depth_k.height)
        && (img.width, img.height) == (rgb_k.width, rgb_k.height);
    let cs = &s.color;
    // The masks must be this frame's (the detector clears them when it segments nothing).
    if !sizes || cs.mask.len() != w * h || cs.loose.len() != w * h {
        return dets;
    }
    let rs = &mut s.refine;
    refine::register(depth, &depth_k, &rgb_k, &pose, (w, h, fct), rs);
    // The registered depth is read while the rest of the scratch is reused.
    let z = std::mem::take(&mut rs.z);
    let grid = refine::Grid {
        w,
        h,
        factor: fct,
        width: img.width,
        height: img.height,
        strict: &cs.mask,
        loose: &cs.loose,
        z: &z,
    };
    let mut out: Vec<Detection> = refine::refine(dets, &grid, rgb_k.fx, passes.refine, rs)
        .into_iter()
        .filter(|d| d.confidence >= passes.min_confidence)
        .collect();
    if let Some(np) = passes.next_row {
        let labels = cs.mask_labels();
        let far = next_row::next_row(&out, &grid, img, p, labels, np, &mut s.next_row);
        out.extend(
            far.into_iter()
                .filter(|d| d.confidence >= passes.min_confidence),
        );
    }
    rs.z = z;
    out
}

thread_local! {
    static SCRATCH: RefCell<Scratches> = RefCell::default();
}

struct Row {
    frame: u32,
    det: u32,
    d: Detection,
}

impl FrameStage for DetectStage {
    fn needs(&self) -> Needs {
        Needs {
            rgb: true,
            depth: self.refine.is_some(),
            gt: false,
        }
    }

    fn run(
        &self,
        part: &Partition<'_>,
        schema: &SchemaRef,
        _ctx: &StageContext,
    ) -> Result<RecordBatch, String> {
        let per_frame: Vec<Result<Vec<Detection>, String>> = part
            .frames
            .par_iter()
            .map(|f| {
                let Some(img) = &f.rgb else {
                    return Ok(Vec::new());
                };
                // Boxes are placed through the CameraInfo: an image of another size would put
                // every box (and, with `depth_refine`, every depth pixel) in the wrong place.
                let sizes = [
                    ("colour", Some((img.width, img.height)), part.calib.rgb),
                    (
                        "depth",
                        f.depth.as_ref().map(|d| (d.width, d.height)),
                        part.calib.depth.filter(|_| self.refine.is_some()),
                    ),
                ];
                for (what, image, info) in sizes {
                    if let (Some((w, h)), Some(k)) = (image, info)
                        && (w, h) != (k.width, k.height)
                    {
                        return Err(format!(
                            "session `{}` frame {}: the {what} image is {w}×{h} but its \
                             CameraInfo says {}×{}",
                            part.session, f.frame, k.width, k.height
                        ));
                    }
                }
                let mut dets = match &self.detector {
                    Detector::Color(p) => SCRATCH.with(|s| {
                        let s = &mut *s.borrow_mut();
                        let dets = color::detect(img, p, &mut s.color);
                        match (&self.refine, &f.depth) {
                            (Some(rp), Some(depth)) => {
                                let passes = DepthPasses {
                                    refine: rp,
                                    next_row: self.next_row.as_ref(),
                                    min_confidence: self.min_confidence,
                                };
                                depth_passes(dets, (img, depth), part.calib, p, &passes, s)
                            }
                            _ => dets,
                        }
                    }),
                    Detector::Onnx { model, opts, .. } => model
                        .detect(img, opts)
                        .map_err(|e| format!("frame {}: {e}", f.frame))?,
                };
                dets.sort_by(|a, b| {
                    b.confidence
                        .total_cmp(&a.confidence)
                        .then(a.x0.total_cmp(&b.x0))
                        .then(a.y0.total_cmp(&b.y0))
                });
                dets.truncate(self.max_detections);
                Ok(dets)
            })
            .collect();
        let mut rows = Vec::new();
        for (f, dets) in part.frames.iter().zip(per_frame) {
            for (k, d) in dets?.into_iter().enumerate() {
                rows.push(Row {
                    frame: f.frame,
                    det: k as u32,
                    d,
                });
            }
        }
        let (detector, names): (&str, &[String]) = match &self.detector {
            Detector::Color(_) => ("color", &[]),
            Detector::Onnx { names, .. } => ("onnx", names),
        };
        let class_of = |r: &Row| -> String {
            match names.get(r.d.class_id as usize) {
                Some(n) => n.clone(),
                None if names.is_empty() => "apple".into(),
                None => format!("class_{}", r.d.class_id),
            }
        };
        let classes: Vec<String> = rows.iter().map(class_of).collect();
        let cols: Vec<ArrayRef> = vec![
            u32s(&rows, |r| r.frame),
            u32s(&rows, |r| r.det),
            f64s(&rows, |r| r.d.x0 as f64),
            f64s(&rows, |r| r.d.y0 as f64),
            f64s(&rows, |r| r.d.x1 as f64),
            f64s(&rows, |r| r.d.y1 as f64),
            f64s(&rows, |r| r.d.confidence as f64),
            u32s(&rows, |r| r.d.class_id),
            Arc::new(StringArray::from_iter_values(classes.iter())),
            strs(&rows, |_| detector),
            strs(&rows, |_| part.session),
        ];
        RecordBatch::try_new(schema.clone(), cols).map_err(|e| e.to_string())
    }
}

impl Kind for DetectConfig {
    const NAME: &'static str = "detect";
    const ROLE: Role = Role::Frame;
    const SUMMARY: &'static str = SUMMARY;

    /// One input, a frames table.
    fn outputs(
        &self,
        id: &str,
        inputs: &[InputTable],
    ) -> Result<Vec<TableDecl>, SchemaProblem> {
        super::frames_input(inputs)?;
        if self.detector == DetectorKind::Onnx {
            let Some(model) = &self.model else {
                return Err(SchemaProblem {
                    field: Some("model"),
                    message: "`detector: onnx` needs `model:`, the path of a YOLOv8/YOLO11 \
                              .onnx file"
                        .into(),
                });
            };
            if !std::path::Path::new(model).is_file() {
                return Err(SchemaProblem {
                    field: Some("model"),
                    message: format!(
                        "model file `{model}` {} (paths are relative to the \
                         working directory)",
                        crate::stages::not_a_file(model)
                    ),
                });
            }
        }
        Ok(vec![TableDecl::by_session(id, fields())])
    }

    /// The ONNX model's content is in the cache key: replacing the file re-runs the stage.
    fn hashed_files(&self) -> Vec<(&'static str, &str)> {
        self.model
            .as_deref()
            .map(|m| ("model_blake3", m))
            .into_iter()
            .collect()
    }

    fn operator(&self) -> Result<Operator, String> {
        Ok(Operator::Frame(Box::new(self.build()?)))
    }
}
