//! `kind: gt_apples` — the simulator's ground truth as a table (a frame stage).
//!
//! One row per apple per frame from the bag's `/sim/apples` messages: id, centre in the colour
//! camera frame, radius, visible fraction, the full and the visible box. Frames without ground
//! truth (every real bag) give no rows, so the stage is harmless on real data.

use super::{Kind, Operator, Role};
use std::sync::Arc;

use datafusion::arrow::array::{
    ArrayRef, BooleanBuilder, Float64Builder, RecordBatch, StringBuilder, UInt32Builder,
    UInt64Builder,
};
use datafusion::arrow::datatypes::{DataType, Field, SchemaRef};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{FrameStage, InputTable, SchemaProblem, TableDecl};
use crate::io::frame::Needs;

/// One line for `reachflow stages`.
pub const SUMMARY: &str = "The simulator's ground truth (/sim/apples) as a table: one row per \
apple per frame with its id, centre in the colour camera frame (m), radius, visible fraction and \
boxes (colour pixels). Real bags have no ground truth and give no rows.";

/// Config of a `gt_apples` stage (no options yet).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GtApplesConfig {}

fn fields() -> Vec<Field> {
    let f = |n: &str| Field::new(n, DataType::Float64, false);
    let o = |n: &str| Field::new(n, DataType::Float64, true);
    vec![
        Field::new("frame", DataType::UInt32, false),
        Field::new("apple_id", DataType::UInt64, false),
        f("x_m"),
        f("y_m"),
        f("z_m"),
        f("radius_m"),
        f("visible_fraction"),
        f("x0"),
        f("y0"),
        f("x1"),
        f("y1"),
        o("vis_x0"),
        o("vis_y0"),
        o("vis_x1"),
        o("vis_y1"),
        Field::new("next_row", DataType::Boolean, false),
    ]
}

impl FrameStage for GtApplesConfig {
    fn needs(&self) -> Needs {
        Needs {
            rgb: false,
            depth: false,
            gt: true,
        }
    }

    fn run(
        &self,
        part: &super::Partition<'_>,
        schema: &SchemaRef,
        _ctx: &super::StageContext,
    ) -> Result<RecordBatch, String> {
        let frames = part.frames;
        let n: usize = frames
            .iter()
            .filter_map(|f| f.gt.as_ref())
            .map(|g| g.apples.len())
            .sum();
        let mut frame = UInt32Builder::with_capacity(n);
        let mut id = UInt64Builder::with_capacity(n);
        let mut num: Vec<Float64Builder> =
            (0..9).map(|_| Float64Builder::with_capacity(n)).collect();
        let mut vis: Vec<Float64Builder> =
            (0..4).map(|_| Float64Builder::with_capacity(n)).collect();
        let mut next = BooleanBuilder::with_capacity(n);
        let mut session = StringBuilder::with_capacity(n, n * 8);
        for f in frames {
            let Some(gt) = &f.gt else { continue };
            for a in &gt.apples {
                frame.append_value(f.frame);
                id.append_value(a.id);
                let vals = [
                    a.centre[0],
                    a.centre[1],
                    a.centre[2],
                    a.radius,
                    a.visible_fraction,
                    a.bbox[0],
                    a.bbox[1],
                    a.bbox[2],
                    a.bbox[3],
                ];
                for (b, v) in num.iter_mut().zip(vals) {
                    b.append_value(v);
                }
                for (k, b) in vis.iter_mut().enumerate() {
                    b.append_option(a.visible_bbox.map(|v| v[k]));
                }
                next.append_value(a.next_row);
                session.append_value(&f.session);
            }
        }
        let mut cols: Vec<ArrayRef> = vec![Arc::new(frame.finish()), Arc::new(id.finish())];
        cols.extend(num.iter_mut().map(|b| Arc::new(b.finish()) as ArrayRef));
        cols.extend(vis.iter_mut().map(|b| Arc::new(b.finish()) as ArrayRef));
        cols.push(Arc::new(next.finish()));
        cols.push(Arc::new(session.finish()));
        RecordBatch::try_new(schema.clone(), cols).map_err(|e| e.to_string())
    }
}

impl Kind for GtApplesConfig {
    const NAME: &'static str = "gt_apples";
    const ROLE: Role = Role::Frame;
    const SUMMARY: &'static str = SUMMARY;

    /// One input, a frames table.
    fn outputs(
        &self,
        id: &str,
        inputs: &[InputTable],
    ) -> Result<Vec<TableDecl>, SchemaProblem> {
        super::frames_input(inputs)?;
        Ok(vec![TableDecl::by_session(id, fields())])
    }

    fn operator(&self) -> Result<Operator, String> {
        Ok(Operator::Frame(Box::new(self.clone())))
    }
}
