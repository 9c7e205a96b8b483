//! What a kind is: the [`Kind`] trait every source, stage and experiment config implements,
//! and the operators it builds — a [`FrameStage`] run per partition of frames, a
//! [`TableStage`] run over finished tables, or a source read by the runner.
//!
//! A kind declares everything the rest of the system asks of it: its name and role, its
//! summary for `reachflow stages`, its config schema (schemars, from the type), the tables it
//! writes (from its input schemas, before any data is read), the files whose content goes into
//! its cache key, and what runs. The registry in `stages/mod.rs` lists each kind once.

use std::path::PathBuf;

use datafusion::arrow::array::RecordBatch;
use datafusion::arrow::datatypes::SchemaRef;
use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::Value;

use super::folders::FoldersSourceConfig;
use super::mcap::McapSourceConfig;
use crate::table::{InputTable, SchemaProblem, TableDecl};

/// Which section of a pipeline file a kind belongs to, and how the runner drives it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Reads recorded data and produces the frames of a session (`sources:`).
    Source,
    /// Runs once per frame on its decoded images and upstream rows (`stages:`).
    Frame,
    /// A columnar transform of whole tables (`stages:`).
    Table,
    /// An experiment over finished tables (`experiments:`).
    Experiment,
}

impl Role {
    /// The word used in docs and messages.
    pub fn name(self) -> &'static str {
        match self {
            Role::Source => "source",
            Role::Frame => "frame stage",
            Role::Table => "table stage",
            Role::Experiment => "experiment",
        }
    }

    /// The pipeline file's section that lists kinds of this role.
    pub fn section(self) -> &'static str {
        match self {
            Role::Source => "sources",
            Role::Frame | Role::Table => "stages",
            Role::Experiment => "experiments",
        }
    }
}

/// A kind of pipeline node: its typed config, and everything validation, caching, docs and the
/// runner need to know about it.
pub trait Kind:
    Serialize + DeserializeOwned + schemars::JsonSchema + Clone + std::fmt::Debug + Send + Sync
{
    /// The `kind:` value in a pipeline file.
    const NAME: &'static str;
    /// Where it goes and how it runs.
    const ROLE: Role;
    /// One paragraph on what it does (`reachflow stages`, the JSON Schema).
    const SUMMARY: &'static str;

    /// The tables a node of this kind with `id` writes, known from the kind alone, so problems
    /// in its config don't hide them from the inputs check. Most kinds write one table, `id`.
    fn table_names(id: &str) -> Vec<String> {
        vec![id.to_string()]
    }

    /// Declare the output tables from the input tables (none for a source), or say what is
    /// wrong with the config.
    fn outputs(&self, id: &str, inputs: &[InputTable]) -> Result<Vec<TableDecl>, SchemaProblem>;

    /// Files the config names whose content shapes the tables (an arm's URDF, a model): each
    /// `(key, path)` adds the file's blake3 under `key` to the canonical config, so editing the
    /// file re-runs the node.
    fn hashed_files(&self) -> Vec<(&'static str, &str)> {
        Vec::new()
    }

    /// Build what runs (loads models and arms).
    fn operator(&self) -> Result<Operator, String>;
}

/// What a kind runs.
pub enum Operator {
    /// A source: the runner reads (and, for folders, imports) the recordings it names.
    Source(Box<SourceSpec>),
    /// A frame stage, handed partitions of decoded frames.
    Frame(Box<dyn FrameStage>),
    /// A table stage or experiment, run once over its finished input tables.
    Table(Box<dyn TableStage>),
}

/// How a source finds its recordings.
#[derive(Debug, Clone)]
pub enum SourceSpec {
    /// ROS 2 MCAP recordings (or sessions generated into them).
    Mcap(McapSourceConfig),
    /// Kinect image folders, imported into MCAP first.
    Folders(FoldersSourceConfig),
}

/// The canonical config of `c` (defaults filled in) with the hashes of its files, as hashed
/// for caching.
pub fn canonical<K: Kind>(c: &K) -> Value {
    let mut v = serde_json::to_value(c).unwrap_or(Value::Null);
    if let Value::Object(o) = &mut v {
        for (key, path) in c.hashed_files() {
            o.insert(key.into(), Value::String(file_blake3(path)));
        }
    }
    v
}

/// Hex blake3 of a file's content, or "" when it cannot be read (validation reports that).
pub fn file_blake3(path: &str) -> String {
    std::fs::read(path)
        .map(|b| blake3::hash(&b).to_hex().to_string())
        .unwrap_or_default()
}

/// The runtime of a frame stage: what it needs decoded, and rows for a partition of frames.
pub trait FrameStage: Send + Sync {
    /// The images (and ground truth) this stage reads.
    fn needs(&self) -> crate::io::frame::Needs;
    /// Rows for the partition's frames (all of one session, in frame order), with the
    /// declared `schema`, in frame order.
    fn run(
        &self,
        part: &Partition<'_>,
        schema: &SchemaRef,
        ctx: &StageContext,
    ) -> Result<datafusion::arrow::array::RecordBatch, String>;
}

/// One partition of frames as a frame stage sees it.
#[derive(Debug, Clone, Copy)]
pub struct Partition<'a> {
    /// The session.
    pub session: &'a str,
    /// The decoded frames, in frame order (frames lost to damage in recover mode are absent).
    pub frames: &'a [crate::io::frame::Frame],
    /// The rows the stage's frame-stage inputs produced for these frames, in the order of the
    /// stage's `inputs` (source tables are not listed: their frames are `frames`).
    pub upstream: &'a [&'a datafusion::arrow::array::RecordBatch],
    /// The ids of the tables in `upstream`, in the same order.
    pub upstream_ids: &'a [String],
    /// The session's camera calibration.
    pub calib: &'a crate::geometry::SessionCalib,
}

impl<'a> Partition<'a> {
    /// The rows of the stage's one frame-stage input (`what` names it in the error).
    pub fn only_input(
        &self,
        what: &str,
    ) -> Result<&'a datafusion::arrow::array::RecordBatch, String> {
        match self.upstream {
            [one] => Ok(*one),
            _ => Err(format!("needs the rows of its {what} input")),
        }
    }
}

/// Where a running stage is: for stages that write files beside their table.
#[derive(Debug, Clone)]
pub struct StageContext {
    /// The run directory.
    pub run_dir: std::path::PathBuf,
    /// The stage's id.
    pub id: String,
}

/// The runtime of a table stage or experiment: one run over its registered input tables.
pub trait TableStage: Send + Sync {
    /// The units of work the run reports progress in, for the progress bar: `(count, unit)`.
    fn progress(&self) -> Option<(u64, &'static str)> {
        None
    }

    /// Files the stage writes beside its tables (a saved model): a missing one re-runs it.
    fn side_files(&self, _ctx: &StageContext) -> Vec<PathBuf> {
        Vec::new()
    }

    /// One list of batches per declared output table, in declaration order.
    fn run(&self, input: &TableInput<'_>) -> Result<TableOutput, String>;

    /// Loop `index` of the stage's independent loops on `data`, its result encoded for
    /// [`RemoteLoops::run`] to hand back: what a cluster's executor runs. A stage whose run
    /// hands loops to [`TableInput::remote`] implements it; the others have no loops to give.
    fn run_loop(&self, _data: &LoopData, _index: usize) -> Result<Vec<u8>, String> {
        Err("this kind has no loops to run on a cluster".into())
    }
}

/// What an experiment's loops learn from: the feature matrix and the oracle's labels (the rest of
/// its candidates' columns stay with the run that builds the tables).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LoopData {
    /// Features, row-major, `d` a row.
    pub x: Vec<f64>,
    /// Number of features.
    pub d: usize,
    /// The oracle's label per row (1 = reachable).
    pub y: Vec<u32>,
    /// Each row's orchard configuration, an index into `configs` (`u32::MAX`: unknown); empty
    /// when the experiment reads none.
    #[serde(default)]
    pub config: Vec<u32>,
    /// The configurations' names.
    #[serde(default)]
    pub configs: Vec<String>,
}

/// Runs a table stage's independent loops somewhere else: on a cluster's executors, when the run
/// has `--cluster`. The runner makes one for the node being run.
pub trait RemoteLoops: Sync {
    /// Run loops `0..count` of the node on `data`, each through [`TableStage::run_loop`] of the
    /// node's config on some executor; loop `i`'s result at `i`. `tick` is called once a loop.
    fn run(
        &self,
        data: &LoopData,
        count: usize,
        tick: &(dyn Fn() + Sync),
    ) -> Result<Vec<Vec<u8>>, String>;
}

/// What a table stage sees when it runs.
pub struct TableInput<'a> {
    /// Where it runs.
    pub ctx: &'a StageContext,
    /// Its inputs' schemas, in `inputs` order.
    pub inputs: &'a [InputTable],
    /// Its declared output tables.
    pub outputs: &'a [TableDecl],
    /// Runs a query over the input tables (registered under their names).
    pub query: &'a dyn Fn(&str) -> Result<Vec<RecordBatch>, String>,
    /// Counts one unit of the stage's [`TableStage::progress`].
    pub tick: &'a (dyn Fn() + Sync),
    /// Where its independent loops run when not here (a cluster), if anywhere.
    pub remote: Option<&'a dyn RemoteLoops>,
}

impl TableInput<'_> {
    /// The name of the first input table.
    pub fn first_input(&self) -> Result<&str, String> {
        self.inputs
            .first()
            .map(|t| t.name.as_str())
            .ok_or_else(|| "has no input".to_string())
    }

    /// The schema of the first declared table.
    pub fn first_schema(&self) -> Result<&SchemaRef, String> {
        self.outputs
            .first()
            .map(|d| &d.schema)
            .ok_or_else(|| "declares no table".to_string())
    }

    /// The output schemas, in declaration order.
    pub fn schemas(&self) -> Vec<SchemaRef> {
        self.outputs.iter().map(|d| d.schema.clone()).collect()
    }
}

/// What a table stage produced.
pub struct TableOutput {
    /// One list of batches per declared output table, in declaration order.
    pub tables: Vec<Vec<RecordBatch>>,
    /// What the progress line says when it is done (`"2,000 candidates"`).
    pub done: String,
}

impl TableOutput {
    /// One batch per declared table.
    pub fn one_each(batches: Vec<RecordBatch>, done: impl Into<String>) -> Self {
        Self {
            tables: batches.into_iter().map(|b| vec![b]).collect(),
            done: done.into(),
        }
    }
}
