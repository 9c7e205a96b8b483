//! Planning a run: the order of its steps and the cache keys that decide which nodes are stale.
//!
//! A pipeline becomes a list of [`Step`]s in dependency order: a source, a frame pass (every
//! frame stage rooted at one source, run together over that source's sessions), or a table
//! operator (table stage or experiment). A node's cache key is blake3 of (version, build id,
//! kind, canonical config, declared output schemas, its inputs' keys); sources key their files'
//! content. Execution (`sources`, `frames`, `tables`) decides staleness from these keys and the
//! manifest as it reaches each step, since a source's key is known only once its files are read.

use std::collections::{BTreeMap, HashMap};

use crate::config::{Node, Pipeline};
use crate::stages::Role;
use crate::store::manifest;

/// One step of a run, in dependency order.
#[derive(Debug)]
pub enum Step<'p> {
    /// A source: index (or import, or generate) its recordings and write its tables.
    Source(&'p Node),
    /// One pass over a source's frames through every frame stage rooted at it, in order.
    Frames(Vec<&'p Node>),
    /// A table stage or experiment over finished tables.
    Table(&'p Node),
}

/// The steps of `p`: every node once, each after its inputs.
pub fn plan(p: &Pipeline) -> Vec<Step<'_>> {
    let mut steps = Vec::new();
    let mut grouped: Vec<&str> = Vec::new();
    for n in &p.nodes {
        match n.role {
            Role::Source => steps.push(Step::Source(n)),
            Role::Table | Role::Experiment => steps.push(Step::Table(n)),
            Role::Frame if grouped.contains(&n.id.as_str()) => {}
            Role::Frame => {
                let group = frame_group(p, n);
                grouped.extend(group.iter().map(|m| m.id.as_str()));
                steps.push(Step::Frames(group));
            }
        }
    }
    steps
}

pub(super) fn hash_json(v: &serde_json::Value) -> String {
    manifest::hash_bytes(v.to_string().as_bytes())
}

/// Kind, canonical config and declared output schemas: a new build that changes a table's
/// columns re-runs the stage.
pub(super) fn config_hash(n: &Node) -> String {
    let schemas: Vec<String> = n
        .outputs
        .iter()
        .map(|t| format!("{}:{:?}", t.name, t.schema))
        .collect();
    hash_json(&serde_json::json!({"kind": n.kind, "config": n.canonical, "outputs": schemas}))
}

/// The cache key of a stage run by this build: equal keys mean the same tables.
pub(super) fn combined_key(config_hash: &str, inputs: &BTreeMap<String, String>) -> String {
    build_key(crate::BUILD_ID, config_hash, inputs)
}

/// The cache key of a stage run by `build`. It holds the build as well as the version, since a
/// build's constants (a detector's defaults, say) shape the tables as much as the pipeline's
/// config does.
pub(super) fn build_key(
    build: &str,
    config_hash: &str,
    inputs: &BTreeMap<String, String>,
) -> String {
    let v = serde_json::json!({
        "version": crate::VERSION,
        "build": build,
        "config": config_hash,
        "inputs": inputs,
    });
    hash_json(&v)
}

/// The root source of a frame-aligned node.
pub(super) fn root_source<'p>(p: &'p Pipeline, n: &'p Node) -> Option<&'p Node> {
    let mut cur = n;
    for _ in 0..p.nodes.len() + 1 {
        if cur.role == Role::Source {
            return Some(cur);
        }
        cur = p.node(cur.upstream.first()?)?;
    }
    None
}

/// The frame stages sharing `first`'s root source, in pipeline order.
fn frame_group<'p>(p: &'p Pipeline, first: &'p Node) -> Vec<&'p Node> {
    let root = root_source(p, first).map(|r| r.id.as_str());
    p.nodes
        .iter()
        .filter(|n| n.role == Role::Frame && root_source(p, n).map(|r| r.id.as_str()) == root)
        .collect()
}

/// The cache key of `n` from its upstream nodes' keys in `keys`.
pub(super) fn node_key(
    n: &Node,
    keys: &HashMap<String, String>,
) -> (String, BTreeMap<String, String>) {
    let inputs = input_keys(n, keys);
    (combined_key(&config_hash(n), &inputs), inputs)
}

/// Each upstream node's key, by id.
pub(super) fn input_keys(n: &Node, keys: &HashMap<String, String>) -> BTreeMap<String, String> {
    n.upstream
        .iter()
        .map(|u| (u.clone(), keys.get(u).cloned().unwrap_or_default()))
        .collect()
}

/// The frame stages of a group that must run when `stale` are stale: the stale ones and every
/// frame-stage ancestor whose rows they read (recomputed, being deterministic, but not written).
pub(super) fn to_compute<'p>(group: &[&'p Node], stale: &[&Node]) -> Vec<&'p Node> {
    group
        .iter()
        .copied()
        .filter(|n| {
            stale
                .iter()
                .any(|s| s.id == n.id || depends_on(group, s, &n.id))
        })
        .collect()
}

/// Whether `n` (transitively) reads the table of the group member `id`.
fn depends_on(group: &[&Node], n: &Node, id: &str) -> bool {
    let mut todo: Vec<&str> = n.upstream.iter().map(String::as_str).collect();
    let mut seen: Vec<&str> = Vec::new();
    while let Some(u) = todo.pop() {
        if u == id {
            return true;
        }
        if seen.contains(&u) {
            continue;
        }
        seen.push(u);
        if let Some(m) = group.iter().find(|m| m.id == u) {
            todo.extend(m.upstream.iter().map(String::as_str));
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn another_build_gets_another_cache_key() {
        let inputs: BTreeMap<String, String> = [("frames".into(), "abc".into())].into();
        let key = build_key("0123456789abcdef", "config", &inputs);
        assert_eq!(key, build_key("0123456789abcdef", "config", &inputs));
        assert_ne!(key, build_key("fedcba9876543210", "config", &inputs));
        assert_eq!(
            combined_key("config", &inputs),
            build_key(crate::BUILD_ID, "config", &inputs)
        );
        assert_eq!(crate::BUILD_ID.len(), 16);
    }
}
