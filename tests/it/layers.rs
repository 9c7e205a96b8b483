//! The crate's modules form layers without cycles: a module may name (`crate::…`, in code or in
//! docs) only modules of a lower layer, or itself. This test walks `src/` and fails on any
//! reference that goes sideways or up, naming the file and the line, so the shape stays.
//!
//! The order, bottom up, is the one ARCHITECTURE.md describes. A module not listed here fails
//! the test too: a new top-level module gets its place in the order when it is added.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// Bottom up. A module may use the modules of every earlier layer; modules of one layer do not
/// know each other.
const LAYERS: &[&[&str]] = &[
    // Vocabulary: no `crate::` references at all.
    &["table", "yaml", "plot"],
    // Decoded images; learning on plain numbers.
    &["image", "learn"],
    // Camera geometry (depth images in).
    &["geometry"],
    // Bytes on disk (recordings) and the arm.
    &["io", "arm"],
    // Finding apples; the simulated orchard (records through io).
    &["vision", "sim"],
    // A run directory: tables and the manifest.
    &["store"],
    // DataFusion over a run.
    &["sql"],
    // The kinds (registry and one file per kind).
    &["stages"],
    // Pipeline files.
    &["config"],
    // Executing a pipeline; reports over a run.
    &["runner", "report"],
    // The commands.
    &["cli"],
];

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).expect("read src/") {
        let p = e.expect("dir entry").path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The top-level modules a line names through `crate::`: `crate::a::…`, `crate::{a::…, b}`.
fn referenced(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = line;
    while let Some(i) = rest.find("crate::") {
        let after = &rest[i + "crate::".len()..];
        if let Some(group) = after.strip_prefix('{') {
            // Top-level names of a use group, up to its closing brace (nested groups skipped).
            let mut depth = 0usize;
            let mut name = String::new();
            let mut at_start = true;
            for c in group.chars() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => at_start = true,
                    c if depth == 0 && at_start && (c.is_alphanumeric() || c == '_') => {
                        name.push(c)
                    }
                    _ => {
                        if !name.is_empty() {
                            out.push(std::mem::take(&mut name));
                        }
                        if c != ' ' {
                            at_start = false;
                        }
                    }
                }
            }
            if !name.is_empty() {
                out.push(name);
            }
        } else {
            let name: String = after
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            if !name.is_empty() {
                out.push(name);
            }
        }
        rest = after;
    }
    out
}

#[test]
fn modules_only_use_lower_layers() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files.sort();
    let mut problems = Vec::new();
    let mut unknown = BTreeSet::new();
    for f in &files {
        let rel = f.strip_prefix(&src).expect("under src/");
        let first = rel.components().next().expect("a component");
        let module = first
            .as_os_str()
            .to_string_lossy()
            .trim_end_matches(".rs")
            .to_string();
        if module == "lib" || module == "main" {
            continue;
        }
        let Some(own) = layer_of(&module) else {
            unknown.insert(module);
            continue;
        };
        let text = std::fs::read_to_string(f).expect("read a source file");
        for (i, line) in text.lines().enumerate() {
            for target in referenced(line) {
                // Items of the crate root (`crate::VERSION`, `crate::BUILD_ID`) are constants.
                if target.chars().next().is_some_and(char::is_uppercase) || target == module {
                    continue;
                }
                match layer_of(&target) {
                    Some(l) if l < own => {}
                    Some(_) => problems.push(format!(
                        "src/{}:{}: `{module}` uses `crate::{target}`, which is not below it \
                         in the layer order",
                        rel.display(),
                        i + 1
                    )),
                    None => {
                        unknown.insert(target);
                    }
                }
            }
        }
    }
    assert!(
        unknown.is_empty(),
        "modules missing from the layer order in tests/it/layers.rs: {unknown:?}"
    );
    assert!(
        problems.is_empty(),
        "{} references against the layer order:\n{}",
        problems.len(),
        problems.join("\n")
    );
}

#[test]
fn use_groups_are_read() {
    assert_eq!(
        referenced("use crate::{io::frame::{self, Frame}, sql};"),
        ["io", "sql"]
    );
    assert_eq!(
        referenced("crate::table::cols::f(crate::VERSION)"),
        ["table", "VERSION"]
    );
}
