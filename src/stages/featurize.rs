//! `kind: featurize` — the 9-value feature vector of every accepted candidate (columnar).
//!
//! φ = [x, y, z, ‖p‖, θ_az, θ_el, σ_Z, A_bbox, D_local] in the arm frame (docs/design.md §6):
//! θ_az = atan2(x, z), θ_el = atan2(−y, √(x² + z²)), σ_Z the population variance of the patch
//! depths (m²), A_bbox the box area over the colour image area, D_local the share of the depth
//! window near the candidate. Only candidates with `status = ok` are features — the others have
//! no point — so this table is the pool active learning draws from. Columns are `f_`-prefixed;
//! `session`, `frame`, `det` and `candidate_id` key them.

use super::{Kind, Operator, Role};
use datafusion::arrow::array::{
    ArrayRef, Float64Array, RecordBatch, StringArray, UInt32Array, UInt64Array,
};
use datafusion::arrow::datatypes::{DataType, Field, SchemaRef};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::table::cols::{col, f64s, opt_f64, strs, u32s, u64s};
use super::{FrameStage, InputTable, Partition, SchemaProblem, StageContext, TableDecl};
use crate::io::frame::Needs;

/// One line for `reachflow stages`.
pub const SUMMARY: &str = "The 9 features of each accepted candidate (status ok): f_x, f_y, \
f_z (arm frame, m), f_norm, f_azimuth, f_elevation (rad), f_sigma_z (m²), f_bbox_area (share of \
the image), f_d_local. Input: a project stage's points.";

/// Config of a `featurize` stage (no options).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FeaturizeConfig {}

/// The feature columns, in φ order.
pub const FEATURES: [&str; 9] = [
    "f_x",
    "f_y",
    "f_z",
    "f_norm",
    "f_azimuth",
    "f_elevation",
    "f_sigma_z",
    "f_bbox_area",
    "f_d_local",
];

const INPUT_COLUMNS: [(&str, DataType); 13] = [
    ("frame", DataType::UInt32),
    ("det", DataType::UInt32),
    ("candidate_id", DataType::UInt64),
    ("x0", DataType::Float64),
    ("y0", DataType::Float64),
    ("x1", DataType::Float64),
    ("y1", DataType::Float64),
    ("confidence", DataType::Float64),
    ("sigma_z_m2", DataType::Float64),
    ("d_local", DataType::Float64),
    ("status", DataType::Utf8),
    ("p_arm_x", DataType::Float64),
    ("p_arm_y", DataType::Float64),
];

/// The features table's columns (besides `session`).
pub fn fields() -> Vec<Field> {
    let mut v = vec![
        Field::new("frame", DataType::UInt32, false),
        Field::new("det", DataType::UInt32, false),
        Field::new("candidate_id", DataType::UInt64, false),
        Field::new("confidence", DataType::Float64, false),
    ];
    v.extend(
        FEATURES
            .iter()
            .map(|n| Field::new(*n, DataType::Float64, false)),
    );
    v
}

struct Row {
    frame: u32,
    det: u32,
    id: u64,
    confidence: f64,
    f: [f64; 9],
}

/// φ for a point in the arm frame and its patch statistics.
pub fn features(p: [f64; 3], sigma_z: f64, bbox_area: f64, d_local: f64) -> [f64; 9] {
    let [x, y, z] = p;
    [
        x,
        y,
        z,
        (x * x + y * y + z * z).sqrt(),
        x.atan2(z),
        (-y).atan2((x * x + z * z).sqrt()),
        sigma_z,
        bbox_area,
        d_local,
    ]
}

impl FrameStage for FeaturizeConfig {
    fn needs(&self) -> Needs {
        Needs::default()
    }

    fn run(
        &self,
        part: &Partition<'_>,
        schema: &SchemaRef,
        _ctx: &StageContext,
    ) -> Result<RecordBatch, String> {
        let pts = part.only_input("points")?;
        let image_area = match part.calib.rgb {
            Some(k) => k.width as f64 * k.height as f64,
            None if pts.num_rows() == 0 => 1.0,
            None => {
                return Err(format!(
                    "session `{}` has no usable colour CameraInfo (none, or only uncalibrated ones: K all zero or no size); A_bbox needs the image size",
                    part.session
                ));
            }
        };
        let frame = col::<UInt32Array>(pts, "frame")?;
        let det = col::<UInt32Array>(pts, "det")?;
        let id = col::<UInt64Array>(pts, "candidate_id")?;
        let conf = col::<Float64Array>(pts, "confidence")?;
        let b = crate::table::cols::box_columns(pts)?;
        let sigma = col::<Float64Array>(pts, "sigma_z_m2")?;
        let dl = col::<Float64Array>(pts, "d_local")?;
        let status = col::<StringArray>(pts, "status")?;
        let pa: Vec<&Float64Array> = ["p_arm_x", "p_arm_y", "p_arm_z"]
            .iter()
            .map(|n| col::<Float64Array>(pts, n))
            .collect::<Result<_, _>>()?;
        let mut rows = Vec::new();
        for i in 0..pts.num_rows() {
            if status.value(i) != "ok" {
                continue;
            }
            let (Some(x), Some(y), Some(z), Some(s), Some(d)) = (
                opt_f64(pa[0], i),
                opt_f64(pa[1], i),
                opt_f64(pa[2], i),
                opt_f64(sigma, i),
                opt_f64(dl, i),
            ) else {
                continue;
            };
            let area = (b[2].value(i) - b[0].value(i)).max(0.0)
                * (b[3].value(i) - b[1].value(i)).max(0.0)
                / image_area;
            rows.push(Row {
                frame: frame.value(i),
                det: det.value(i),
                id: id.value(i),
                confidence: conf.value(i),
                f: features([x, y, z], s, area, d),
            });
        }
        let mut cols: Vec<ArrayRef> = vec![
            u32s(&rows, |r| r.frame),
            u32s(&rows, |r| r.det),
            u64s(&rows, |r| r.id),
            f64s(&rows, |r| r.confidence),
        ];
        for k in 0..9 {
            cols.push(f64s(&rows, |r| r.f[k]));
        }
        cols.push(strs(&rows, |_| part.session));
        RecordBatch::try_new(schema.clone(), cols).map_err(|e| e.to_string())
    }
}


impl Kind for FeaturizeConfig {
    const NAME: &'static str = "featurize";
    const ROLE: Role = Role::Frame;
    const SUMMARY: &'static str = SUMMARY;

    /// One input: a project stage's points.
    fn outputs(
        &self,
        id: &str,
        inputs: &[InputTable],
    ) -> Result<Vec<TableDecl>, SchemaProblem> {
        let input = super::frames_input(inputs)?;
        super::require_columns(input, &INPUT_COLUMNS)?;
        super::require_columns(input, &[("p_arm_z", DataType::Float64)])?;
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
    fn features_follow_the_design_definitions() {
        let f = features([0.3, -0.4, 1.2], 1e-5, 0.002, 0.7);
        assert!((f[3] - (0.09f64 + 0.16 + 1.44).sqrt()).abs() < 1e-12);
        assert!((f[4] - 0.3f64.atan2(1.2)).abs() < 1e-12);
        // y is down: a point above the camera axis (y < 0) has positive elevation.
        assert!(f[5] > 0.0);
        assert!((f[5] - 0.4f64.atan2((0.09f64 + 1.44).sqrt())).abs() < 1e-12);
        assert_eq!(&f[6..], &[1e-5, 0.002, 0.7]);
    }
}
