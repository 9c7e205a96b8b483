//! The stage registry: every source, stage and experiment kind a pipeline file may name.
//!
//! One `match` per question (parse a config, declare output tables, document the kind) keeps the
//! list of kinds in one place; `reachflow stages`, the pipeline JSON Schema and validation all read
//! it. A kind's config is a serde struct validated without data; its output schema is declared from
//! its input schemas, so `reachflow validate` can check a whole pipeline before reading a byte.

pub mod active_learning;
pub mod claims;
pub mod depth;
pub mod detect;
pub mod envelope;
pub mod featurize;
pub mod filter;
pub mod filter_eval;
pub mod frame_quality;
pub mod gt_apples;
pub mod label;
pub mod learn_input;
pub mod mcap;
pub mod overlays;
pub mod perception_eval;
pub mod previews;
pub mod project;
pub mod sql;


use datafusion::arrow::datatypes::SchemaRef;

pub use crate::table::{InputTable, SchemaProblem, TableDecl, cols, frames_input, require_columns};
use serde_json::Value;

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
}

/// What `reachflow stages` shows for a kind.
#[derive(Debug, Clone)]
pub struct KindDoc {
    /// The `kind:` value.
    pub name: &'static str,
    /// Where it goes and how it runs.
    pub role: Role,
    /// One paragraph on what it does.
    pub summary: &'static str,
    /// The JSON Schema of its own config fields (without `id`, `kind`, `inputs`).
    pub schema: Value,
}

/// The source kinds, in the order `reachflow stages` lists them.
pub const SOURCE_KINDS: &[&str] = &["mcap", "folders"];
/// The stage kinds (frame and table stages).
pub const STAGE_KINDS: &[&str] = &[
    "detect",
    "depth",
    "project",
    "featurize",
    "label",
    "envelope",
    "filter",
    "perception_eval",
    "overlays",
    "frame_quality",
    "gt_apples",
    "previews",
    "sql",
];
/// The experiment kinds (`experiments:`): they run after the stages they read, like table
/// stages, and may write several tables.
pub const EXPERIMENT_KINDS: &[&str] = &["active_learning", "filter_eval"];

/// Every kind with its docs and config schema.
pub fn kinds() -> Vec<KindDoc> {
    vec![
        KindDoc {
            name: "mcap",
            role: Role::Source,
            summary: mcap::SUMMARY,
            schema: schema_of::<mcap::McapSourceConfig>(),
        },
        KindDoc {
            name: "folders",
            role: Role::Source,
            summary: mcap::FOLDERS_SUMMARY,
            schema: schema_of::<mcap::FoldersSourceConfig>(),
        },
        KindDoc {
            name: "detect",
            role: Role::Frame,
            summary: detect::SUMMARY,
            schema: schema_of::<detect::DetectConfig>(),
        },
        KindDoc {
            name: "depth",
            role: Role::Frame,
            summary: depth::SUMMARY,
            schema: schema_of::<depth::DepthConfig>(),
        },
        KindDoc {
            name: "project",
            role: Role::Frame,
            summary: project::SUMMARY,
            schema: schema_of::<project::ProjectConfig>(),
        },
        KindDoc {
            name: "featurize",
            role: Role::Frame,
            summary: featurize::SUMMARY,
            schema: schema_of::<featurize::FeaturizeConfig>(),
        },
        KindDoc {
            name: "label",
            role: Role::Frame,
            summary: label::SUMMARY,
            schema: schema_of::<label::LabelConfig>(),
        },
        KindDoc {
            name: "envelope",
            role: Role::Table,
            summary: envelope::SUMMARY,
            schema: schema_of::<envelope::EnvelopeConfig>(),
        },
        KindDoc {
            name: "filter",
            role: Role::Table,
            summary: filter::SUMMARY,
            schema: schema_of::<filter::FilterConfig>(),
        },
        KindDoc {
            name: "perception_eval",
            role: Role::Frame,
            summary: perception_eval::SUMMARY,
            schema: schema_of::<perception_eval::PerceptionEvalConfig>(),
        },
        KindDoc {
            name: "overlays",
            role: Role::Frame,
            summary: overlays::SUMMARY,
            schema: schema_of::<overlays::OverlaysConfig>(),
        },
        KindDoc {
            name: "frame_quality",
            role: Role::Frame,
            summary: frame_quality::SUMMARY,
            schema: schema_of::<frame_quality::FrameQualityConfig>(),
        },
        KindDoc {
            name: "gt_apples",
            role: Role::Frame,
            summary: gt_apples::SUMMARY,
            schema: schema_of::<gt_apples::GtApplesConfig>(),
        },
        KindDoc {
            name: "previews",
            role: Role::Frame,
            summary: previews::SUMMARY,
            schema: schema_of::<previews::PreviewsConfig>(),
        },
        KindDoc {
            name: "sql",
            role: Role::Table,
            summary: sql::SUMMARY,
            schema: schema_of::<sql::SqlConfig>(),
        },
        KindDoc {
            name: "active_learning",
            role: Role::Experiment,
            summary: active_learning::SUMMARY,
            schema: schema_of::<active_learning::ActiveLearningConfig>(),
        },
        KindDoc {
            name: "filter_eval",
            role: Role::Experiment,
            summary: filter_eval::SUMMARY,
            schema: schema_of::<filter_eval::FilterEvalConfig>(),
        },
    ]
}

/// The docs of one kind.
pub fn kind_doc(name: &str) -> Option<KindDoc> {
    kinds().into_iter().find(|k| k.name == name)
}

fn schema_of<T: schemars::JsonSchema>() -> Value {
    let schema = schemars::SchemaGenerator::default().into_root_schema_for::<T>();
    let mut v = serde_json::to_value(schema).unwrap_or(Value::Null);
    add_integer_bounds(&mut v);
    v
}

/// schemars marks `u32` fields with `format: uint32`, which JSON Schema validators ignore; add
/// the `maximum` so an out-of-range number is reported at its key, not by serde later.
fn add_integer_bounds(v: &mut Value) {
    match v {
        Value::Object(o) => {
            let max = match o.get("format").and_then(Value::as_str) {
                Some("uint8") => Some(u64::from(u8::MAX)),
                Some("uint16") => Some(u64::from(u16::MAX)),
                Some("uint32") => Some(u64::from(u32::MAX)),
                Some("uint64") | Some("uint") => Some(i64::MAX as u64),
                _ => None,
            };
            if let Some(m) = max {
                o.entry("maximum").or_insert(Value::from(m));
            }
            for x in o.values_mut() {
                add_integer_bounds(x);
            }
        }
        Value::Array(a) => a.iter_mut().for_each(add_integer_bounds),
        _ => {}
    }
}

/// Why `path`, which is not a file, cannot be read as one: "is a folder, not a file" or "does not
/// exist", for messages about a file a pipeline names.
pub fn not_a_file(path: &str) -> &'static str {
    if std::path::Path::new(path).is_dir() {
        "is a folder, not a file"
    } else {
        "does not exist"
    }
}

/// The tables a source of `kind` with `id` writes (known from the kind alone, so problems in
/// its config don't hide them from the inputs check).
pub fn source_table_names(kind: &str, id: &str) -> Vec<String> {
    match kind {
        "mcap" | "folders" => mcap::outputs(id).into_iter().map(|t| t.name).collect(),
        _ => vec![id.to_string()],
    }
}

/// The tables a stage or experiment of `kind` with `id` writes (known from the kind alone).
pub fn node_table_names(kind: &str, id: &str) -> Vec<String> {
    match kind {
        "active_learning" => active_learning::table_names(id),
        "filter_eval" => filter_eval::table_names(id),
        _ => vec![id.to_string()],
    }
}

/// A parsed source config.
#[derive(Debug, Clone)]
pub enum SourceConfig {
    /// ROS 2 MCAP recordings.
    Mcap(mcap::McapSourceConfig),
    /// Kinect image folders, recorded into MCAP first.
    Folders(mcap::FoldersSourceConfig),
}

impl SourceConfig {
    /// Build from the kind-specific fields (already schema-checked).
    pub fn parse(kind: &str, fields: Value) -> Result<Self, String> {
        match kind {
            "mcap" => serde_json::from_value(fields)
                .map(SourceConfig::Mcap)
                .map_err(|e| e.to_string()),
            "folders" => serde_json::from_value(fields)
                .map(SourceConfig::Folders)
                .map_err(|e| e.to_string()),
            other => Err(format!("unknown source kind `{other}`")),
        }
    }

    /// The canonical config (defaults filled in), hashed for caching.
    pub fn canonical(&self) -> Value {
        match self {
            SourceConfig::Mcap(c) => serde_json::to_value(c).unwrap_or(Value::Null),
            SourceConfig::Folders(c) => serde_json::to_value(c).unwrap_or(Value::Null),
        }
    }

    /// The tables this source writes.
    pub fn outputs(&self, id: &str) -> Vec<TableDecl> {
        match self {
            SourceConfig::Mcap(_) | SourceConfig::Folders(_) => mcap::outputs(id),
        }
    }
}

/// A parsed stage config.
#[derive(Debug, Clone)]
pub enum StageConfig {
    /// Apple detection.
    Detect(detect::DetectConfig),
    /// Depth at each detection.
    Depth(depth::DepthConfig),
    /// 3-D points in camera and arm frame.
    Project(project::ProjectConfig),
    /// The 9 features.
    Featurize(featurize::FeaturizeConfig),
    /// The IK oracle's labels.
    Label(label::LabelConfig),
    /// The workspace envelope and its figures.
    Envelope(envelope::EnvelopeConfig),
    /// A saved model applied to candidates.
    Filter(filter::FilterConfig),
    /// The active-learning experiments.
    ActiveLearning(active_learning::ActiveLearningConfig),
    /// The IK-filter evaluation.
    FilterEval(filter_eval::FilterEvalConfig),
    /// Perception against ground truth.
    PerceptionEval(perception_eval::PerceptionEvalConfig),
    /// Boxes drawn on sampled frames.
    Overlays(overlays::OverlaysConfig),
    /// Per-frame image statistics.
    FrameQuality(frame_quality::FrameQualityConfig),
    /// The simulator's ground truth.
    GtApples(gt_apples::GtApplesConfig),
    /// PNG previews of sampled frames.
    Previews(previews::PreviewsConfig),
    /// A SQL query over input tables.
    Sql(sql::SqlConfig),
}

impl StageConfig {
    /// Build from the kind-specific fields (already schema-checked).
    pub fn parse(kind: &str, fields: Value) -> Result<Self, String> {
        let r = match kind {
            "detect" => serde_json::from_value(fields).map(StageConfig::Detect),
            "depth" => serde_json::from_value(fields).map(StageConfig::Depth),
            "project" => serde_json::from_value(fields).map(StageConfig::Project),
            "featurize" => serde_json::from_value(fields).map(StageConfig::Featurize),
            "label" => serde_json::from_value(fields).map(StageConfig::Label),
            "envelope" => serde_json::from_value(fields).map(StageConfig::Envelope),
            "filter" => serde_json::from_value(fields).map(StageConfig::Filter),
            "active_learning" => serde_json::from_value(fields).map(StageConfig::ActiveLearning),
            "filter_eval" => serde_json::from_value(fields).map(StageConfig::FilterEval),
            "perception_eval" => serde_json::from_value(fields).map(StageConfig::PerceptionEval),
            "overlays" => serde_json::from_value(fields).map(StageConfig::Overlays),
            "frame_quality" => serde_json::from_value(fields).map(StageConfig::FrameQuality),
            "gt_apples" => serde_json::from_value(fields).map(StageConfig::GtApples),
            "previews" => serde_json::from_value(fields).map(StageConfig::Previews),
            "sql" => serde_json::from_value(fields).map(StageConfig::Sql),
            other => return Err(format!("unknown stage kind `{other}`")),
        };
        r.map_err(|e| e.to_string())
    }

    /// How the runner drives this stage.
    pub fn role(&self) -> Role {
        match self {
            StageConfig::Sql(_) | StageConfig::Envelope(_) | StageConfig::Filter(_) => Role::Table,
            StageConfig::ActiveLearning(_) | StageConfig::FilterEval(_) => Role::Experiment,
            _ => Role::Frame,
        }
    }

    /// The canonical config (defaults filled in), hashed for caching. Stages that read an arm
    /// add the URDF's content hash, so editing the arm re-runs them; the filter adds its model's.
    pub fn canonical(&self) -> Value {
        let with_hash = |v: Result<Value, serde_json::Error>, key: &str, file: &str| {
            v.map(|mut v| {
                if let Value::Object(o) = &mut v {
                    o.insert(key.into(), Value::String(label::urdf_blake3(file)));
                }
                v
            })
        };
        let v = match self {
            StageConfig::Label(c) => with_hash(serde_json::to_value(c), "urdf_blake3", &c.urdf),
            StageConfig::Envelope(c) => with_hash(serde_json::to_value(c), "urdf_blake3", &c.urdf),
            StageConfig::Filter(c) => with_hash(serde_json::to_value(c), "model_blake3", &c.model),
            StageConfig::FilterEval(c) => {
                with_hash(serde_json::to_value(c), "urdf_blake3", &c.urdf)
            }
            StageConfig::ActiveLearning(c) => serde_json::to_value(c),
            StageConfig::Detect(c) => serde_json::to_value(c),
            StageConfig::Depth(c) => serde_json::to_value(c),
            StageConfig::Project(c) => serde_json::to_value(c),
            StageConfig::Featurize(c) => serde_json::to_value(c),
            StageConfig::PerceptionEval(c) => serde_json::to_value(c),
            StageConfig::Overlays(c) => serde_json::to_value(c),
            StageConfig::FrameQuality(c) => serde_json::to_value(c),
            StageConfig::GtApples(c) => serde_json::to_value(c),
            StageConfig::Previews(c) => serde_json::to_value(c),
            StageConfig::Sql(c) => serde_json::to_value(c),
        };
        v.unwrap_or(Value::Null)
    }

    /// Declare the output tables from the input tables, or say what is wrong.
    pub fn outputs(
        &self,
        id: &str,
        inputs: &[InputTable],
    ) -> Result<Vec<TableDecl>, SchemaProblem> {
        match self {
            StageConfig::Detect(c) => c.outputs(id, inputs),
            StageConfig::Depth(c) => c.outputs(id, inputs),
            StageConfig::Project(c) => c.outputs(id, inputs),
            StageConfig::Featurize(c) => c.outputs(id, inputs),
            StageConfig::Label(c) => c.outputs(id, inputs),
            StageConfig::Envelope(c) => c.outputs(id, inputs),
            StageConfig::Filter(c) => c.outputs(id, inputs),
            StageConfig::ActiveLearning(c) => c.outputs(id, inputs),
            StageConfig::FilterEval(c) => c.outputs(id, inputs),
            StageConfig::PerceptionEval(c) => c.outputs(id, inputs),
            StageConfig::Overlays(c) => c.outputs(id, inputs),
            StageConfig::FrameQuality(c) => c.outputs(id, inputs),
            StageConfig::GtApples(c) => c.outputs(id, inputs),
            StageConfig::Previews(c) => c.outputs(id, inputs),
            StageConfig::Sql(c) => c.outputs(id, inputs),
        }
    }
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

impl StageConfig {
    /// Build the runtime of a frame stage (loads models; `None` for table stages).
    pub fn build_frame_stage(&self) -> Result<Option<Box<dyn FrameStage>>, String> {
        Ok(Some(match self {
            StageConfig::Detect(c) => Box::new(c.build()?),
            StageConfig::Depth(c) => Box::new(c.clone()),
            StageConfig::Project(c) => Box::new(c.clone()),
            StageConfig::Featurize(c) => Box::new(c.clone()),
            StageConfig::Label(c) => Box::new(c.build()?),
            StageConfig::PerceptionEval(c) => Box::new(c.clone()),
            StageConfig::Overlays(c) => Box::new(c.clone()),
            StageConfig::FrameQuality(c) => Box::new(c.clone()),
            StageConfig::GtApples(c) => Box::new(c.clone()),
            StageConfig::Previews(c) => Box::new(c.clone()),
            StageConfig::Sql(_)
            | StageConfig::Envelope(_)
            | StageConfig::Filter(_)
            | StageConfig::ActiveLearning(_)
            | StageConfig::FilterEval(_) => return Ok(None),
        }))
    }
}

/// The text `reachflow stages` prints for one kind: role, summary and every config field with
/// its type, default and doc.
pub fn describe(d: &KindDoc) -> String {
    let mut s = format!("{} ({})\n", d.name, d.role.name());
    s.push_str(&wrap(d.summary, 4));
    let common = match d.role {
        Role::Source => "    id (string, required): unique id; names the node's tables\n",
        Role::Experiment => {
            "    id (string, required): unique id; names the experiment's tables (<id>, <id>_…)\n    inputs (list of table names, required): what the experiment reads\n"
        }
        _ => {
            "    id (string, required): unique id; names the node's table\n    inputs (list of table names, required): what the stage reads\n"
        }
    };
    s.push_str("  fields:\n");
    s.push_str(common);
    describe_props(&d.schema, &d.schema, "", &mut s);
    s.push('\n');
    s
}

fn describe_props(root: &Value, node: &Value, prefix: &str, out: &mut String) {
    let node = deref(root, node);
    let Some(props) = node.get("properties").and_then(Value::as_object) else {
        return;
    };
    let required: Vec<&str> = node
        .get("required")
        .and_then(Value::as_array)
        .map(|a| a.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    for (name, p) in props {
        let target = deref(root, p);
        let ty = type_name(root, p);
        let mut line = format!("    {prefix}{name} ({ty}");
        if required.contains(&name.as_str()) {
            line.push_str(", required");
        } else if let Some(def) = p.get("default").or_else(|| target.get("default"))
            && !def.is_object()
        {
            line.push_str(&format!(", default {def}"));
        }
        line.push(')');
        let doc = p
            .get("description")
            .or_else(|| target.get("description"))
            .and_then(Value::as_str)
            .unwrap_or("");
        if !doc.is_empty() {
            line.push_str(": ");
            line.push_str(&doc.split_whitespace().collect::<Vec<_>>().join(" "));
        }
        out.push_str(&line);
        out.push('\n');
        if target.get("properties").is_some() {
            describe_props(root, target, &format!("{prefix}{name}."), out);
        } else if let Some(inner) = nullable_object(root, p) {
            describe_props(root, inner, &format!("{prefix}{name}."), out);
        }
    }
}

fn deref<'a>(root: &'a Value, v: &'a Value) -> &'a Value {
    match v
        .get("$ref")
        .and_then(Value::as_str)
        .and_then(|r| r.strip_prefix('#'))
    {
        Some(p) => root.pointer(p).unwrap_or(v),
        None => v,
    }
}

fn nullable_object<'a>(root: &'a Value, v: &'a Value) -> Option<&'a Value> {
    let branches = v.get("anyOf").or_else(|| v.get("oneOf"))?.as_array()?;
    branches
        .iter()
        .map(|b| deref(root, b))
        .find(|b| b.get("properties").is_some())
}

fn type_name(root: &Value, v: &Value) -> String {
    let t = deref(root, v);
    if let Some(e) = t.get("enum").and_then(Value::as_array) {
        let opts: Vec<String> = e
            .iter()
            .filter_map(Value::as_str)
            .map(str::to_string)
            .collect();
        return format!("one of {}", opts.join(" | "));
    }
    if let Some(variants) = t.get("oneOf").and_then(Value::as_array) {
        let opts: Vec<String> = variants
            .iter()
            .filter_map(|b| {
                b.get("const")
                    .or_else(|| b.get("enum").and_then(|e| e.get(0)))
            })
            .filter_map(Value::as_str)
            .map(str::to_string)
            .collect();
        if !opts.is_empty() {
            return format!("one of {}", opts.join(" | "));
        }
    }
    if let Some(inner) = nullable_object(root, v) {
        let _ = inner;
        return "mapping, optional".into();
    }
    match t.get("type") {
        Some(Value::String(s)) if s == "array" => {
            let item = t
                .get("items")
                .map(|i| type_name(root, i))
                .unwrap_or_else(|| "any".into());
            format!("list of {item}")
        }
        Some(Value::String(s)) if s == "object" => "mapping".into(),
        Some(Value::String(s)) => s.clone(),
        Some(Value::Array(a)) => {
            let names: Vec<&str> = a
                .iter()
                .filter_map(Value::as_str)
                .filter(|s| *s != "null")
                .collect();
            format!("{}, optional", names.join(" or "))
        }
        _ => "any".into(),
    }
}

fn wrap(text: &str, indent: usize) -> String {
    let mut out = String::new();
    let mut line = String::new();
    for word in text.split_whitespace() {
        if line.len() + word.len() + 1 > 96 - indent && !line.is_empty() {
            out.push_str(&" ".repeat(indent));
            out.push_str(&line);
            out.push('\n');
            line.clear();
        }
        if !line.is_empty() {
            line.push(' ');
        }
        line.push_str(word);
    }
    if !line.is_empty() {
        out.push_str(&" ".repeat(indent));
        out.push_str(&line);
        out.push('\n');
    }
    out
}
