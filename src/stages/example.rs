//! `kind: frame_index` — an example kind, compiled for the unit tests only: one row per frame
//! with its number. It shows what adding a kind takes: this file and its line in the registry
//! (`stages/mod.rs`). Parsing, the JSON Schema, `reachflow stages`, validation, caching and the
//! runner's frame pass all come from the registry; a test of the runner runs it in a pipeline.

use std::sync::Arc;

use datafusion::arrow::array::{RecordBatch, StringArray, UInt32Array};
use datafusion::arrow::datatypes::{DataType, Field, SchemaRef};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{
    FrameStage, InputTable, Kind, Operator, Partition, Role, SchemaProblem, StageContext,
    TableDecl, frames_input,
};
use crate::io::frame::Needs;

/// Config of a `frame_index` stage.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ExampleConfig {
    /// Added to every frame number.
    #[serde(default)]
    pub offset: u32,
}

impl Kind for ExampleConfig {
    const NAME: &'static str = "frame_index";
    const ROLE: Role = Role::Frame;
    const SUMMARY: &'static str = "One row per frame with its number plus `offset` (an example).";

    fn outputs(&self, id: &str, inputs: &[InputTable]) -> Result<Vec<TableDecl>, SchemaProblem> {
        frames_input(inputs)?;
        Ok(vec![TableDecl::by_session(
            id,
            vec![Field::new("frame", DataType::UInt32, false)],
        )])
    }

    fn operator(&self) -> Result<Operator, String> {
        Ok(Operator::Frame(Box::new(self.clone())))
    }
}

impl FrameStage for ExampleConfig {
    fn needs(&self) -> Needs {
        Needs::default()
    }

    fn run(
        &self,
        part: &Partition<'_>,
        schema: &SchemaRef,
        _: &StageContext,
    ) -> Result<RecordBatch, String> {
        let frames: UInt32Array = part.frames.iter().map(|f| f.frame + self.offset).collect();
        let sessions = StringArray::from(vec![part.session; part.frames.len()]);
        RecordBatch::try_new(schema.clone(), vec![Arc::new(frames), Arc::new(sessions)])
            .map_err(|e| e.to_string())
    }
}
