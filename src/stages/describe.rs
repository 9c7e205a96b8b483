//! The text `reachflow stages` prints for a kind, from its config's JSON Schema.

use serde_json::Value;

use super::{KindDoc, Role};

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
