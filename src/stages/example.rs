//! `kind: frame_index` — an example kind, compiled for the unit tests only: one row per frame
//! with its number. It shows what adding a kind takes: this file and its line in the registry
//! (`stages/mod.rs`). Parsing, the JSON Schema, `reachflow stages`, validation, caching and the
//! runner's frame pass all come from the registry; the test below runs it in a pipeline.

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

#[cfg(test)]
mod tests {
    use crate::sim::{SceneKind, SessionSpec, write_session};

    /// The example kind is usable everywhere a kind is, with no other site changed.
    #[test]
    fn a_new_kind_runs_in_a_pipeline() {
        let dir = tempfile::tempdir().expect("temp dir");
        let bags = dir.path().join("bags");
        std::fs::create_dir_all(&bags).expect("bags dir");
        let mut spec = SessionSpec::kinect("s1", 5, 11);
        spec.rgb_size = (64, 48);
        spec.depth_size = (32, 24);
        spec.scene = SceneKind::Pattern;
        write_session(&bags.join("s1.mcap"), &spec, &|_| {}).expect("write session");
        let file = dir.path().join("p.yaml");
        let text = format!(
            "name: t\nrun_dir: {}\nsources:\n  - {{id: frames, kind: mcap, paths: [\"{}/*.mcap\"]}}\n\
             stages:\n  - {{id: numbered, kind: frame_index, inputs: [frames], offset: 100}}\n",
            dir.path().join("run").display(),
            bags.display()
        );
        std::fs::write(&file, text).expect("pipeline file");
        let p = crate::config::load(&file).expect("the pipeline validates");
        assert!(crate::stages::kind_doc("frame_index").is_some());
        let opts = crate::runner::RunOptions {
            force: false,
            progress: crate::runner::progress::ProgressMode::Quiet,
        };
        let summary = crate::runner::run(&p, opts).expect("runs");
        let rows: u64 = summary
            .outcomes
            .iter()
            .filter(|o| o.id == "numbered")
            .flat_map(|o| o.rows.values())
            .sum();
        assert_eq!(rows, 5, "one row per frame");
        // A bad value is reported at its key by the schema the registry made from the type.
        std::fs::write(
            &file,
            "name: t\nsources:\n  - {id: frames, kind: mcap, paths: [x.mcap]}\nstages:\n  \
             - {id: numbered, kind: frame_index, inputs: [frames], offset: -1}\n",
        )
        .expect("pipeline file");
        let err = crate::config::load(&file).expect_err("a negative offset is refused");
        assert!(err.to_string().contains("offset"), "{err}");
    }
}
