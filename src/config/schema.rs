//! JSON Schema checks of pipeline files, turned into positioned [`Diagnostics`].
//!
//! The schemas come from the config structs (schemars), so the checks, the committed
//! `schemas/pipeline.schema.json` and `reachflow stages` all describe the same fields. Every
//! violation is reported, not only the first; unknown keys name the valid keys.

use serde_json::Value;

use super::diag::{Diagnostics, choices};
use crate::yaml::{PosMap, key_path};

/// Validate `instance` (found at JSON pointer `base` of the file) against `schema`, pushing every
/// violation into `diags` with its position.
pub fn check(schema: &Value, instance: &Value, base: &str, pos: &PosMap, diags: &mut Diagnostics) {
    let validator = match jsonschema::options()
        .should_validate_formats(false)
        .build(schema)
    {
        Ok(v) => v,
        Err(e) => {
            // A schema we generated ourselves failed to compile: a bug, but not a panic.
            diags.push(
                pos.value_pos(base),
                key_path(base),
                format!("internal error: invalid generated schema: {e}"),
            );
            return;
        }
    };
    for err in validator.iter_errors(instance) {
        let pointer = format!("{base}{}", err.instance_path.as_str());
        match &err.kind {
            jsonschema::error::ValidationErrorKind::AdditionalProperties { unexpected } => {
                let rel: Vec<&str> = split_pointer(err.instance_path.as_str());
                let valid = property_names(schema, &rel);
                for key in unexpected {
                    let p = format!("{pointer}/{}", escape(key));
                    diags.push(
                        pos.key_pos(&p),
                        key_path(&p),
                        format!("unknown key `{key}`; valid keys are {}", choices(&valid)),
                    );
                }
            }
            jsonschema::error::ValidationErrorKind::Required { property } => {
                let name = property.as_str().unwrap_or("?");
                diags.push(
                    pos.value_pos(&pointer),
                    key_path(&pointer),
                    format!("missing required key `{name}`"),
                );
            }
            jsonschema::error::ValidationErrorKind::Type { kind } => {
                diags.push(
                    pos.value_pos(&pointer),
                    key_path(&pointer),
                    format!(
                        "wrong type: expected {}, found {}",
                        type_words(kind),
                        describe(err.instance.as_ref())
                    ),
                );
            }
            jsonschema::error::ValidationErrorKind::Enum { options } => {
                let opts: Vec<String> = match options {
                    Value::Array(a) => a.iter().map(plain).collect(),
                    other => vec![plain(other)],
                };
                diags.push(
                    pos.value_pos(&pointer),
                    key_path(&pointer),
                    format!(
                        "invalid value {}; valid values are {}",
                        err.instance,
                        choices(&opts)
                    ),
                );
            }
            jsonschema::error::ValidationErrorKind::OneOfNotValid
            | jsonschema::error::ValidationErrorKind::AnyOf => {
                let rel = split_pointer(err.instance_path.as_str());
                let before = diags.items.len();
                if let Some(node) = schema_at(schema, &rel) {
                    explain_alternatives(schema, node, &err.instance, &pointer, pos, diags);
                }
                if diags.items.len() == before {
                    diags.push(pos.value_pos(&pointer), key_path(&pointer), err.to_string());
                }
            }
            jsonschema::error::ValidationErrorKind::Pattern { pattern } => diags.push(
                pos.value_pos(&pointer),
                key_path(&pointer),
                format!(
                    "invalid value {}; it must match the pattern `{pattern}`",
                    err.instance
                ),
            ),
            _ => diags.push(pos.value_pos(&pointer), key_path(&pointer), err.to_string()),
        }
    }
}

/// Say why `instance` (at `pointer`) matches none of the `oneOf`/`anyOf` branches of `node`:
/// for a closed set of values (a Rust enum), list them; for an optional mapping
/// (`anyOf: [T, null]`), check it against `T` so that the problems inside are reported one by
/// one, each at its own position.
fn explain_alternatives(
    root: &Value,
    node: &Value,
    instance: &Value,
    pointer: &str,
    pos: &PosMap,
    diags: &mut Diagnostics,
) {
    let Some(branches) = ["oneOf", "anyOf"]
        .iter()
        .find_map(|k| node.get(*k).and_then(Value::as_array))
    else {
        return;
    };
    let branches: Vec<&Value> = branches.iter().map(|b| resolve(root, b)).collect();
    let is_null = |b: &Value| b.get("type").and_then(Value::as_str) == Some("null");
    let mut values = Vec::new();
    let mut closed = true;
    for b in branches.iter().filter(|b| !is_null(b)) {
        if let Some(c) = b.get("const") {
            values.push(plain(c));
        } else if let Some(Value::Array(e)) = b.get("enum") {
            values.extend(e.iter().map(plain));
        } else {
            closed = false;
        }
    }
    if closed && !values.is_empty() {
        diags.push(
            pos.value_pos(pointer),
            key_path(pointer),
            format!(
                "invalid value {}; valid values are {}",
                instance,
                choices(&values)
            ),
        );
        return;
    }
    if instance.is_object()
        && let Some(branch) = branches.iter().find(|b| b.get("properties").is_some())
    {
        // Check against that branch alone, with the root's definitions still reachable.
        let mut sub = (*branch).clone();
        if let (Some(o), Some(defs)) = (sub.as_object_mut(), root.get("$defs")) {
            o.entry("$defs").or_insert_with(|| defs.clone());
        }
        check(&sub, instance, pointer, pos, diags);
    }
}

fn plain(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// "string \"abc\"", "integer 5", "a list", ...
pub fn describe(v: &Value) -> String {
    match v {
        Value::Null => "null".into(),
        Value::Bool(b) => format!("boolean {b}"),
        Value::Number(n) => format!("number {n}"),
        Value::String(s) => format!("string \"{s}\""),
        Value::Array(_) => "a list".into(),
        Value::Object(_) => "a mapping".into(),
    }
}

fn type_words(kind: &jsonschema::error::TypeKind) -> String {
    match kind {
        jsonschema::error::TypeKind::Single(t) => word(&format!("{t:?}")),
        jsonschema::error::TypeKind::Multiple(ts) => {
            let words: Vec<String> = ts.iter().map(|t| word(&format!("{t:?}"))).collect();
            words.join(" or ")
        }
    }
}

fn word(debug: &str) -> String {
    match debug {
        "Array" => "a list".into(),
        "Object" => "a mapping".into(),
        other => other.to_lowercase(),
    }
}

fn escape(key: &str) -> String {
    key.replace('~', "~0").replace('/', "~1")
}

fn split_pointer(p: &str) -> Vec<&str> {
    p.split('/').skip(1).collect()
}

/// The schema (with `$ref`s followed) of the value at relative pointer `rel`.
fn schema_at<'a>(root: &'a Value, rel: &[&str]) -> Option<&'a Value> {
    let mut node = resolve(root, root);
    for seg in rel {
        let next = if seg.parse::<usize>().is_ok() && node.get("items").is_some() {
            node.get("items")
        } else {
            object_branch(root, node).and_then(|o| o.get("properties")?.get(*seg))
        };
        node = resolve(root, next?);
    }
    Some(node)
}

/// The property names the schema allows for the object at relative pointer `rel`.
fn property_names(root: &Value, rel: &[&str]) -> Vec<String> {
    let Some(node) = schema_at(root, rel) else {
        return Vec::new();
    };
    let mut names: Vec<String> = object_branch(root, node)
        .and_then(|o| o.get("properties"))
        .and_then(Value::as_object)
        .map(|m| m.keys().cloned().collect())
        .unwrap_or_default();
    names.sort();
    names
}

/// Follow a local `$ref` (`#/$defs/Name`).
fn resolve<'a>(root: &'a Value, node: &'a Value) -> &'a Value {
    let mut cur = node;
    for _ in 0..16 {
        match cur.get("$ref").and_then(Value::as_str) {
            Some(r) => match r.strip_prefix('#').and_then(|p| root.pointer(p)) {
                Some(n) => cur = n,
                None => return cur,
            },
            None => return cur,
        }
    }
    cur
}

/// For `anyOf: [T, null]`-style nodes (optional fields), the branch that is an object.
fn object_branch<'a>(root: &'a Value, node: &'a Value) -> Option<&'a Value> {
    if node.get("properties").is_some() {
        return Some(node);
    }
    for key in ["anyOf", "oneOf", "allOf"] {
        if let Some(Value::Array(bs)) = node.get(key) {
            for b in bs {
                let b = resolve(root, b);
                if b.get("properties").is_some() {
                    return Some(b);
                }
            }
        }
    }
    None
}
