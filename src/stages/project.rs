//! `kind: project` — candidates to 3-D points in the camera and the arm frame (columnar).
//!
//! A columnar transform of the candidates rows (it reads no image; the runner runs it on each
//! partition's rows in the frame pass, so nothing is read back from disk): pinhole
//! back-projection of the box centre at the candidate's depth with the colour intrinsics,
//! X = (u − cx)·Z/fx, Y = (v − cy)·Z/fy (paper), then p_arm = R·p_cam + t with R, t from the
//! pipeline file (default: the paper's t = [0.76, 0.44, 0.485] m, R = I) or from /tf_static.
//! Every input column is kept; the six point columns are null unless `status` is `ok`.

use super::{Kind, Operator, Role};
use std::sync::Arc;

use datafusion::arrow::array::{Array, ArrayRef, Float64Array, RecordBatch, StringArray};
use datafusion::arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::table::cols::{col, opt_f64};
use super::{FrameStage, InputTable, Partition, SchemaProblem, StageContext, TableDecl};
use crate::geometry::Pose;
use crate::io::frame::Needs;

/// One line for `reachflow stages`.
pub const SUMMARY: &str = "Back-projects each candidate (pinhole, colour intrinsics) to p_cam \
and maps it into the arm frame, p_arm = R·p_cam + t (t, R from the file — default the paper's \
t = [0.76, 0.44, 0.485] m, R = I — or from /tf_static). Input: a depth stage's candidates; \
output: those columns plus p_cam_x/y/z and p_arm_x/y/z in metres.";

/// Where the arm ← camera transform comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ArmTransform {
    /// `translation_m` and `rotation_xyzw` of this stage.
    #[default]
    Fixed,
    /// The bag's `arm_base` ← colour optical frame transform on /tf_static.
    TfStatic,
}

/// Config of a `project` stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ProjectConfig {
    /// `fixed` (default: the values below) or `tf_static` (from the recording).
    pub arm_transform: ArmTransform,
    /// t of p_arm = R·p_cam + t, metres (paper: [0.76, 0.44, 0.485]).
    pub translation_m: [f64; 3],
    /// R of p_arm = R·p_cam + t as a quaternion x, y, z, w (paper: identity).
    pub rotation_xyzw: [f64; 4],
}

/// The paper's t.
pub const PAPER_T: [f64; 3] = [0.76, 0.44, 0.485];
/// The identity rotation as x, y, z, w.
pub const IDENTITY_Q: [f64; 4] = [0.0, 0.0, 0.0, 1.0];

/// The config check of an arm transform (for every stage that takes one).
pub fn check_arm_transform(
    kind: ArmTransform,
    t: [f64; 3],
    q: [f64; 4],
) -> Result<(), SchemaProblem> {
    if kind == ArmTransform::Fixed && Pose::from_tq(t, q).is_none() {
        return Err(SchemaProblem {
            field: Some("rotation_xyzw"),
            message: "the rotation must be a non-zero quaternion x, y, z, w".into(),
        });
    }
    Ok(())
}

/// The arm ← colour camera transform for a partition: from the config or from /tf_static.
pub fn arm_from_rgb(
    kind: ArmTransform,
    t: [f64; 3],
    q: [f64; 4],
    part: &Partition<'_>,
) -> Result<Pose, String> {
    match kind {
        ArmTransform::Fixed => {
            Pose::from_tq(t, q).ok_or_else(|| "the rotation must be a non-zero quaternion".into())
        }
        ArmTransform::TfStatic => part.calib.arm_from_rgb.ok_or_else(|| {
            format!(
                "session `{}` has no arm_base ← colour transform on /tf_static; use \
                 `arm_transform: fixed` with `translation_m`",
                part.session
            )
        }),
    }
}

impl Default for ProjectConfig {
    fn default() -> Self {
        ProjectConfig {
            arm_transform: ArmTransform::Fixed,
            translation_m: PAPER_T,
            rotation_xyzw: IDENTITY_Q,
        }
    }
}

/// The columns `project` adds.
pub const POINT_COLUMNS: [&str; 6] = [
    "p_cam_x", "p_cam_y", "p_cam_z", "p_arm_x", "p_arm_y", "p_arm_z",
];

/// The candidate columns `project` reads.
pub const CANDIDATE_COLUMNS: [(&str, DataType); 5] = [
    ("frame", DataType::UInt32),
    ("u", DataType::Float64),
    ("v", DataType::Float64),
    ("z_m", DataType::Float64),
    ("status", DataType::Utf8),
];

/// The input's fields without `session`, then `extra`, then `session`.
pub fn extend_fields(input: &Schema, extra: Vec<Field>) -> Vec<Field> {
    let mut v: Vec<Field> = input
        .fields()
        .iter()
        .filter(|f| f.name() != "session")
        .map(|f| f.as_ref().clone())
        .collect();
    v.extend(extra);
    v
}

/// `batch`'s columns without `session`, then `extra`, then `session`, as `schema`.
pub fn extend_batch(
    batch: &RecordBatch,
    extra: Vec<ArrayRef>,
    schema: &SchemaRef,
) -> Result<RecordBatch, String> {
    let mut cols: Vec<ArrayRef> = Vec::with_capacity(batch.num_columns() + extra.len());
    let mut session = None;
    for (f, c) in batch.schema().fields().iter().zip(batch.columns()) {
        if f.name() == "session" {
            session = Some(c.clone());
        } else {
            cols.push(c.clone());
        }
    }
    cols.extend(extra);
    cols.push(session.ok_or("input rows lack the `session` column")?);
    RecordBatch::try_new(schema.clone(), cols).map_err(|e| e.to_string())
}

impl FrameStage for ProjectConfig {
    fn needs(&self) -> Needs {
        Needs::default()
    }

    fn run(
        &self,
        part: &Partition<'_>,
        schema: &SchemaRef,
        _ctx: &StageContext,
    ) -> Result<RecordBatch, String> {
        let cands = part.only_input("candidates")?;
        let arm_from_cam = arm_from_rgb(
            self.arm_transform,
            self.translation_m,
            self.rotation_xyzw,
            part,
        )?;
        let n = cands.num_rows();
        let k = part.calib.rgb;
        if k.is_none() && n > 0 {
            return Err(format!(
                "session `{}` has no usable colour CameraInfo (none, or only uncalibrated ones: K all zero or no size); back-projection needs the intrinsics",
                part.session
            ));
        }
        let u = col::<Float64Array>(cands, "u")?;
        let v = col::<Float64Array>(cands, "v")?;
        let z = col::<Float64Array>(cands, "z_m")?;
        let status = col::<StringArray>(cands, "status")?;
        let mut out: Vec<Vec<Option<f64>>> = (0..6).map(|_| Vec::with_capacity(n)).collect();
        for i in 0..n {
            let p = match (k, opt_f64(z, i)) {
                (Some(k), Some(z)) if !status.is_null(i) && status.value(i) == "ok" => {
                    let pc = k.back_project(u.value(i), v.value(i), z);
                    let pa = arm_from_cam.apply(pc);
                    [pc[0], pc[1], pc[2], pa[0], pa[1], pa[2]].map(Some)
                }
                _ => [None; 6],
            };
            for (c, x) in out.iter_mut().zip(p) {
                c.push(x);
            }
        }
        let extra: Vec<ArrayRef> = out
            .into_iter()
            .map(|c| Arc::new(Float64Array::from(c)) as ArrayRef)
            .collect();
        extend_batch(cands, extra, schema)
    }
}

impl Kind for ProjectConfig {
    const NAME: &'static str = "project";
    const ROLE: Role = Role::Frame;
    const SUMMARY: &'static str = SUMMARY;

    /// One input: a depth stage's candidates.
    fn outputs(
        &self,
        id: &str,
        inputs: &[InputTable],
    ) -> Result<Vec<TableDecl>, SchemaProblem> {
        let input = super::frames_input(inputs)?;
        super::require_columns(input, &CANDIDATE_COLUMNS)?;
        check_arm_transform(self.arm_transform, self.translation_m, self.rotation_xyzw)?;
        let extra = POINT_COLUMNS
            .iter()
            .map(|n| Field::new(*n, DataType::Float64, true))
            .collect();
        Ok(vec![TableDecl::by_session(
            id,
            extend_fields(&input.schema, extra),
        )])
    }

    fn operator(&self) -> Result<Operator, String> {
        Ok(Operator::Frame(Box::new(self.clone())))
    }
}
