//! `kind: depth` — the depth of every detection (a frame stage over a detections table).
//!
//! The box centre (u, v) is mapped to a depth pixel by `mapping: scale` (the paper's
//! u·512/1920, v·424/1080) or `mapping: registered` (both intrinsics and the colour–depth
//! extrinsic from /tf_static); the median of the valid values of the 5×5 patch there is the
//! depth; σ_Z and D_local come from the same place (docs/design.md §6). Every detection keeps a row:
//! `status` says `ok`, `boundary`, `no_depth`, `out_of_range` or `too_small` (a box far smaller
//! than an apple at that depth: the depth is something in front of it). Each row gets its
//! stable `candidate_id`.

use super::{Kind, Operator, Role};
use datafusion::arrow::array::{ArrayRef, Float64Array, RecordBatch, StringArray, UInt32Array};
use datafusion::arrow::datatypes::{DataType, Field, SchemaRef};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::table::cols::{candidate_id, col, f64_opt, f64s, strs, u32s, u64s};
use super::{FrameStage, InputTable, Partition, SchemaProblem, StageContext, TableDecl};
use crate::geometry::Pose;
use crate::geometry::depth::{self, Mapping, PatchParams};
use crate::io::frame::Needs;

/// One line for `reachflow stages`.
pub const SUMMARY: &str = "Depth at each detection: box centre → depth pixel (`mapping: scale`, \
the paper's, or `registered`, with intrinsics and the colour–depth extrinsic), median of the \
valid 5×5 patch, σ_Z and D_local. Every detection keeps a row with a status (ok | boundary | \
no_depth | out_of_range | too_small) and a stable candidate_id. Input: a detections table.";

/// How box centres find their depth pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum MappingKind {
    /// u·W_depth/W_colour, v·H_depth/H_colour (paper).
    Scale,
    /// Intrinsics of both cameras and the colour–depth extrinsic.
    #[default]
    Registered,
}

impl MappingKind {
    /// The name stored in tables.
    pub fn name(self) -> &'static str {
        match self {
            MappingKind::Scale => "scale",
            MappingKind::Registered => "registered",
        }
    }
}

/// Config of a `depth` stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct DepthConfig {
    /// `registered` (default) or `scale` (the paper's).
    pub mapping: MappingKind,
    /// Side of the patch whose valid values give the median depth, pixels (paper: 5).
    #[schemars(range(min = 1, max = 9))]
    pub patch_px: u32,
    /// Side of the D_local window, depth pixels.
    #[schemars(range(min = 1, max = 63))]
    pub window_px: u32,
    /// D_local counts window points within this distance of the candidate, metres.
    #[schemars(range(min = 0.0))]
    pub local_radius_m: f64,
    /// Fewest valid values in the patch for a depth (else `no_depth`). By default more than
    /// half the patch (13 of the 5×5): a median of fewer is as often a neighbour's depth (a
    /// leaf around a gap through which a far apple shows) as the apple's.
    #[schemars(range(min = 1))]
    pub min_valid_px: Option<u32>,
    /// Mapped pixels nearer than this to the depth image edge are `boundary`.
    pub border_px: u32,
    /// Depths below this are `out_of_range`, metres.
    #[schemars(range(min = 0.0))]
    pub min_range_m: f64,
    /// Depths above this are `out_of_range`, metres.
    #[schemars(range(min = 0.0))]
    pub max_range_m: f64,
    /// A box whose longer side is below this share of the diameter an apple of
    /// `object_radius_m` has at its depth gets `too_small`: its depth is something in front of
    /// it (a leaf around the gap a far apple shows through). Needs the colour CameraInfo; 0
    /// turns the check off.
    #[schemars(range(min = 0.0, max = 1.0))]
    pub min_size_ratio: f64,
    /// The object's radius for `min_size_ratio`, metres (the simulator's apples: 35–45 mm).
    #[schemars(range(min = 0.001))]
    pub object_radius_m: f64,
    /// `registered`: the depth camera's position in the colour optical frame, metres, used
    /// instead of /tf_static (for bags without that transform). Rotation is taken as identity.
    pub depth_translation_m: Option<[f64; 3]>,
}

impl Default for DepthConfig {
    fn default() -> Self {
        let p = PatchParams::default();
        DepthConfig {
            mapping: MappingKind::Registered,
            patch_px: p.patch_px,
            window_px: p.window_px,
            local_radius_m: p.local_radius_m,
            min_valid_px: None,
            border_px: p.border_px,
            min_range_m: p.min_range_m,
            max_range_m: p.max_range_m,
            min_size_ratio: 0.4,
            object_radius_m: 0.04,
            depth_translation_m: None,
        }
    }
}

/// The detection columns a depth stage reads.
pub const DETECTION_COLUMNS: [(&str, DataType); 8] = [
    ("frame", DataType::UInt32),
    ("det", DataType::UInt32),
    ("x0", DataType::Float64),
    ("y0", DataType::Float64),
    ("x1", DataType::Float64),
    ("y1", DataType::Float64),
    ("confidence", DataType::Float64),
    ("class", DataType::Utf8),
];

/// The candidates table's columns (besides `session`).
pub fn fields() -> Vec<Field> {
    let f = |n: &str| Field::new(n, DataType::Float64, false);
    let o = |n: &str| Field::new(n, DataType::Float64, true);
    vec![
        Field::new("frame", DataType::UInt32, false),
        Field::new("det", DataType::UInt32, false),
        Field::new("candidate_id", DataType::UInt64, false),
        f("x0"),
        f("y0"),
        f("x1"),
        f("y1"),
        f("confidence"),
        Field::new("class", DataType::Utf8, false),
        f("u"),
        f("v"),
        Field::new("mapping", DataType::Utf8, false),
        o("depth_u"),
        o("depth_v"),
        Field::new("depth_valid_px", DataType::UInt32, false),
        o("depth_median_m"),
        o("z_m"),
        o("sigma_z_m2"),
        o("d_local"),
        Field::new("status", DataType::Utf8, false),
    ]
}

impl DepthConfig {
    /// Values in the patch: `patch_px` rounded to odd (the patch is centred on a pixel), squared.
    fn patch_cells(&self) -> u32 {
        let side = 2 * (self.patch_px / 2) + 1;
        side * side
    }

    fn params(&self) -> PatchParams {
        PatchParams {
            patch_px: self.patch_px,
            window_px: self.window_px,
            local_radius_m: self.local_radius_m,
            min_valid: self.min_valid_px.unwrap_or(self.patch_cells() / 2 + 1),
            border_px: self.border_px,
            min_range_m: self.min_range_m,
            max_range_m: self.max_range_m,
        }
    }
}

struct Row {
    frame: u32,
    det: u32,
    id: u64,
    b: [f64; 4],
    confidence: f64,
    class: String,
    u: f64,
    v: f64,
    s: depth::DepthSample,
}

impl FrameStage for DepthConfig {
    fn needs(&self) -> Needs {
        Needs {
            rgb: false,
            depth: true,
            gt: false,
        }
    }

    fn run(
        &self,
        part: &Partition<'_>,
        schema: &SchemaRef,
        _ctx: &StageContext,
    ) -> Result<RecordBatch, String> {
        let dets = part.only_input("detections")?;
        if dets.num_rows() == 0 {
            // Nothing detected: no calibration is needed (a session without CameraInfo only
            // fails once it has something to measure).
            return Ok(RecordBatch::new_empty(schema.clone()));
        }
        let mapping = match self.mapping {
            MappingKind::Scale => Mapping::Scale,
            MappingKind::Registered => {
                let missing = |what: &str| {
                    format!(
                        "session `{}` has no {what}, which `mapping: registered` needs; \
                         use `mapping: scale`{}",
                        part.session,
                        if what.contains("transform") {
                            " or set `depth_translation_m`"
                        } else {
                            ""
                        }
                    )
                };
                let rgb = part.calib.rgb.ok_or_else(|| {
                    missing("usable colour CameraInfo (K all zero or no size counts as none)")
                })?;
                let depth = part.calib.depth.ok_or_else(|| {
                    missing("usable depth CameraInfo (K all zero or no size counts as none)")
                })?;
                let rgb_from_depth = match self.depth_translation_m {
                    Some(t) => Pose::from_translation(t),
                    None => part
                        .calib
                        .rgb_from_depth
                        .ok_or_else(|| missing("usable colour–depth transform on /tf_static"))?,
                };
                Mapping::Registered {
                    rgb,
                    depth,
                    rgb_from_depth,
                }
            }
        };
        let p = self.params();
        let frame = col::<UInt32Array>(dets, "frame")?;
        let det = col::<UInt32Array>(dets, "det")?;
        let bx = crate::table::cols::box_columns(dets)?;
        let conf = col::<Float64Array>(dets, "confidence")?;
        let class = col::<StringArray>(dets, "class")?;
        let mut rows = Vec::with_capacity(dets.num_rows());
        let mut fi = 0usize;
        for i in 0..dets.num_rows() {
            let fr = frame.value(i);
            while fi < part.frames.len() && part.frames[fi].frame < fr {
                fi += 1;
            }
            let f = part
                .frames
                .get(fi)
                .filter(|f| f.frame == fr)
                .ok_or_else(|| format!("detection of frame {fr} has no frame in the partition"))?;
            let b = [
                bx[0].value(i),
                bx[1].value(i),
                bx[2].value(i),
                bx[3].value(i),
            ];
            // Box edges → pixel-centre coordinates.
            let (u, v) = ((b[0] + b[2]) / 2.0 - 0.5, (b[1] + b[3]) / 2.0 - 0.5);
            let rgb_size = part
                .calib
                .rgb
                .map(|k| (k.width, k.height))
                .or(f.rgb.as_ref().map(|r| (r.width, r.height)))
                .unwrap_or((1920, 1080));
            let mut s = match &f.depth {
                Some(img) => depth::sample(u, v, rgb_size, img, &mapping, &p),
                None => return Err(format!("frame {fr} has no depth image")),
            };
            if let Some(k) = part.calib.rgb {
                let long = (b[2] - b[0]).max(b[3] - b[1]);
                depth::check_size(
                    &mut s,
                    long,
                    k.fx,
                    self.object_radius_m,
                    self.min_size_ratio,
                );
            }
            rows.push(Row {
                frame: fr,
                det: det.value(i),
                id: candidate_id(part.session, fr, det.value(i)),
                b,
                confidence: conf.value(i),
                class: class.value(i).to_string(),
                u,
                v,
                s,
            });
        }
        let mapping_name = self.mapping.name();
        let cols: Vec<ArrayRef> = vec![
            u32s(&rows, |r| r.frame),
            u32s(&rows, |r| r.det),
            u64s(&rows, |r| r.id),
            f64s(&rows, |r| r.b[0]),
            f64s(&rows, |r| r.b[1]),
            f64s(&rows, |r| r.b[2]),
            f64s(&rows, |r| r.b[3]),
            f64s(&rows, |r| r.confidence),
            strs(&rows, |r| r.class.as_str()),
            f64s(&rows, |r| r.u),
            f64s(&rows, |r| r.v),
            strs(&rows, |_| mapping_name),
            f64_opt(&rows, |r| Some(r.s.du)),
            f64_opt(&rows, |r| Some(r.s.dv)),
            u32s(&rows, |r| r.s.valid),
            f64_opt(&rows, |r| r.s.median_m),
            f64_opt(&rows, |r| r.s.z_m),
            f64_opt(&rows, |r| r.s.sigma_z_m2),
            f64_opt(&rows, |r| r.s.d_local),
            strs(&rows, |r| r.s.status.name()),
            strs(&rows, |_| part.session),
        ];
        RecordBatch::try_new(schema.clone(), cols).map_err(|e| e.to_string())
    }
}

impl Kind for DepthConfig {
    const NAME: &'static str = "depth";
    const ROLE: Role = Role::Frame;
    const SUMMARY: &'static str = SUMMARY;

    /// One input: a detections table.
    fn outputs(
        &self,
        id: &str,
        inputs: &[InputTable],
    ) -> Result<Vec<TableDecl>, SchemaProblem> {
        let input = super::frames_input(inputs)?;
        super::require_columns(input, &DETECTION_COLUMNS)?;
        if self.max_range_m.partial_cmp(&self.min_range_m) != Some(std::cmp::Ordering::Greater) {
            return Err(SchemaProblem {
                field: Some("max_range_m"),
                message: "max_range_m must be above min_range_m".into(),
            });
        }
        let cells = self.patch_cells();
        if let Some(v) = self.min_valid_px
            && v > cells
        {
            return Err(SchemaProblem {
                field: Some("min_valid_px"),
                message: format!(
                    "min_valid_px {v} is more than the patch holds ({cells} values for \
                     patch_px {}); lower it or widen patch_px",
                    self.patch_px
                ),
            });
        }
        Ok(vec![TableDecl::by_session(id, fields())])
    }

    fn operator(&self) -> Result<Operator, String> {
        Ok(Operator::Frame(Box::new(self.clone())))
    }
}
