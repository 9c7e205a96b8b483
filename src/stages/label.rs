//! `kind: label` — the IK oracle's verdict on every accepted candidate (docs/design.md §5).
//!
//! A frame stage over a project stage's points: for each candidate with `status = ok` the
//! oracle (`analytic` or `numeric`, see [`crate::arm`]) looks for a q that puts the gripper tip on
//! p_arm with the gripper horizontal. What else decides the label is `collision`:
//!
//! - `margin` (the default, the paper's oracle): a function of the point and the arm alone. The
//!   q must keep the collision-avoidance margin of [`crate::arm::margin`] (every joint a margin
//!   inside its limits, the wrist clear of the carriage). Reasons: reachable | x_travel |
//!   out_of_reach | joint_limit (from the arm's own limits) | joint_margin | arm_clearance.
//! - `corridor` (an extension beyond the paper): the arm's own limits, then the approach
//!   corridor is checked against the frame's other candidates and the frame's depth points
//!   (moved into the arm frame with the depth intrinsics, the colour ← depth transform of
//!   /tf_static and this stage's arm transform). Reasons: reachable | x_travel | out_of_reach |
//!   joint_limit | blocked_fruit | blocked_canopy.
//!
//! The stage's arm transform must be the one the points were projected with (checked on every
//! row). One row per accepted candidate: `reachable`, `reason`, q1..q5 (d1, d2 in metres; θ3, θ4,
//! θ5 in radians; null when no q exists within the arm's limits; for the margin reasons the q
//! within the limits), the corridor counts (under `margin` what the corridor would see, not
//! part of the verdict), `oracle` and `oracle_ns` (the wall time of the deciding IK call alone;
//! the search for a finer reason is not timed).

use super::{Kind, Operator, Role};
use std::path::Path;
use std::time::Instant;

use datafusion::arrow::array::{ArrayRef, Float64Array, RecordBatch, UInt32Array, UInt64Array};
use datafusion::arrow::datatypes::{DataType, Field, SchemaRef};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::table::cols::{bools, col, f64_opt, f64s, opt_f64, strs, u32s, u64s};
use super::project::{ArmTransform, IDENTITY_Q, PAPER_T};
use super::{FrameStage, InputTable, Partition, SchemaProblem, StageContext, TableDecl};
use crate::arm::analytic::Pprrr;
use crate::arm::corridor::{CorridorConfig, ObstacleGrid, fruit_in_corridor};
use crate::arm::margin::MarginConfig;
use crate::arm::numeric::{Dls, NumericConfig};
use crate::arm::{ArmError, Chain, Oracle, Reason};
use crate::geometry::Pose;
use crate::io::frame::Needs;

/// One line for `reachflow stages`.
pub const SUMMARY: &str = "Labels each accepted candidate of a project stage's points with the \
IK oracle (`analytic`: exact, for the PPRRR horizontal-gripper family; `numeric`: damped least \
squares from several seeds, any URDF chain) under `collision: margin` (the paper's oracle, the \
default: every joint a margin inside its limits, the wrist clear of the carriage) or \
`collision: corridor` (the arm's limits, then the approach corridor against the frame's other \
candidates and depth points): reachable, reason (reachable | x_travel | out_of_reach | \
joint_limit | joint_margin | arm_clearance | blocked_fruit | blocked_canopy), q1..q5, corridor \
counts, oracle and oracle_ns.";

/// Which IK oracle labels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum OracleKind {
    /// Closed form plus an exact 1-D solve over d2 (PPRRR family only; microseconds).
    #[default]
    Analytic,
    /// Damped least squares with joint limits from several seeds (any chain).
    Numeric,
}

/// What besides the arm's joint limits decides a label.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Collision {
    /// The paper's oracle: the collision-avoidance margin of `margin` (a function of the point
    /// and the arm alone).
    #[default]
    Margin,
    /// An extension beyond the paper: the arm's own limits, then the approach corridor clear of
    /// the scene (the frame's other candidates and depth points; settings in `corridor`).
    Corridor,
}

/// The reference arm.
pub const DEFAULT_URDF: &str = "data/arms/orchard_pprrr.urdf";

/// The blake3 of a URDF file's bytes (empty when unreadable: validation reports that file).
pub fn urdf_blake3(path: &str) -> String {
    std::fs::read(path)
        .map(|b| blake3::hash(&b).to_hex().to_string())
        .unwrap_or_default()
}

/// Config of a `label` stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct LabelConfig {
    /// `analytic` (default) or `numeric`.
    pub oracle: OracleKind,
    /// The arm's URDF, relative to the working directory. Its content is part of the cache key.
    pub urdf: String,
    /// Settings of the numeric oracle.
    pub numeric: NumericConfig,
    /// `margin` (default: the paper's oracle) or `corridor` (the scene's approach corridor).
    pub collision: Collision,
    /// The collision-avoidance margin of `collision: margin`.
    pub margin: MarginConfig,
    /// The approach corridor of `collision: corridor`.
    pub corridor: CorridorConfig,
    /// Use every n-th depth pixel (in both directions) as a corridor obstacle point; each then
    /// counts as n² points, so `max_blocking_points` keeps its full-resolution meaning.
    #[schemars(range(min = 1, max = 16))]
    pub depth_stride_px: u32,
    /// Where the arm ← colour camera transform comes from; must match the project stage's.
    pub arm_transform: ArmTransform,
    /// t of p_arm = R·p_cam + t, metres (paper: [0.76, 0.44, 0.485]).
    pub translation_m: [f64; 3],
    /// R of p_arm = R·p_cam + t as a quaternion x, y, z, w (paper: identity).
    pub rotation_xyzw: [f64; 4],
}

impl Default for LabelConfig {
    fn default() -> Self {
        LabelConfig {
            oracle: OracleKind::Analytic,
            urdf: DEFAULT_URDF.to_string(),
            numeric: NumericConfig::default(),
            collision: Collision::Margin,
            margin: MarginConfig::default(),
            corridor: CorridorConfig::default(),
            depth_stride_px: 1,
            arm_transform: ArmTransform::Fixed,
            translation_m: PAPER_T,
            rotation_xyzw: IDENTITY_Q,
        }
    }
}

const INPUT_COLUMNS: [(&str, DataType); 9] = [
    ("frame", DataType::UInt32),
    ("det", DataType::UInt32),
    ("candidate_id", DataType::UInt64),
    ("p_cam_x", DataType::Float64),
    ("p_cam_y", DataType::Float64),
    ("p_cam_z", DataType::Float64),
    ("p_arm_x", DataType::Float64),
    ("p_arm_y", DataType::Float64),
    ("p_arm_z", DataType::Float64),
];

/// The labels table's columns (besides `session`).
pub fn fields() -> Vec<Field> {
    let f = |n: &str, t: DataType, null: bool| Field::new(n, t, null);
    vec![
        f("frame", DataType::UInt32, false),
        f("det", DataType::UInt32, false),
        f("candidate_id", DataType::UInt64, false),
        f("p_arm_x", DataType::Float64, false),
        f("p_arm_y", DataType::Float64, false),
        f("p_arm_z", DataType::Float64, false),
        f("reachable", DataType::Boolean, false),
        f("reason", DataType::Utf8, false),
        f("q1", DataType::Float64, true),
        f("q2", DataType::Float64, true),
        f("q3", DataType::Float64, true),
        f("q4", DataType::Float64, true),
        f("q5", DataType::Float64, true),
        f("blocking_fruit", DataType::UInt32, false),
        f("blocking_points", DataType::UInt32, false),
        f("oracle", DataType::Utf8, false),
        f("oracle_ns", DataType::UInt64, false),
    ]
}

/// One IK solver.
#[derive(Debug)]
pub enum Solver {
    /// The exact one.
    Analytic(Pprrr),
    /// Damped least squares.
    Numeric(Dls),
}

impl Solver {
    /// The solver as the trait.
    pub fn oracle(&self) -> &dyn Oracle {
        match self {
            Solver::Analytic(a) => a,
            Solver::Numeric(n) => n,
        }
    }

    /// The finest reason this solver can give for a failed solve (the numeric one's untimed
    /// diagnosis; the analytic one's own reason is exact).
    fn diagnose(&self, target: [f64; 3], r: Reason) -> Reason {
        match self {
            Solver::Numeric(n) => n.diagnose(target),
            Solver::Analytic(_) => r,
        }
    }

    /// The solve with the finest reason.
    fn solve_diagnosed(&self, target: [f64; 3]) -> Result<Vec<f64>, Reason> {
        self.oracle()
            .solve(target)
            .map_err(|r| self.diagnose(target, r))
    }
}

/// The oracle a label stage runs: the arm's own limits, and under `collision: margin` the same
/// solver within the margins.
#[derive(Debug)]
pub struct LabelOracle {
    /// Within the arm's own limits (the corridor oracle's kinematics, and the diagnosis).
    limits: Solver,
    /// Under `margin`: (within the joint margins only, within the margins and the clearance).
    margins: Option<(Solver, Solver)>,
}

impl LabelOracle {
    /// Load the URDF and build the oracle, or say what is wrong with it.
    pub fn load(
        urdf: &str,
        kind: OracleKind,
        numeric: &NumericConfig,
        collision: Collision,
        margin: &MarginConfig,
    ) -> Result<Self, String> {
        let chain = Chain::from_urdf_file(Path::new(urdf)).map_err(|e| e.to_string())?;
        if chain.dof() != 5 {
            return Err(format!(
                "{urdf}: the labels table stores five joints (q1..q5); `{}` has {}",
                chain.name,
                chain.dof()
            ));
        }
        if !margin.is_finite() {
            return Err("every margin must be a finite number".into());
        }
        let at = |e: ArmError| format!("{urdf}: {e}");
        Ok(match kind {
            OracleKind::Analytic => {
                let a = Pprrr::new(chain).map_err(at)?;
                let margins = match collision {
                    Collision::Corridor => None,
                    Collision::Margin => Some((
                        Solver::Analytic(a.with_margins(margin, false).map_err(at)?),
                        Solver::Analytic(a.with_margins(margin, true).map_err(at)?),
                    )),
                };
                LabelOracle {
                    limits: Solver::Analytic(a),
                    margins,
                }
            }
            OracleKind::Numeric => {
                let margins = match collision {
                    Collision::Corridor => None,
                    Collision::Margin => Some((
                        Solver::Numeric(
                            Dls::with_margins(&chain, numeric, margin, false).map_err(at)?,
                        ),
                        Solver::Numeric(
                            Dls::with_margins(&chain, numeric, margin, true).map_err(at)?,
                        ),
                    )),
                };
                LabelOracle {
                    limits: Solver::Numeric(Dls::new(chain, numeric)),
                    margins,
                }
            }
        })
    }

    /// The solver within the arm's own limits.
    pub fn limits(&self) -> &dyn Oracle {
        self.limits.oracle()
    }

    /// `analytic` or `numeric`.
    pub fn name(&self) -> &'static str {
        self.limits.oracle().name()
    }

    /// Which collision rule it applies.
    pub fn collision(&self) -> Collision {
        if self.margins.is_some() {
            Collision::Margin
        } else {
            Collision::Corridor
        }
    }

    /// The kinematic verdict and the time of the deciding IK call alone: under `margin` the
    /// solve within the margins (a failure is then diagnosed, untimed, against the plain
    /// limits and the joint margins alone); under `corridor` the solve within the limits.
    /// Under `margin` a failure within the margins that the plain limits allow is
    /// `Err(JointMargin | ArmClearance)` with that q beside it.
    pub fn solve_timed(&self, target: [f64; 3]) -> (Verdict, u64) {
        let Some((joints_only, strict)) = &self.margins else {
            let t0 = Instant::now();
            let r = self.limits.oracle().solve(target);
            let ns = t0.elapsed().as_nanos() as u64;
            let v = match r {
                Ok(q) => Verdict::Reachable(q),
                Err(r) => Verdict::Unreachable(self.limits.diagnose(target, r)),
            };
            return (v, ns);
        };
        let t0 = Instant::now();
        let r = strict.oracle().solve(target);
        let ns = t0.elapsed().as_nanos() as u64;
        if let Ok(q) = r {
            return (Verdict::Reachable(q), ns);
        }
        let v = match self.limits.solve_diagnosed(target) {
            Err(r) => Verdict::Unreachable(r),
            Ok(q) => {
                let reason = if joints_only.oracle().solve(target).is_err() {
                    Reason::JointMargin
                } else {
                    Reason::ArmClearance
                };
                Verdict::WithinLimitsOnly(reason, q)
            }
        };
        (v, ns)
    }
}

/// What an oracle says of one target.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// A q within every constraint of the oracle.
    Reachable(Vec<f64>),
    /// A q within the arm's limits, but not within the margins (the reason says which).
    WithinLimitsOnly(Reason, Vec<f64>),
    /// No q within the arm's limits.
    Unreachable(Reason),
}

impl Verdict {
    /// The reason before any corridor check, and the q within the arm's limits.
    pub fn into_parts(self) -> (Reason, Option<Vec<f64>>) {
        match self {
            Verdict::Reachable(q) => (Reason::Reachable, Some(q)),
            Verdict::WithinLimitsOnly(r, q) => (r, Some(q)),
            Verdict::Unreachable(r) => (r, None),
        }
    }
}

impl LabelConfig {
    /// The blake3 of the URDF's bytes, for the cache key.
    pub fn urdf_hash(&self) -> String {
        urdf_blake3(&self.urdf)
    }

    /// The runtime stage (loads the arm).
    pub fn build(&self) -> Result<LabelStage, String> {
        Ok(LabelStage {
            cfg: self.clone(),
            oracle: LabelOracle::load(
                &self.urdf,
                self.oracle,
                &self.numeric,
                self.collision,
                &self.margin,
            )?,
        })
    }
}

/// A label stage ready to run.
#[derive(Debug)]
pub struct LabelStage {
    cfg: LabelConfig,
    oracle: LabelOracle,
}

/// An accepted candidate of a frame: its row in the input and its point in the arm frame.
type Target = (usize, [f64; 3]);

struct Row {
    frame: u32,
    det: u32,
    id: u64,
    p: [f64; 3],
    reason: Reason,
    q: Option<Vec<f64>>,
    fruit: u32,
    points: u32,
    ns: u64,
}

/// The label of one target given its frame's obstacles: kinematics (with the margins under
/// `collision: margin`), then under `collision: corridor` the corridor. The corridor counts are
/// returned under both. `point_weight` is the number of depth pixels each grid point stands
/// for (stride²), so the blocking count is always in full-resolution depth points.
pub fn label_one(
    oracle: &LabelOracle,
    corridor: &CorridorConfig,
    grid: &ObstacleGrid,
    targets: &[[f64; 3]],
    me: usize,
    point_weight: u32,
) -> (Reason, Option<Vec<f64>>, u32, u32, u64) {
    let t = targets[me];
    let (verdict, ns) = oracle.solve_timed(t);
    let fruit = fruit_in_corridor(t, targets, me, corridor);
    let points = grid
        .count_in_corridor(t, corridor)
        .saturating_mul(point_weight.max(1));
    let (reason, q) = verdict.into_parts();
    match (reason, oracle.collision()) {
        (Reason::Reachable, Collision::Corridor) => {
            let reason = if fruit > 0 {
                Reason::BlockedFruit
            } else if points > corridor.max_blocking_points {
                Reason::BlockedCanopy
            } else {
                Reason::Reachable
            };
            (reason, q, fruit, points, ns)
        }
        (reason, _) => (reason, q, fruit, points, ns),
    }
}

impl LabelStage {
    fn arm_from_rgb(&self, part: &Partition<'_>) -> Result<Pose, String> {
        super::project::arm_from_rgb(
            self.cfg.arm_transform,
            self.cfg.translation_m,
            self.cfg.rotation_xyzw,
            part,
        )
    }
}

/// Per target, the inclusive depth-pixel rectangle (u0, u1, v0, v1) its corridor box can
/// project into; targets whose box is wholly outside the image give none.
fn corridor_rects(
    arm_from_depth: &Pose,
    k: &crate::geometry::Intrinsics,
    targets: &[[f64; 3]],
    c: &CorridorConfig,
    w: usize,
    h: usize,
) -> Vec<(usize, usize, usize, usize)> {
    if w == 0 || h == 0 {
        return Vec::new();
    }
    let depth_from_arm = arm_from_depth.inverse();
    let mut out = Vec::with_capacity(targets.len());
    for t in targets {
        let (mut u0, mut u1, mut v0, mut v1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        let mut whole = false;
        for corner in 0..8 {
            let x = t[0]
                + if corner & 1 == 0 {
                    -c.radius_m
                } else {
                    c.radius_m
                };
            let y = t[1]
                + if corner & 2 == 0 {
                    -c.radius_m
                } else {
                    c.radius_m
                };
            let z = t[2] - if corner & 4 == 0 { c.length_m } else { 0.0 };
            let p = depth_from_arm.apply([x, y, z]);
            match k.project(p) {
                Some((u, v)) if p[2] > 1e-3 && u.is_finite() && v.is_finite() => {
                    u0 = u0.min(u);
                    u1 = u1.max(u);
                    v0 = v0.min(v);
                    v1 = v1.max(v);
                }
                _ => whole = true,
            }
        }
        if whole {
            out.push((0, w - 1, 0, h - 1));
            continue;
        }
        let (wf, hf) = ((w - 1) as f64, (h - 1) as f64);
        if u1 < -1.0 || v1 < -1.0 || u0 > wf + 1.0 || v0 > hf + 1.0 {
            continue;
        }
        let clamp = |v: f64, hi: f64| v.clamp(0.0, hi) as usize;
        out.push((
            clamp((u0 - 1.0).floor(), wf),
            clamp((u1 + 1.0).ceil(), wf),
            clamp((v0 - 1.0).floor(), hf),
            clamp((v1 + 1.0).ceil(), hf),
        ));
    }
    out
}

/// The frame's depth points in the arm frame that could lie in some target's corridor, indexed:
/// every `stride`-th valid depth pixel, back-projected with the depth intrinsics `k` and moved by
/// `arm_from_depth`, kept when inside the box spanned by the targets' corridors.
pub fn obstacle_grid(
    depth: &crate::image::DepthImage,
    arm_from_depth: &Pose,
    k: &crate::geometry::Intrinsics,
    targets: &[[f64; 3]],
    c: &CorridorConfig,
    stride: u32,
) -> ObstacleGrid {
    // Targets beyond a kilometre (corrupt depth) cannot be near any depth point; leaving them
    // out keeps the boxes and grids below finite and small.
    let targets: Vec<[f64; 3]> = targets
        .iter()
        .copied()
        .filter(|t| t.iter().all(|v| v.is_finite() && v.abs() < 1e3))
        .collect();
    let targets = &targets[..];
    if targets.is_empty() {
        return ObstacleGrid::default();
    }
    let (mut x0, mut x1, mut y0, mut y1, mut z0, mut z1) =
        (f64::MAX, f64::MIN, f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for t in targets {
        x0 = x0.min(t[0] - c.radius_m);
        x1 = x1.max(t[0] + c.radius_m);
        y0 = y0.min(t[1] - c.radius_m);
        y1 = y1.max(t[1] + c.radius_m);
        z0 = z0.min(t[2] - c.length_m);
        z1 = z1.max(t[2]);
    }
    let stride = stride.max(1) as usize;
    let (w, h) = (depth.width as usize, depth.height as usize);
    // p_arm = R·(z·(a_u, b_v, 1)) + t = z·(a_u·R₀ + (b_v·R₁ + R₂)) + t with R's columns R₀..R₂,
    // a_u = (u − cx)/fx, b_v = (v − cy)/fy: one column term per u and one row term per v, so
    // each pixel costs three multiply–adds (this loop runs over every depth pixel of a frame).
    let r = arm_from_depth.0.rotation.to_rotation_matrix();
    let r = r.matrix();
    let t = arm_from_depth.translation();
    let col: Vec<[f64; 3]> = (0..w)
        .map(|u| {
            let a = (u as f64 - k.cx) / k.fx;
            [a * r[(0, 0)], a * r[(1, 0)], a * r[(2, 0)]]
        })
        .collect();
    // Only points near some target's axis can count: a bitmap of the (x, y) cells of side
    // `radius_m` around each target (3 × 3), over the targets' box.
    let cell = c.radius_m.max(1e-3);
    let (nx, ny) = (
        ((x1 - x0) / cell).clamp(0.0, 4095.0) as usize + 1,
        ((y1 - y0) / cell).clamp(0.0, 4095.0) as usize + 1,
    );
    let mut near = vec![false; nx * ny];
    for t in targets {
        let (cx, cy) = (((t[0] - x0) / cell) as i64, ((t[1] - y0) / cell) as i64);
        for dy in -1..=1 {
            for dx in -1..=1 {
                let (ix, iy) = (cx + dx, cy + dy);
                if ix >= 0 && iy >= 0 && (ix as usize) < nx && (iy as usize) < ny {
                    near[iy as usize * nx + ix as usize] = true;
                }
            }
        }
    }
    // Only pixels that can see some corridor are read: each corridor's bounding box projected
    // into the depth image (a convex box lies inside the hull of its corners' projections; a
    // box reaching behind the camera takes the whole image).
    let rects = corridor_rects(arm_from_depth, k, targets, c, w, h);
    let mut spans: Vec<(usize, usize)> = Vec::new();
    let mut pts = Vec::new();
    for v in (0..h).step_by(stride) {
        spans.clear();
        spans.extend(
            rects
                .iter()
                .filter(|r| r.2 <= v && v <= r.3)
                .map(|r| (r.0, r.1)),
        );
        if spans.is_empty() {
            continue;
        }
        spans.sort_unstable();
        let b = (v as f64 - k.cy) / k.fy;
        let row = [
            b * r[(0, 1)] + r[(0, 2)],
            b * r[(1, 1)] + r[(1, 2)],
            b * r[(2, 1)] + r[(2, 2)],
        ];
        let line = &depth.m[(v * w).min(depth.m.len())..((v + 1) * w).min(depth.m.len())];
        let mut next_u = 0usize; // pixels before this are done (spans overlap)
        for &(a, bu) in spans.iter() {
            let start = a.max(next_u).div_ceil(stride) * stride;
            let end = (bu + 1).min(line.len());
            next_u = next_u.max(end);
            for u in (start..end).step_by(stride) {
                let zf = line[u];
                let z = zf as f64;
                if !(z.is_finite() && z > 0.0) {
                    continue;
                }
                let pz = z * (col[u][2] + row[2]) + t[2];
                if pz < z0 || pz > z1 {
                    continue;
                }
                let px = z * (col[u][0] + row[0]) + t[0];
                let py = z * (col[u][1] + row[1]) + t[1];
                if px >= x0 && px <= x1 && py >= y0 && py <= y1 {
                    let (ix, iy) = (
                        (((px - x0) / cell) as usize).min(nx - 1),
                        (((py - y0) / cell) as usize).min(ny - 1),
                    );
                    if near[iy * nx + ix] {
                        pts.push([px as f32, py as f32, pz as f32]);
                    }
                }
            }
        }
    }
    ObstacleGrid::build(&pts, c.radius_m)
}

impl FrameStage for LabelStage {
    fn needs(&self) -> Needs {
        Needs {
            depth: true,
            ..Needs::default()
        }
    }

    fn run(
        &self,
        part: &Partition<'_>,
        schema: &SchemaRef,
        _ctx: &StageContext,
    ) -> Result<RecordBatch, String> {
        let pts = part.only_input("points")?;
        let frame = col::<UInt32Array>(pts, "frame")?;
        let det = col::<UInt32Array>(pts, "det")?;
        let id = col::<UInt64Array>(pts, "candidate_id")?;
        let pc: Vec<&Float64Array> = ["p_cam_x", "p_cam_y", "p_cam_z"]
            .iter()
            .map(|n| col::<Float64Array>(pts, n))
            .collect::<Result<_, _>>()?;
        let pa: Vec<&Float64Array> = ["p_arm_x", "p_arm_y", "p_arm_z"]
            .iter()
            .map(|n| col::<Float64Array>(pts, n))
            .collect::<Result<_, _>>()?;
        // Accepted candidates, grouped by frame (whatever the row order).
        let mut by_frame: std::collections::BTreeMap<u32, Vec<Target>> = Default::default();
        let mut arm_from_rgb = None;
        for i in 0..pts.num_rows() {
            let (Some(x), Some(y), Some(z)) =
                (opt_f64(pa[0], i), opt_f64(pa[1], i), opt_f64(pa[2], i))
            else {
                continue;
            };
            let cam = [opt_f64(pc[0], i), opt_f64(pc[1], i), opt_f64(pc[2], i)];
            let [Some(cx), Some(cy), Some(cz)] = cam else {
                continue;
            };
            let t = match arm_from_rgb {
                Some(t) => t,
                None => *arm_from_rgb.insert(self.arm_from_rgb(part)?),
            };
            let want = t.apply([cx, cy, cz]);
            // Written as "not close" so that a NaN is a mismatch too.
            let close = |d: f64| d.abs() <= 1e-6;
            if (0..3).any(|k| !close(want[k] - [x, y, z][k])) {
                return Err(format!(
                    "session `{}` frame {}: the points' p_arm is not this stage's arm transform \
                     of p_cam ({:?} vs {:?}); give `label` the same arm_transform / \
                     translation_m / rotation_xyzw as the project stage",
                    part.session,
                    frame.value(i),
                    [x, y, z],
                    want
                ));
            }
            by_frame
                .entry(frame.value(i))
                .or_default()
                .push((i, [x, y, z]));
        }
        let mut rows = Vec::new();
        if !by_frame.is_empty() {
            let arm_from_rgb = arm_from_rgb.ok_or("no arm transform")?;
            let (Some(k), Some(rgb_from_depth)) = (part.calib.depth, part.calib.rgb_from_depth)
            else {
                return Err(format!(
                    "session `{}` has no depth CameraInfo or no colour ← depth transform on \
                     /tf_static; the corridor check needs the depth points in the arm frame",
                    part.session
                ));
            };
            let arm_from_depth = Pose(arm_from_rgb.0 * rgb_from_depth.0);
            let stride = self.cfg.depth_stride_px.max(1);
            let weight = stride.saturating_mul(stride);
            for (f, cands) in by_frame.iter() {
                let frame_img = part
                    .frames
                    .iter()
                    .find(|x| x.frame == *f)
                    .and_then(|x| x.depth.as_ref());
                let targets: Vec<[f64; 3]> = cands.iter().map(|(_, p)| *p).collect();
                let grid = match frame_img {
                    Some(d) if (d.width, d.height) != (k.width, k.height) => {
                        return Err(format!(
                            "session `{}` frame {f}: the depth image is {}×{} but its CameraInfo \
                             says {}×{}; the corridor's depth points would be misplaced",
                            part.session, d.width, d.height, k.width, k.height
                        ));
                    }
                    Some(d) => obstacle_grid(
                        d,
                        &arm_from_depth,
                        &k,
                        &targets,
                        &self.cfg.corridor,
                        self.cfg.depth_stride_px,
                    ),
                    None => {
                        return Err(format!(
                            "session `{}` frame {f}: no depth image to check the corridor",
                            part.session
                        ));
                    }
                };
                for (me, (i, p)) in cands.iter().enumerate() {
                    let (reason, q, fruit, points, ns) = label_one(
                        &self.oracle,
                        &self.cfg.corridor,
                        &grid,
                        &targets,
                        me,
                        weight,
                    );
                    rows.push(Row {
                        frame: *f,
                        det: det.value(*i),
                        id: id.value(*i),
                        p: *p,
                        reason,
                        q,
                        fruit,
                        points,
                        ns,
                    });
                }
            }
        }
        let name = self.oracle.name();
        let mut cols: Vec<ArrayRef> = vec![
            u32s(&rows, |r| r.frame),
            u32s(&rows, |r| r.det),
            u64s(&rows, |r| r.id),
            f64s(&rows, |r| r.p[0]),
            f64s(&rows, |r| r.p[1]),
            f64s(&rows, |r| r.p[2]),
            bools(&rows, |r| r.reason == Reason::Reachable),
            strs(&rows, |r| r.reason.as_str()),
        ];
        for k in 0..5 {
            cols.push(f64_opt(&rows, |r| {
                r.q.as_ref().and_then(|q| q.get(k).copied())
            }));
        }
        cols.push(u32s(&rows, |r| r.fruit));
        cols.push(u32s(&rows, |r| r.points));
        cols.push(strs(&rows, |_| name));
        cols.push(u64s(&rows, |r| r.ns));
        cols.push(strs(&rows, |_| part.session));
        RecordBatch::try_new(schema.clone(), cols).map_err(|e| e.to_string())
    }
}


impl Kind for LabelConfig {
    const NAME: &'static str = "label";
    const ROLE: Role = Role::Frame;
    const SUMMARY: &'static str = SUMMARY;

    /// One input: a project stage's points. The URDF is loaded (and checked for the analytic
    /// family) here, so `validate` reports a bad arm.
    fn outputs(
        &self,
        id: &str,
        inputs: &[InputTable],
    ) -> Result<Vec<TableDecl>, SchemaProblem> {
        let input = super::frames_input(inputs)?;
        super::require_columns(input, &INPUT_COLUMNS)?;
        super::project::check_arm_transform(
            self.arm_transform,
            self.translation_m,
            self.rotation_xyzw,
        )?;
        if !Path::new(&self.urdf).is_file() {
            return Err(SchemaProblem {
                field: Some("urdf"),
                message: format!(
                    "URDF file `{}` {} (paths are relative to the working \
                     directory; the reference arm is {DEFAULT_URDF})",
                    self.urdf,
                    crate::stages::not_a_file(&self.urdf)
                ),
            });
        }
        // The arm alone first, so that a bad URDF is reported at `urdf` and a margin that
        // leaves a joint no range at `margin`.
        let plain = MarginConfig::default();
        LabelOracle::load(
            &self.urdf,
            self.oracle,
            &self.numeric,
            Collision::Corridor,
            &plain,
        )
        .map_err(|message| SchemaProblem {
            field: Some("urdf"),
            message,
        })?;
        LabelOracle::load(
            &self.urdf,
            self.oracle,
            &self.numeric,
            self.collision,
            &self.margin,
        )
        .map_err(|message| SchemaProblem {
            field: Some("margin"),
            message,
        })?;
        Ok(vec![TableDecl::by_session(id, fields())])
    }

    fn hashed_files(&self) -> Vec<(&'static str, &str)> {
        vec![("urdf_blake3", &self.urdf)]
    }

    fn operator(&self) -> Result<Operator, String> {
        Ok(Operator::Frame(Box::new(self.build()?)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Intrinsics;
    use crate::image::DepthImage;

    #[test]
    fn the_fast_depth_transform_matches_the_pose() {
        let k = Intrinsics {
            width: 40,
            height: 30,
            fx: 36.0,
            fy: 35.0,
            cx: 19.5,
            cy: 14.5,
        };
        let m: Vec<f32> = (0..1200)
            .map(|i| {
                if i % 17 == 0 {
                    0.0
                } else {
                    0.9 + (i % 23) as f32 * 0.01
                }
            })
            .collect();
        let depth = DepthImage {
            width: 40,
            height: 30,
            m,
        };
        let pose = Pose::from_tq([0.7, 0.4, 0.5], [0.05, -0.1, 0.02, 1.0]).unwrap();
        let c = CorridorConfig {
            exclude_radius_m: 0.0,
            ..CorridorConfig::default()
        };
        let targets = [[0.7, 0.4, 1.6], [1.0, 0.6, 1.7], [0.4, 0.2, 1.55]];
        let fast = obstacle_grid(&depth, &pose, &k, &targets, &c, 1);
        let mut pts = Vec::new();
        for v in 0..30 {
            for u in 0..40 {
                let z = depth.m[v * 40 + u] as f64;
                if z > 0.0 {
                    let p = pose.apply(k.back_project(u as f64, v as f64, z));
                    pts.push([p[0] as f32, p[1] as f32, p[2] as f32]);
                }
            }
        }
        let slow = ObstacleGrid::build(&pts, c.radius_m);
        assert!(!fast.is_empty());
        assert!(targets.iter().all(|t| slow.count_in_corridor(*t, &c) > 0));
        for t in targets {
            assert_eq!(
                fast.count_in_corridor(t, &c),
                slow.count_in_corridor(t, &c),
                "{t:?}"
            );
        }
    }
}
