//! The kinds a pipeline file may name: every source, stage and experiment, listed once in the
//! registry below.
//!
//! A kind is one file here: its config struct (serde + schemars, validated without data), its
//! docs, and its [`Kind`] impl (name, role, summary, declared outputs, hashed files, operator).
//! [`registry!`] makes the rest from the list: [`KindConfig`] (one variant per kind) with its
//! exhaustive dispatch, [`kinds`] (docs and JSON Schemas, in the order `reachflow stages`
//! lists them) and [`table_names`]. Adding a kind is its file plus one line in the list.

pub mod claims;
pub mod describe;
pub mod kind;
pub mod learn_input;

use serde_json::Value;

pub use crate::table::{InputTable, SchemaProblem, TableDecl, cols, frames_input, require_columns};
pub use describe::describe;
pub use kind::{
    FrameStage, Kind, LoopData, Operator, Partition, RemoteLoops, Role, SourceSpec, StageContext,
    TableInput, TableOutput, TableStage, canonical,
};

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

impl KindDoc {
    fn of<K: Kind>() -> Self {
        KindDoc {
            name: K::NAME,
            role: K::ROLE,
            summary: K::SUMMARY,
            schema: schema_of::<K>(),
        }
    }
}

/// The registry: `module::Config => Variant` per kind, in the order `reachflow stages` lists
/// them. Declares each kind's module and generates [`KindConfig`] with every match over kinds,
/// so a kind left out of one of them cannot compile.
macro_rules! registry {
    ($($(#[$attr:meta])* $module:ident :: $config:ident => $variant:ident),* $(,)?) => {
        $($(#[$attr])* pub mod $module;)*

        /// A parsed node config: one variant per kind.
        #[derive(Debug, Clone)]
        pub enum KindConfig {
            $($(#[$attr])* #[doc = concat!("`kind: ", stringify!($module), "`.")] $variant($module::$config),)*
        }

        impl KindConfig {
            /// Build from the kind-specific fields (already schema-checked).
            pub fn parse(kind: &str, fields: Value) -> Result<Self, String> {
                $($(#[$attr])* {
                    if kind == <$module::$config as Kind>::NAME {
                        return serde_json::from_value(fields)
                            .map(KindConfig::$variant)
                            .map_err(|e| e.to_string());
                    }
                })*
                Err(format!("unknown kind `{kind}`"))
            }

            /// The `kind:` value.
            pub fn name(&self) -> &'static str {
                match self { $($(#[$attr])* KindConfig::$variant(_) => <$module::$config as Kind>::NAME,)* }
            }

            /// How the runner drives it.
            pub fn role(&self) -> Role {
                match self { $($(#[$attr])* KindConfig::$variant(_) => <$module::$config as Kind>::ROLE,)* }
            }

            /// The kind-specific fields as [`Self::parse`] reads them back (defaults filled in).
            pub fn fields(&self) -> Value {
                match self { $($(#[$attr])* KindConfig::$variant(c) => serde_json::to_value(c).unwrap_or(Value::Null),)* }
            }

            /// The canonical config (defaults filled in, files hashed), hashed for caching.
            pub fn canonical(&self) -> Value {
                match self { $($(#[$attr])* KindConfig::$variant(c) => canonical(c),)* }
            }

            /// Declare the output tables from the input tables, or say what is wrong.
            pub fn outputs(
                &self,
                id: &str,
                inputs: &[InputTable],
            ) -> Result<Vec<TableDecl>, SchemaProblem> {
                match self { $($(#[$attr])* KindConfig::$variant(c) => c.outputs(id, inputs),)* }
            }

            /// Build what runs (loads models and arms).
            pub fn operator(&self) -> Result<Operator, String> {
                match self { $($(#[$attr])* KindConfig::$variant(c) => c.operator(),)* }
            }
        }

        /// Every kind with its docs and config schema, in registry order.
        // One push per kind, since a kind's `#[cfg]` can guard a statement but not a `vec!`
        // element.
        #[allow(clippy::vec_init_then_push)]
        pub fn kinds() -> Vec<KindDoc> {
            let mut all = Vec::new();
            $($(#[$attr])* all.push(KindDoc::of::<$module::$config>());)*
            all
        }

        /// The tables a node of `kind` with `id` writes, known from the kind alone (so problems
        /// in its config don't hide them from the inputs check).
        pub fn table_names(kind: &str, id: &str) -> Vec<String> {
            $($(#[$attr])* {
                if kind == <$module::$config as Kind>::NAME {
                    return <$module::$config as Kind>::table_names(id);
                }
            })*
            vec![id.to_string()]
        }
    };
}

registry! {
    mcap::McapSourceConfig => Mcap,
    folders::FoldersSourceConfig => Folders,
    detect::DetectConfig => Detect,
    depth::DepthConfig => Depth,
    project::ProjectConfig => Project,
    featurize::FeaturizeConfig => Featurize,
    label::LabelConfig => Label,
    envelope::EnvelopeConfig => Envelope,
    filter::FilterConfig => Filter,
    perception_eval::PerceptionEvalConfig => PerceptionEval,
    overlays::OverlaysConfig => Overlays,
    frame_quality::FrameQualityConfig => FrameQuality,
    gt_apples::GtApplesConfig => GtApples,
    previews::PreviewsConfig => Previews,
    sql::SqlConfig => Sql,
    active_learning::ActiveLearningConfig => ActiveLearning,
    filter_eval::FilterEvalConfig => FilterEval,
    #[cfg(test)]
    example::ExampleConfig => Example,
}

/// The names of the kinds of `role`, in registry order.
pub fn kind_names(role: Role) -> Vec<&'static str> {
    kinds()
        .into_iter()
        .filter(|k| k.role == role)
        .map(|k| k.name)
        .collect()
}

/// The names of the kinds that go in `section` (`sources`, `stages`, `experiments`).
pub fn section_kinds(section: &str) -> Vec<&'static str> {
    kinds()
        .into_iter()
        .filter(|k| k.role.section() == section)
        .map(|k| k.name)
        .collect()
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
