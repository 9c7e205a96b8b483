//! `kind: envelope` — the arm's reachable workspace in three views with a run's labelled
//! candidates on top (paper Fig. 3); a table stage.
//!
//! Samples the joint space of the URDF arm (see [`crate::arm::envelope`]), writes
//! `<run>/_envelope/<id>/{top,side,front}.{png,svg}`, and a table of the occupied cells (view,
//! cell corner h_m / v_m, cell_m) so the envelope itself is queryable. The input is a label
//! stage's table (p_arm_x/y/z and reason), or none for the bare envelope.

use super::{Kind, Operator, Role, TableInput, TableOutput, TableStage};
use std::path::Path;
use std::sync::Arc;

use datafusion::arrow::array::{Array, ArrayRef, Float64Array, RecordBatch, StringArray};
use datafusion::arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::label::DEFAULT_URDF;
use super::{InputTable, SchemaProblem, TableDecl};
use crate::arm::analytic::Pprrr;
use crate::arm::envelope::{Marker, draw, sample};
use crate::arm::{Chain, Reason};

/// One line for `reachflow stages`.
pub const SUMMARY: &str = "Samples the arm's joint space (gripper horizontal) and draws the \
reachable envelope in top, side and front views with the input labels' candidates on top \
(reachable cyan, blocked orange, unreachable purple) as PNG and SVG under \
<run>/_envelope/<id>/; the table lists the envelope's cells per view. Input: a label stage (or \
none).";

/// Config of an `envelope` stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct EnvelopeConfig {
    /// The arm's URDF (PPRRR horizontal-gripper family), relative to the working directory.
    pub urdf: String,
    /// Step between revolute joint samples, degrees.
    #[schemars(range(min = 0.1, max = 10.0))]
    pub step_deg: f64,
    /// Side of the envelope's cells, metres.
    #[schemars(range(min = 0.002, max = 0.2))]
    pub cell_m: f64,
    /// Draw at most this many candidates (an even sample of the input rows).
    pub max_candidates: u32,
}

impl Default for EnvelopeConfig {
    fn default() -> Self {
        EnvelopeConfig {
            urdf: DEFAULT_URDF.to_string(),
            step_deg: 0.5,
            cell_m: 0.01,
            max_candidates: 20_000,
        }
    }
}

impl EnvelopeConfig {
    fn arm(&self) -> Result<Pprrr, String> {
        if !Path::new(&self.urdf).is_file() {
            return Err(format!(
                "URDF file `{}` {} (paths are relative to the working directory)",
                self.urdf,
                crate::stages::not_a_file(&self.urdf)
            ));
        }
        let chain = Chain::from_urdf_file(Path::new(&self.urdf)).map_err(|e| e.to_string())?;
        Pprrr::new(chain).map_err(|e| format!("{}: {e}", self.urdf))
    }

    /// The query that reads the candidates from input table `t`.
    pub fn input_query(&self, t: &str) -> String {
        format!("SELECT p_arm_x, p_arm_y, p_arm_z, reason FROM \"{t}\"")
    }

    /// Sample, draw into `dir`, and return the cells table.
    pub fn run(
        &self,
        rows: &[RecordBatch],
        schema: &SchemaRef,
        dir: &Path,
    ) -> Result<RecordBatch, String> {
        let arm = self.arm()?;
        let env = sample(&arm, self.step_deg, self.cell_m);
        let mut markers = Vec::new();
        for b in rows {
            let get = |i: usize| {
                b.column(i)
                    .as_any()
                    .downcast_ref::<Float64Array>()
                    .ok_or("p_arm columns must be Float64")
            };
            let (x, y, z) = (get(0)?, get(1)?, get(2)?);
            let reason = b
                .column(3)
                .as_any()
                .downcast_ref::<StringArray>()
                .ok_or("reason must be text")?;
            for i in 0..b.num_rows() {
                if x.is_null(i) || y.is_null(i) || z.is_null(i) || reason.is_null(i) {
                    continue;
                }
                let r = Reason::ALL
                    .into_iter()
                    .find(|r| r.as_str() == reason.value(i))
                    .unwrap_or(Reason::OutOfReach);
                markers.push(Marker {
                    p: [x.value(i), y.value(i), z.value(i)],
                    reason: r,
                });
            }
        }
        let keep = self.max_candidates.max(1) as usize;
        if markers.len() > keep {
            let step = markers.len() as f64 / keep as f64;
            markers = (0..keep)
                .map(|k| markers[(k as f64 * step) as usize])
                .collect();
        }
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        let titles = [
            "Top view: reachable envelope and candidates",
            "Side view: reachable envelope and candidates",
            "Front view: reachable envelope and candidates",
        ];
        for (v, t) in env.views.iter().zip(titles) {
            draw(&env, v, &markers, t, dir)?;
        }
        let mut view = Vec::new();
        let mut h = Vec::new();
        let mut vv = Vec::new();
        for v in &env.views {
            for &(i, j) in &v.cells {
                view.push(v.name);
                h.push(i as f64 * env.cell_m);
                vv.push(j as f64 * env.cell_m);
            }
        }
        let n = view.len();
        let cols: Vec<ArrayRef> = vec![
            Arc::new(StringArray::from(view)),
            Arc::new(Float64Array::from(h)),
            Arc::new(Float64Array::from(vv)),
            Arc::new(Float64Array::from(vec![env.cell_m; n])),
        ];
        RecordBatch::try_new(schema.clone(), cols).map_err(|e| e.to_string())
    }
}

impl Kind for EnvelopeConfig {
    const NAME: &'static str = "envelope";
    const ROLE: Role = Role::Table;
    const SUMMARY: &'static str = SUMMARY;

    /// Zero inputs or one with p_arm_x/y/z and reason.
    fn outputs(
        &self,
        id: &str,
        inputs: &[InputTable],
    ) -> Result<Vec<TableDecl>, SchemaProblem> {
        match inputs {
            [] => {}
            [one] => super::require_columns(
                one,
                &[
                    ("p_arm_x", DataType::Float64),
                    ("p_arm_y", DataType::Float64),
                    ("p_arm_z", DataType::Float64),
                    ("reason", DataType::Utf8),
                ],
            )?,
            _ => {
                return Err(SchemaProblem {
                    field: Some("inputs"),
                    message: format!(
                        "takes at most one input (a label stage), got {}",
                        inputs.len()
                    ),
                });
            }
        }
        self.arm().map_err(|message| SchemaProblem {
            field: Some("urdf"),
            message,
        })?;
        Ok(vec![TableDecl {
            name: id.to_string(),
            schema: Arc::new(Schema::new(vec![
                Field::new("view", DataType::Utf8, false),
                Field::new("h_m", DataType::Float64, false),
                Field::new("v_m", DataType::Float64, false),
                Field::new("cell_m", DataType::Float64, false),
            ])),
            by_session: false,
        }])
    }

    fn hashed_files(&self) -> Vec<(&'static str, &str)> {
        vec![("urdf_blake3", &self.urdf)]
    }

    fn operator(&self) -> Result<Operator, String> {
        Ok(Operator::Table(Box::new(self.clone())))
    }
}

impl TableStage for EnvelopeConfig {
    fn run(&self, input: &TableInput<'_>) -> Result<TableOutput, String> {
        let rows = match input.inputs.first() {
            Some(t) => (input.query)(&self.input_query(&t.name))
                .map_err(|e| format!("reading `{}` failed: {e}", t.name))?,
            None => Vec::new(),
        };
        let dir = input.ctx.run_dir.join("_envelope").join(&input.ctx.id);
        let schema = input.first_schema()?;
        let batch = EnvelopeConfig::run(self, &rows, schema, &dir)?;
        Ok(TableOutput::one_each(vec![batch], ""))
    }
}
