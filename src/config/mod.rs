//! Pipeline files: parse, check and resolve a `pipelines/*.yaml` into a [`Pipeline`].
//!
//! A pipeline file has `name`, `run_dir`, `sources`, `stages`, `experiments` and an optional
//! `report` section ([`report::ReportConfig`]). Loading never
//! stops at the first problem: YAML positions come from [`yaml`], field checks from JSON Schemas
//! generated from the config structs ([`schema`]), then ids, inputs, cycles and the column
//! schemas each stage declares from its inputs are checked. Every problem carries
//! `file:line:column`, the key path and the valid choices ([`diag`]). The result is resolved and
//! ready to run: typed configs, topological order, declared output tables.

pub mod diag;
pub mod report;
pub mod schema;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde_json::{Value, json};
use thiserror::Error;

use crate::stages::{self, KindConfig, Role};
use crate::table::{InputTable, TableDecl};
use crate::yaml::{self, Pos, PosMap, key_path};
pub use diag::{Diagnostic, Diagnostics};

/// Why a pipeline file could not be loaded.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read pipeline file {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file has problems; all of them are listed.
    #[error("{0}")]
    Invalid(Diagnostics),
}

/// One source or stage, resolved.
#[derive(Debug, Clone)]
pub struct Node {
    /// Its id.
    pub id: String,
    /// Its kind.
    pub kind: String,
    /// How the runner drives it.
    pub role: Role,
    /// Input table names (empty for sources).
    pub inputs: Vec<String>,
    /// Ids of the nodes producing those inputs (deduplicated, in input order).
    pub upstream: Vec<String>,
    /// The typed config.
    pub config: KindConfig,
    /// Canonical config with defaults, as hashed for caching.
    pub canonical: Value,
    /// The tables it writes.
    pub outputs: Vec<TableDecl>,
    /// Where it is declared.
    pub pos: Pos,
}

/// A validated pipeline, nodes in dependency order.
#[derive(Debug, Clone)]
pub struct Pipeline {
    /// The file it came from.
    pub file: PathBuf,
    /// Pipeline name.
    pub name: String,
    /// Where tables and the manifest go.
    pub run_dir: PathBuf,
    /// Sources and stages, every node after its inputs.
    pub nodes: Vec<Node>,
    /// The `report:` section, if the file has one.
    pub report: Option<report::ReportConfig>,
}

impl Pipeline {
    /// The node with this id.
    pub fn node(&self, id: &str) -> Option<&Node> {
        self.nodes.iter().find(|n| n.id == id)
    }

    /// Every declared table: name → (producing node id, declaration).
    pub fn tables(&self) -> BTreeMap<String, (String, TableDecl)> {
        let mut m = BTreeMap::new();
        for n in &self.nodes {
            for t in &n.outputs {
                m.insert(t.name.clone(), (n.id.clone(), t.clone()));
            }
        }
        m
    }
}

/// Read and validate a pipeline file.
pub fn load(path: &Path) -> Result<Pipeline, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse(path, &text)
}

const ID_PATTERN: &str = "^[a-z][a-z0-9_]*$";

/// The JSON Schema of the top level (sections' items are checked per kind).
fn top_schema() -> Value {
    json!({
        "type": "object",
        "additionalProperties": false,
        "required": ["name", "sources"],
        "properties": {
            "name": {"type": "string", "pattern": "^[A-Za-z0-9_.-]+$"},
            "run_dir": {"type": "string"},
            "sources": {"type": "array", "items": {"type": "object"}},
            "stages": {"type": "array", "items": {"type": "object"}},
            "experiments": {"type": "array", "items": {"type": "object"}},
            "report": report::schema(),
        }
    })
}

/// The schema of one item of `section` with kind `kind`: the kind's own fields plus `id`,
/// `kind` and (for stages) `inputs`.
pub fn item_schema(section: &str, kind: &str) -> Option<Value> {
    let doc = stages::kind_doc(kind)?;
    let mut s = doc.schema;
    let obj = s.as_object_mut()?;
    obj.remove("$schema");
    obj.insert("title".into(), json!(kind));
    obj.insert("description".into(), json!(doc.summary));
    let props = obj
        .entry("properties")
        .or_insert_with(|| json!({}))
        .as_object_mut()?;
    props.insert(
        "id".into(),
        json!({"type": "string", "pattern": ID_PATTERN,
               "description": "Unique id; also the name of the node's main table in SQL."}),
    );
    props.insert(
        "kind".into(),
        json!({"const": kind, "description": "The kind of node (see `reachflow stages`)."}),
    );
    if section != "sources" {
        props.insert(
            "inputs".into(),
            json!({"type": "array", "items": {"type": "string"}, "minItems": 1,
                   "description": "Names of the tables this stage reads."}),
        );
    }
    let req = obj.entry("required").or_insert_with(|| json!([]));
    if let Some(a) = req.as_array_mut() {
        a.insert(0, json!("kind"));
        a.insert(0, json!("id"));
        if section != "sources" {
            a.push(json!("inputs"));
        }
    }
    obj.insert("additionalProperties".into(), json!(false));
    Some(s)
}

/// The whole pipeline JSON Schema (committed as `schemas/pipeline.schema.json`).
pub fn pipeline_schema() -> Value {
    let mut defs = serde_json::Map::new();
    let mut section = |name: &str, kinds: &[&str]| -> Value {
        let mut variants = Vec::new();
        for k in kinds {
            if let Some(mut s) = item_schema(name, k) {
                if let Some(Value::Object(d)) = s.as_object_mut().and_then(|o| o.remove("$defs")) {
                    defs.extend(d);
                }
                variants.push(s);
            }
        }
        json!({"type": "array", "items": {"oneOf": variants}})
    };
    let sources = section("sources", &stages::section_kinds("sources"));
    let stages = section("stages", &stages::section_kinds("stages"));
    let experiments = section("experiments", &stages::section_kinds("experiments"));
    let mut top = top_schema();
    if let Some(p) = top.get_mut("properties").and_then(Value::as_object_mut) {
        p.insert("sources".into(), sources);
        p.insert("stages".into(), stages);
        p.insert("experiments".into(), experiments);
        p["name"]["description"] =
            json!("Pipeline name; the default run directory is runs/<name>.");
        p["run_dir"]["description"] = json!(
            "Where tables and manifest.json go, relative to the working directory: a new or empty folder, or the folder of an earlier run (a run replaces the folders named after its tables)."
        );
    }
    if let Some(o) = top.as_object_mut() {
        o.insert(
            "$schema".into(),
            json!("https://json-schema.org/draft/2020-12/schema"),
        );
        o.insert("title".into(), json!("reachflow pipeline"));
        o.insert("$defs".into(), Value::Object(defs));
    }
    top
}

struct Item {
    section: &'static str,
    index: usize,
    pointer: String,
    id: String,
    kind: String,
    inputs: Vec<String>,
    config: KindConfig,
}

/// Validate pipeline `text` (from `path`, used in messages and for nothing else).
pub fn parse(path: &Path, text: &str) -> Result<Pipeline, ConfigError> {
    let mut diags = Diagnostics::new(path);
    let node = match yaml::parse(text) {
        Ok(n) => n,
        Err(errs) => {
            for e in errs {
                diags.push(e.pos, "(yaml)", e.message);
            }
            return Err(ConfigError::Invalid(diags.sorted()));
        }
    };
    let (doc, pos) = yaml::to_json(&node);
    if !doc.is_object() {
        diags.push(
            pos.value_pos(""),
            "(root)",
            "a pipeline file is a mapping with `name`, `sources`, `stages` and `experiments`",
        );
        return Err(ConfigError::Invalid(diags.sorted()));
    }
    schema::check(&top_schema(), &doc, "", &pos, &mut diags);
    if doc
        .get("run_dir")
        .and_then(Value::as_str)
        .is_some_and(|d| d.trim().is_empty())
    {
        diags.push(
            pos.value_pos("/run_dir"),
            "run_dir",
            "an empty path: name a folder of its own for the run's tables (left out, it is runs/<name>)",
        );
    }

    let mut items = Vec::new();
    let mut broken = Vec::new();
    for section in ["sources", "stages", "experiments"] {
        let kinds = stages::section_kinds(section);
        if let Some(Value::Array(list)) = doc.get(section) {
            for (i, v) in list.iter().enumerate() {
                match check_item(section, &kinds, i, v, &pos, &mut diags) {
                    Some(item) => items.push(item),
                    None => {
                        if let Some(id) = v.get("id").and_then(Value::as_str) {
                            let kind = v.get("kind").and_then(Value::as_str).unwrap_or("");
                            let tables = stages::table_names(kind, id);
                            broken.push(Broken { tables });
                        }
                    }
                }
            }
        }
    }
    let name = doc
        .get("name")
        .and_then(Value::as_str)
        .unwrap_or("pipeline")
        .to_string();
    let run_dir = doc
        .get("run_dir")
        .and_then(Value::as_str)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("runs").join(&name));
    let nodes = resolve(items, &broken, &pos, &mut diags);
    // The schema check above has already reported any problem with `report:`.
    let report = doc
        .get("report")
        .and_then(|v| serde_json::from_value::<report::ReportConfig>(v.clone()).ok());
    if !diags.is_empty() {
        return Err(ConfigError::Invalid(diags.sorted()));
    }
    Ok(Pipeline {
        file: path.to_path_buf(),
        name,
        run_dir,
        nodes,
        report,
    })
}

fn check_item(
    section: &'static str,
    kinds: &[&str],
    index: usize,
    v: &Value,
    pos: &PosMap,
    diags: &mut Diagnostics,
) -> Option<Item> {
    let pointer = format!("/{section}/{index}");
    let obj = v.as_object()?;
    let singular = match section {
        "sources" => "source",
        "stages" => "stage",
        _ => "experiment",
    };
    let valid_kinds = if kinds.is_empty() {
        format!("this version has no {singular} kinds; leave `{section}` empty")
    } else {
        format!("{singular} kinds are {}", diag::choices(kinds))
    };
    let kind = match obj.get("kind") {
        None => {
            diags.push(
                pos.value_pos(&pointer),
                key_path(&pointer),
                format!("missing `kind`; {valid_kinds}"),
            );
            return None;
        }
        Some(Value::String(k)) if kinds.contains(&k.as_str()) => k.clone(),
        Some(other) => {
            let p = format!("{pointer}/kind");
            let shown = match other {
                Value::String(s) => format!("`{s}`"),
                v => schema::describe(v),
            };
            diags.push(
                pos.value_pos(&p),
                key_path(&p),
                format!("unknown {singular} kind {shown}; {valid_kinds}"),
            );
            return None;
        }
    };
    let item_schema = item_schema(section, &kind)?;
    let before = diags.items.len();
    schema::check(&item_schema, v, &pointer, pos, diags);
    if diags.items.len() > before {
        return None;
    }
    let mut fields = obj.clone();
    let id = fields
        .remove("id")
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default();
    fields.remove("kind");
    let inputs: Vec<String> = fields
        .remove("inputs")
        .and_then(|v| serde_json::from_value(v).ok())
        .unwrap_or_default();
    let parsed = KindConfig::parse(&kind, Value::Object(fields));
    // A source declares its tables from its own config alone: a problem there is its own.
    if let Ok(config) = &parsed
        && config.role() == Role::Source
        && let Err(problem) = config.outputs(&id, &[])
    {
        let p = match problem.field {
            Some(f) => format!("{pointer}/{f}"),
            None => pointer.clone(),
        };
        diags.push(pos.value_pos(&p), key_path(&p), problem.message);
        return None;
    }
    match parsed {
        Ok(config) => Some(Item {
            section,
            index,
            pointer,
            id,
            kind,
            inputs,
            config,
        }),
        Err(e) => {
            diags.push(pos.value_pos(&pointer), key_path(&pointer), e);
            None
        }
    }
}

/// A node whose own config has problems (already reported): its tables are not declared, but
/// an input naming them is not reported again as unknown.
struct Broken {
    /// The tables it would have written, had its config been valid.
    tables: Vec<String>,
}

impl Broken {
    /// Whether `table` is one of this node's tables.
    fn may_produce(&self, table: &str) -> bool {
        self.tables.iter().any(|t| t == table)
    }
}

/// Check ids, inputs and cycles, order the nodes and declare their tables.
fn resolve(
    items: Vec<Item>,
    broken: &[Broken],
    pos: &PosMap,
    diags: &mut Diagnostics,
) -> Vec<Node> {
    // Duplicate ids and table names.
    let mut table_owner: HashMap<String, usize> = HashMap::new();
    let mut first_pos: HashMap<String, Pos> = HashMap::new();
    let mut ok = vec![true; items.len()];
    let mut declared: Vec<Vec<TableDecl>> = Vec::with_capacity(items.len());
    for (n, it) in items.iter().enumerate() {
        let id_ptr = format!("{}/id", it.pointer);
        if let Some(first) = first_pos.get(&it.id) {
            diags.push(
                pos.value_pos(&id_ptr),
                key_path(&id_ptr),
                format!(
                    "duplicate id `{}` (first defined at {}:{}); ids must be unique across sources and stages",
                    it.id, first.line, first.col
                ),
            );
            ok[n] = false;
        } else {
            first_pos.insert(it.id.clone(), pos.value_pos(&id_ptr));
        }
        // A source's tables are known now; the others' are declared below, in dependency order.
        let outs = match it.config.role() {
            Role::Source => it.config.outputs(&it.id, &[]).unwrap_or_default(),
            _ => Vec::new(),
        };
        for t in &outs {
            if let Some(&other) = table_owner.get(&t.name) {
                if other != n && ok[n] {
                    diags.push(
                        pos.value_pos(&id_ptr),
                        key_path(&id_ptr),
                        format!(
                            "table `{}` of `{}` clashes with a table of `{}`; pick another id",
                            t.name, it.id, items[other].id
                        ),
                    );
                    ok[n] = false;
                }
            } else {
                table_owner.insert(t.name.clone(), n);
            }
        }
        if it.config.role() != Role::Source && ok[n] {
            for name in stages::table_names(&it.kind, &it.id) {
                if let Some(&other) = table_owner.get(&name) {
                    let what = if name == it.id {
                        String::new()
                    } else {
                        format!(" (its table `{name}`)")
                    };
                    diags.push(
                        pos.value_pos(&id_ptr),
                        key_path(&id_ptr),
                        format!(
                            "{} id `{}`{what} clashes with a table of `{}`; pick another id",
                            it.section.trim_end_matches('s'),
                            it.id,
                            items[other].id
                        ),
                    );
                    ok[n] = false;
                    break;
                }
                table_owner.insert(name, n);
            }
        }
        declared.push(outs);
    }
    // Inputs exist.
    let all_tables: Vec<String> = {
        let mut v: Vec<String> = table_owner.keys().cloned().collect();
        v.extend(broken.iter().flat_map(|b| b.tables.iter().cloned()));
        v.sort();
        v.dedup();
        v
    };
    let mut deps: Vec<Vec<usize>> = vec![Vec::new(); items.len()];
    for (n, it) in items.iter().enumerate() {
        for (k, input) in it.inputs.iter().enumerate() {
            let p = format!("{}/inputs/{k}", it.pointer);
            match table_owner.get(input) {
                Some(&m) if m == n => {
                    diags.push(
                        pos.value_pos(&p),
                        key_path(&p),
                        format!("stage `{}` reads its own output", it.id),
                    );
                    ok[n] = false;
                }
                Some(&m) => {
                    if !deps[n].contains(&m) {
                        deps[n].push(m);
                    }
                }
                // Its producer's problems are reported at the producer.
                None if broken.iter().any(|b| b.may_produce(input)) => ok[n] = false,
                None => {
                    diags.push(
                        pos.value_pos(&p),
                        key_path(&p),
                        format!(
                            "unknown input `{input}`; tables defined in this file are {}",
                            diag::choices(&all_tables)
                        ),
                    );
                    ok[n] = false;
                }
            }
        }
    }
    // Cycles, and a dependency order (without the nodes on or after a cycle, which are
    // reported, so that the rest is still checked).
    let order = match topo_order(&deps) {
        Ok(o) => o,
        Err(cycle) => {
            let names: Vec<&str> = cycle.iter().map(|&i| items[i].id.as_str()).collect();
            for &i in &cycle {
                let p = format!("{}/inputs", items[i].pointer);
                diags.push(
                    pos.value_pos(&p),
                    key_path(&p),
                    format!(
                        "inputs form a cycle: {} -> {}",
                        names.join(" -> "),
                        names[0]
                    ),
                );
                ok[i] = false;
            }
            acyclic_order(&deps)
        }
    };
    // Declare schemas in dependency order.
    let mut nodes: Vec<Option<Node>> = (0..items.len()).map(|_| None).collect();
    let mut schemas: HashMap<String, (TableDecl, bool)> = HashMap::new();
    let mut items: Vec<Option<Item>> = items.into_iter().map(Some).collect();
    for &n in &order {
        let Some(it) = items[n].take() else { continue };
        let upstream_ok = deps[n].iter().all(|&m| ok[m]);
        if !ok[n] || !upstream_ok {
            ok[n] = false;
            continue;
        }
        let s = &it.config;
        let (role, outputs, canonical) = match s.role() {
            Role::Source => (Role::Source, declared[n].clone(), s.canonical()),
            _ => {
                let inputs: Vec<InputTable> = it
                    .inputs
                    .iter()
                    .filter_map(|name| {
                        schemas.get(name).map(|(t, aligned)| InputTable {
                            name: name.clone(),
                            schema: t.schema.clone(),
                            frame_aligned: *aligned,
                        })
                    })
                    .collect();
                match s.outputs(&it.id, &inputs) {
                    Ok(o) => (s.role(), o, s.canonical()),
                    Err(problem) => {
                        let p = match problem.field {
                            Some(f) => format!("{}/{f}", it.pointer),
                            None => it.pointer.clone(),
                        };
                        diags.push(pos.value_pos(&p), key_path(&p), problem.message);
                        ok[n] = false;
                        continue;
                    }
                }
            }
        };
        let aligned = matches!(role, Role::Source | Role::Frame);
        for t in &outputs {
            schemas.insert(t.name.clone(), (t.clone(), aligned));
        }
        let upstream = deps[n]
            .iter()
            .filter_map(|&m| nodes[m].as_ref().map(|x: &Node| x.id.clone()))
            .collect();
        let _ = (it.section, it.index);
        nodes[n] = Some(Node {
            pos: pos.value_pos(&it.pointer),
            id: it.id,
            kind: it.kind,
            role,
            inputs: it.inputs,
            upstream,
            config: it.config,
            canonical,
            outputs,
        });
    }
    order.into_iter().filter_map(|n| nodes[n].take()).collect()
}

/// Every node in dependency order, or `Err` with one cycle.
fn topo_order(deps: &[Vec<usize>]) -> Result<Vec<usize>, Vec<usize>> {
    let n = deps.len();
    let out = acyclic_order(deps);
    if out.len() == n {
        return Ok(out);
    }
    let mut done = vec![false; n];
    for &i in &out {
        done[i] = true;
    }
    // Walk back along unresolved dependencies until a node repeats.
    let start = (0..n).find(|&i| !done[i]).unwrap_or(0);
    let mut seen = vec![usize::MAX; n];
    let mut path = Vec::new();
    let mut cur = start;
    loop {
        if seen[cur] != usize::MAX {
            let mut cycle: Vec<usize> = path[seen[cur]..].to_vec();
            cycle.reverse();
            return Err(cycle);
        }
        seen[cur] = path.len();
        path.push(cur);
        match deps[cur].iter().find(|&&d| !done[d]) {
            Some(&d) => cur = d,
            None => return Err(vec![cur]),
        }
    }
}

/// Kahn's algorithm, stable by declaration order: the nodes that are neither on a cycle nor
/// after one, every node after its dependencies.
fn acyclic_order(deps: &[Vec<usize>]) -> Vec<usize> {
    let n = deps.len();
    let mut indeg: Vec<usize> = deps.iter().map(Vec::len).collect();
    let mut users: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (i, ds) in deps.iter().enumerate() {
        for &d in ds {
            users[d].push(i);
        }
    }
    let mut ready: std::collections::BTreeSet<usize> = (0..n).filter(|&i| indeg[i] == 0).collect();
    let mut out = Vec::with_capacity(n);
    while let Some(&i) = ready.iter().next() {
        ready.remove(&i);
        out.push(i);
        for &u in &users[i] {
            indeg[u] -= 1;
            if indeg[u] == 0 {
                ready.insert(u);
            }
        }
    }
    out
}
