//! `kind: perception_eval` — perception measured against the simulator's ground truth (a frame
//! stage).
//!
//! For each frame and each input points table (one per depth mapping), detections are matched
//! one-to-one to ground-truth apples, greedily by IoU (highest first) at `min_iou` (0.5) against
//! the apple's visible box (or full box, `match_box: full`). Every detection and every apple gets
//! a row: `tp` (a matched pair), `fp` (a detection without apple), `fn` (an apple without
//! detection, including fully hidden ones). Matched candidates with a point get their 3-D error
//! in the colour camera frame against the apple's **front point** (the sphere point nearest the
//! camera, which a depth measurement at the box centre should hit), against its centre, and in
//! depth alone. Frames without ground truth give no rows.

use super::{Kind, Operator, Role};
use std::sync::Arc;

use datafusion::arrow::array::{
    Array, ArrayRef, BooleanArray, Float64Array, RecordBatch, StringArray, UInt32Array, UInt64Array,
};
use datafusion::arrow::datatypes::{DataType, Field, SchemaRef};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::table::cols::{col, f64_opt, strs, u32_opt, u32s, u64_opt};
use super::{FrameStage, InputTable, Partition, SchemaProblem, StageContext, TableDecl};
use crate::io::frame::Needs;
use crate::io::ground_truth::GtApple;
use crate::vision::iou;

/// One line for `reachflow stages`.
pub const SUMMARY: &str = "Matches detections to ground-truth apples (IoU ≥ min_iou, visible \
box) and measures each matched candidate's 3-D error, per input points table (one per depth \
mapping). One row per detection (tp | fp) and per unmatched apple (fn). Needs the simulator's \
/sim/apples; real bags give no rows.";

/// Which ground-truth box a detection is compared with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum MatchBox {
    /// The box of the apple's visible pixels (what a detector can see).
    #[default]
    Visible,
    /// The box of the full silhouette, occluded parts included.
    Full,
}

/// Config of a `perception_eval` stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct PerceptionEvalConfig {
    /// Smallest IoU of a match (0.5, the usual detection criterion).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub min_iou: f64,
    /// `visible` (default) or `full`.
    pub match_box: MatchBox,
}

impl Default for PerceptionEvalConfig {
    fn default() -> Self {
        PerceptionEvalConfig {
            min_iou: 0.5,
            match_box: MatchBox::Visible,
        }
    }
}

const INPUT_COLUMNS: [(&str, DataType); 13] = [
    ("frame", DataType::UInt32),
    ("det", DataType::UInt32),
    ("candidate_id", DataType::UInt64),
    ("x0", DataType::Float64),
    ("y0", DataType::Float64),
    ("x1", DataType::Float64),
    ("y1", DataType::Float64),
    ("confidence", DataType::Float64),
    ("mapping", DataType::Utf8),
    ("status", DataType::Utf8),
    ("p_cam_x", DataType::Float64),
    ("p_cam_y", DataType::Float64),
    ("p_cam_z", DataType::Float64),
];

/// The table's columns (besides `session`).
pub fn fields() -> Vec<Field> {
    let o = |n: &str| Field::new(n, DataType::Float64, true);
    vec![
        Field::new("frame", DataType::UInt32, false),
        Field::new("mapping", DataType::Utf8, false),
        Field::new("outcome", DataType::Utf8, false),
        Field::new("det", DataType::UInt32, true),
        Field::new("candidate_id", DataType::UInt64, true),
        o("confidence"),
        Field::new("status", DataType::Utf8, true),
        Field::new("apple_id", DataType::UInt64, true),
        o("visible_fraction"),
        Field::new("next_row", DataType::Boolean, true),
        o("iou"),
        o("gt_z_m"),
        o("err_mm"),
        o("err_centre_mm"),
        o("err_z_mm"),
    ]
}

#[derive(Default)]
struct Row {
    frame: u32,
    mapping: String,
    outcome: &'static str,
    det: Option<u32>,
    candidate_id: Option<u64>,
    confidence: Option<f64>,
    status: Option<String>,
    apple_id: Option<u64>,
    visible_fraction: Option<f64>,
    next_row: Option<bool>,
    iou: Option<f64>,
    gt_z_m: Option<f64>,
    err_mm: Option<f64>,
    err_centre_mm: Option<f64>,
    err_z_mm: Option<f64>,
}

/// The sphere's point nearest the camera.
fn front_point(a: &GtApple) -> [f64; 3] {
    let c = a.centre;
    let n = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt().max(1e-9);
    [
        c[0] - a.radius * c[0] / n,
        c[1] - a.radius * c[1] / n,
        c[2] - a.radius * c[2] / n,
    ]
}

fn dist_mm(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt() * 1000.0
}

/// Greedy one-to-one matching by IoU, highest first (ties: lower detection, then apple index).
/// Returns `(detection index, apple index, iou)`.
pub fn match_boxes(
    dets: &[[f32; 4]],
    apples: &[Option<[f32; 4]>],
    min_iou: f32,
) -> Vec<(usize, usize, f32)> {
    let mut pairs: Vec<(usize, usize, f32)> = Vec::new();
    for (i, d) in dets.iter().enumerate() {
        for (j, a) in apples.iter().enumerate() {
            if let Some(a) = a {
                let v = iou(*d, *a);
                if v >= min_iou && v > 0.0 {
                    pairs.push((i, j, v));
                }
            }
        }
    }
    pairs.sort_by(|a, b| b.2.total_cmp(&a.2).then((a.0, a.1).cmp(&(b.0, b.1))));
    let mut used_d = vec![false; dets.len()];
    let mut used_a = vec![false; apples.len()];
    let mut out = Vec::new();
    for (i, j, v) in pairs {
        if !used_d[i] && !used_a[j] {
            used_d[i] = true;
            used_a[j] = true;
            out.push((i, j, v));
        }
    }
    out
}

impl FrameStage for PerceptionEvalConfig {
    fn needs(&self) -> Needs {
        Needs {
            rgb: false,
            depth: false,
            gt: true,
        }
    }

    fn run(
        &self,
        part: &Partition<'_>,
        schema: &SchemaRef,
        _ctx: &StageContext,
    ) -> Result<RecordBatch, String> {
        let mut rows: Vec<Row> = Vec::new();
        for (k, pts) in part.upstream.iter().enumerate() {
            let id = part.upstream_ids.get(k).map(String::as_str).unwrap_or("");
            eval_table(self, part, pts, id, &mut rows)?;
        }
        let cols: Vec<ArrayRef> = vec![
            u32s(&rows, |r| r.frame),
            strs(&rows, |r| r.mapping.as_str()),
            strs(&rows, |r| r.outcome),
            u32_opt(&rows, |r| r.det),
            u64_opt(&rows, |r| r.candidate_id),
            f64_opt(&rows, |r| r.confidence),
            Arc::new(StringArray::from_iter(
                rows.iter().map(|r| r.status.as_deref()),
            )),
            u64_opt(&rows, |r| r.apple_id),
            f64_opt(&rows, |r| r.visible_fraction),
            Arc::new(BooleanArray::from_iter(rows.iter().map(|r| r.next_row))),
            f64_opt(&rows, |r| r.iou),
            f64_opt(&rows, |r| r.gt_z_m),
            f64_opt(&rows, |r| r.err_mm),
            f64_opt(&rows, |r| r.err_centre_mm),
            f64_opt(&rows, |r| r.err_z_mm),
            strs(&rows, |_| part.session),
        ];
        RecordBatch::try_new(schema.clone(), cols).map_err(|e| e.to_string())
    }
}

fn eval_table(
    cfg: &PerceptionEvalConfig,
    part: &Partition<'_>,
    pts: &RecordBatch,
    input_id: &str,
    rows: &mut Vec<Row>,
) -> Result<(), String> {
    // The mapping of missed apples in a partition without any detection: the input's own name
    // (every row of a points table carries one mapping).
    let fallback = if pts.num_rows() > 0 {
        col::<StringArray>(pts, "mapping")?.value(0).to_string()
    } else {
        input_id.to_string()
    };
    let frame = col::<UInt32Array>(pts, "frame")?;
    let det = col::<UInt32Array>(pts, "det")?;
    let cid = col::<UInt64Array>(pts, "candidate_id")?;
    let b = crate::table::cols::box_columns(pts)?;
    let conf = col::<Float64Array>(pts, "confidence")?;
    let mapping = col::<StringArray>(pts, "mapping")?;
    let status = col::<StringArray>(pts, "status")?;
    let pc: Vec<&Float64Array> = ["p_cam_x", "p_cam_y", "p_cam_z"]
        .iter()
        .map(|n| col::<Float64Array>(pts, n))
        .collect::<Result<_, _>>()?;
    let mut start = 0usize;
    for f in part.frames {
        // Rows are in frame order: this frame's rows are a contiguous run.
        while start < pts.num_rows() && frame.value(start) < f.frame {
            start += 1;
        }
        let mut end = start;
        while end < pts.num_rows() && frame.value(end) == f.frame {
            end += 1;
        }
        let Some(gt) = &f.gt else {
            start = end;
            continue;
        };
        let idx: Vec<usize> = (start..end).collect();
        start = end;
        let boxes: Vec<[f32; 4]> = idx
            .iter()
            .map(|&i| [0, 1, 2, 3].map(|k| b[k].value(i) as f32))
            .collect();
        let gt_boxes: Vec<Option<[f32; 4]>> = gt
            .apples
            .iter()
            .map(|a| {
                let v = a.visible_bbox?;
                let r = match cfg.match_box {
                    MatchBox::Visible => v,
                    MatchBox::Full => a.bbox,
                };
                Some(r.map(|x| x as f32))
            })
            .collect();
        let matches = match_boxes(&boxes, &gt_boxes, cfg.min_iou as f32);
        let mut det_match: Vec<Option<(usize, f32)>> = vec![None; idx.len()];
        let mut apple_matched = vec![false; gt.apples.len()];
        for &(i, j, v) in &matches {
            det_match[i] = Some((j, v));
            apple_matched[j] = true;
        }
        let map_name = fallback.clone();
        for (k, &i) in idx.iter().enumerate() {
            let point =
                (!pc[0].is_null(i)).then(|| [pc[0].value(i), pc[1].value(i), pc[2].value(i)]);
            let mut r = Row {
                frame: f.frame,
                mapping: mapping.value(i).to_string(),
                outcome: "fp",
                det: Some(det.value(i)),
                candidate_id: Some(cid.value(i)),
                confidence: Some(conf.value(i)),
                status: Some(status.value(i).to_string()),
                ..Row::default()
            };
            if let Some((j, v)) = det_match[k] {
                let a = &gt.apples[j];
                r.outcome = "tp";
                r.apple_id = Some(a.id);
                r.visible_fraction = Some(a.visible_fraction);
                r.next_row = Some(a.next_row);
                r.iou = Some(v as f64);
                let front = front_point(a);
                r.gt_z_m = Some(front[2]);
                if let Some(p) = point {
                    r.err_mm = Some(dist_mm(p, front));
                    r.err_centre_mm = Some(dist_mm(p, a.centre));
                    r.err_z_mm = Some((p[2] - front[2]) * 1000.0);
                }
            }
            rows.push(r);
        }
        for (j, a) in gt.apples.iter().enumerate() {
            if apple_matched[j] {
                continue;
            }
            rows.push(Row {
                frame: f.frame,
                mapping: map_name.clone(),
                outcome: "fn",
                apple_id: Some(a.id),
                visible_fraction: Some(a.visible_fraction),
                next_row: Some(a.next_row),
                gt_z_m: Some(front_point(a)[2]),
                ..Row::default()
            });
        }
    }
    Ok(())
}


impl Kind for PerceptionEvalConfig {
    const NAME: &'static str = "perception_eval";
    const ROLE: Role = Role::Frame;
    const SUMMARY: &'static str = SUMMARY;

    /// One or more inputs: points tables of project stages.
    fn outputs(
        &self,
        id: &str,
        inputs: &[InputTable],
    ) -> Result<Vec<TableDecl>, SchemaProblem> {
        if inputs.is_empty() {
            return Err(SchemaProblem {
                field: Some("inputs"),
                message: "needs at least one points table (a project stage's output)".into(),
            });
        }
        for input in inputs {
            super::frames_input(std::slice::from_ref(input))?;
            super::require_columns(input, &INPUT_COLUMNS)?;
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

    #[test]
    fn matching_is_one_to_one_and_best_first() {
        let dets = [
            [0.0, 0.0, 10.0, 10.0],
            [1.0, 0.0, 11.0, 10.0],
            [50.0, 50.0, 60.0, 60.0],
        ];
        let apples = [
            Some([1.0, 0.0, 11.0, 10.0]),
            None,
            Some([100.0, 100.0, 110.0, 110.0]),
        ];
        let m = match_boxes(&dets, &apples, 0.5);
        // Detection 1 is the exact box; detection 0 would also pass 0.5 but the apple is taken.
        assert_eq!(m, vec![(1, 0, 1.0)]);
        assert!(match_boxes(&dets, &apples, 1.01).is_empty());
    }

    #[test]
    fn the_front_point_is_one_radius_toward_the_camera() {
        let a = GtApple {
            id: 1,
            centre: [0.0, 0.0, 1.0],
            radius: 0.04,
            visible_fraction: 1.0,
            bbox: [0.0; 4],
            visible_bbox: None,
            next_row: false,
        };
        let p = front_point(&a);
        assert!((p[2] - 0.96).abs() < 1e-12 && p[0] == 0.0);
    }
}
