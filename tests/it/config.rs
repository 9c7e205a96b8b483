//! Pipeline files: `tests/invalid/*.yaml` fail with their `# expect-error:` lines, `pipelines/*.yaml`
//! validate, the committed JSON Schema matches the registry, `reachflow stages` documents every
//! field, and `config::parse` resolves a pipeline in dependency order with its declared tables.

use std::path::{Path, PathBuf};

use reachflow::config::{self, ConfigError, Diagnostics};
use reachflow::stages::Role;

use crate::common::{cli, tmp};

const EXPECT: &str = "# expect-error:";

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The `.yaml` files of `dir` (relative to the package root), sorted, as relative paths.
fn yaml_files(dir: &str) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(root().join(dir))
        .unwrap_or_else(|e| panic!("read {dir}: {e}"))
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "yaml"))
        .map(|p| Path::new(dir).join(p.file_name().expect("file name")))
        .collect();
    files.sort();
    files
}

/// The `# expect-error:` substrings in the leading comment block of a file.
fn expected_errors(text: &str) -> Vec<String> {
    text.lines()
        .take_while(|l| l.starts_with('#'))
        .filter_map(|l| l.strip_prefix(EXPECT))
        .map(|e| e.trim().to_string())
        .collect()
}

/// One printed problem: `  FILE:LINE:COL: PATH: MESSAGE`.
#[derive(Debug)]
struct Printed {
    line: usize,
    col: usize,
    path: String,
}

/// Parse `validate`'s stderr for `file`: the `FILE: N problems found` header and one
/// `file:line:col:` line per problem. Panics on any other line.
fn printed_problems(file: &str, stderr: &str) -> Vec<Printed> {
    let mut lines = stderr.lines();
    let header = lines.next().unwrap_or_default();
    let count: usize = header
        .strip_prefix(&format!("{file}: "))
        .and_then(|r| r.split_once(" problem"))
        .and_then(|(n, _)| n.parse().ok())
        .unwrap_or_else(|| {
            panic!("header of {file} is not `{file}: N problems found`: {header:?}")
        });
    let mut out = Vec::new();
    for l in lines {
        let rest = l
            .strip_prefix(&format!("  {file}:"))
            .unwrap_or_else(|| panic!("not a `  {file}:LINE:COL:` line: {l:?}"));
        let mut parts = rest.splitn(4, ':');
        let mut number = || -> usize {
            parts
                .next()
                .and_then(|n| n.parse().ok())
                .unwrap_or_else(|| panic!("no LINE:COL in {l:?}"))
        };
        let (line, col) = (number(), number());
        let path = parts.next().unwrap_or_default().trim().to_string();
        assert!(line >= 1 && col >= 1, "{l:?}");
        assert!(
            !path.is_empty() && parts.next().is_some(),
            "no key path or message: {l:?}"
        );
        out.push(Printed { line, col, path });
    }
    assert_eq!(
        out.len(),
        count,
        "{file}: header says {count} problems:\n{stderr}"
    );
    out
}

#[test]
fn every_invalid_file_fails_with_its_expected_errors() {
    let files = yaml_files("tests/invalid");
    assert!(
        files.len() >= 17,
        "tests/invalid has only {} files",
        files.len()
    );
    for f in &files {
        let name = f.to_str().expect("utf-8 path");
        let text = std::fs::read_to_string(root().join(f)).expect("read invalid file");
        assert!(
            text.starts_with(EXPECT),
            "{name} does not start with `{EXPECT} <substring>`"
        );
        let expected = expected_errors(&text);
        let out = cli(root(), &["validate", name]);
        assert_eq!(out.code, 2, "{name} should fail validation: {out:?}");
        assert!(!out.stdout.contains(": ok"), "{name}: {out:?}");
        for e in &expected {
            assert!(
                out.stderr.contains(e.as_str()),
                "{name}: expected {e:?} in:\n{}",
                out.stderr
            );
        }
        let problems = printed_problems(name, &out.stderr);
        assert!(!problems.is_empty(), "{name}: {}", out.stderr);
        // Every problem points inside the file.
        let lines = text.lines().count();
        for p in &problems {
            assert!(p.line <= lines + 1, "{name}: {p:?} is past the end");
        }
    }
}

#[test]
fn the_multi_problem_file_reports_every_problem_at_its_place() {
    let name = "tests/invalid/many_problems.yaml";
    let out = cli(root(), &["validate", name]);
    assert_eq!(out.code, 2, "{out:?}");
    let problems = printed_problems(name, &out.stderr);
    let got: Vec<(usize, usize, &str)> = problems
        .iter()
        .map(|p| (p.line, p.col, p.path.as_str()))
        .collect();
    assert_eq!(
        got,
        [
            (15, 1, "run_directory"),
            (20, 24, "sources[0].sync_tolerance_ms"),
            (21, 17, "sources[0].on_corrupt"),
            (23, 7, "sources[0].topics.colour"),
            (29, 11, "stages[0].kind"),
            (31, 5, "stages[1]"),
            (36, 14, "stages[2].inputs[0]"),
            (38, 9, "stages[3].id"),
            (48, 13, "stages[5].inputs"),
            (52, 13, "stages[6].inputs"),
            (57, 12, "stages[7].query"),
        ],
        "{}",
        out.stderr
    );
    // `by_frames` reads a table of the broken source `frames`: not reported a second time.
    assert!(
        !out.stderr.contains("unknown input `frames_sessions`"),
        "{}",
        out.stderr
    );
}

/// The diagnostics `config::load` gives for one invalid file.
fn diagnostics(file: &str) -> Diagnostics {
    match config::load(&root().join("tests/invalid").join(file)) {
        Err(ConfigError::Invalid(d)) => d,
        other => panic!("{file}: expected invalid, got {other:?}"),
    }
}

#[test]
fn unknown_keys_and_kinds_point_at_the_offending_key_or_value() {
    // (file, line, col, key path, start of the message): the key for an unknown key, the value
    // for a bad kind, the item for a missing key.
    let cases = [
        (
            "unknown_top_level_key.yaml",
            8,
            1,
            "stagse",
            "unknown key `stagse`",
        ),
        (
            "unknown_source_key.yaml",
            8,
            5,
            "sources[0].sync_tolerance",
            "unknown key `sync_tolerance`",
        ),
        (
            "unknown_topics_key.yaml",
            9,
            7,
            "sources[0].topics.colour",
            "unknown key `colour`",
        ),
        (
            "unknown_kind.yaml",
            10,
            11,
            "stages[0].kind",
            "unknown stage kind `frame_qualty`",
        ),
        ("missing_kind.yaml", 8, 5, "stages[0]", "missing `kind`"),
        (
            "invalid_enum_value.yaml",
            8,
            17,
            "sources[0].on_corrupt",
            "invalid value \"maybe\"",
        ),
    ];
    for (file, line, col, path, message) in cases {
        let d = diagnostics(file);
        assert_eq!(d.items.len(), 1, "{file}: {d}");
        let p = &d.items[0];
        assert_eq!(
            (p.pos.line, p.pos.col, p.path.as_str()),
            (line, col, path),
            "{file}: {d}"
        );
        assert!(p.message.starts_with(message), "{file}: {d}");
    }
}

#[test]
fn messages_list_the_valid_choices() {
    let d = diagnostics("unknown_source_key.yaml");
    assert!(
        d.items[0].message.ends_with(
            "valid keys are `generate`, `id`, `kind`, `on_corrupt`, `paths`, `sync_tolerance_ms` or `topics`"
        ),
        "{d}"
    );
    let d = diagnostics("invalid_enum_value.yaml");
    assert!(
        d.items[0]
            .message
            .ends_with("valid values are `fail` or `recover`"),
        "{d}"
    );
    let d = diagnostics("unknown_input.yaml");
    assert!(
        d.items[0].message.ends_with(
            "tables defined in this file are `frames`, `frames_sessions`, `frames_unpaired` or `quality`"
        ),
        "{d}"
    );
    // A DataFusion error spans several lines; a diagnostic is one line, with the valid fields.
    let d = diagnostics("sql_unknown_column.yaml");
    let m = &d.items[0].message;
    assert!(!m.contains('\n'), "{m:?}");
    assert!(
        m.contains("Did you mean 'frames.sync_dt_ms'?") && m.contains("Valid fields are"),
        "{m}"
    );
}

#[test]
fn every_shipped_pipeline_validates() {
    let files = yaml_files("pipelines");
    assert!(!files.is_empty(), "no pipelines/*.yaml");
    for f in &files {
        let name = f.to_str().expect("utf-8 path");
        let out = cli(root(), &["validate", name]);
        assert_eq!(out.code, 0, "{name}: {out:?}");
        assert!(out.stdout.starts_with(&format!("{name}: ok")), "{out:?}");
        assert!(out.stderr.is_empty(), "{out:?}");
        config::load(&root().join(f)).unwrap_or_else(|e| panic!("{name}: {e}"));
    }
}

#[test]
fn validate_checks_every_file_given() {
    let out = cli(
        root(),
        &[
            "validate",
            "pipelines/quickstart.yaml",
            "tests/invalid/cycle.yaml",
            "tests/invalid/wrong_type.yaml",
        ],
    );
    assert_eq!(out.code, 2, "{out:?}");
    assert!(
        out.stdout.starts_with("pipelines/quickstart.yaml: ok"),
        "{out:?}"
    );
    assert!(
        out.stderr
            .contains("tests/invalid/cycle.yaml: 2 problems found"),
        "{out:?}"
    );
    assert!(
        out.stderr
            .contains("tests/invalid/wrong_type.yaml: 1 problem found"),
        "{out:?}"
    );

    let dir = tmp();
    let out = cli(dir.path(), &["validate", "missing.yaml"]);
    assert_eq!(out.code, 2, "{out:?}");
    assert!(
        out.stderr
            .contains("cannot read pipeline file missing.yaml"),
        "{out:?}"
    );
}

#[test]
fn pipeline_schema_is_committed_and_current() {
    let path = root().join("schemas/pipeline.schema.json");
    let generated =
        serde_json::to_string_pretty(&config::pipeline_schema()).expect("schema json") + "\n";
    if std::env::var_os("UPDATE_SCHEMAS").is_some_and(|v| v == "1") {
        std::fs::write(&path, &generated).expect("write schemas/pipeline.schema.json");
        return;
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == generated,
        "schemas/pipeline.schema.json is out of date with the stage registry; regenerate it with \
         `UPDATE_SCHEMAS=1 cargo test --test it schema` and commit it"
    );
    // `reachflow stages --json-schema` prints the same document.
    let out = cli(root(), &["stages", "--json-schema"]);
    assert_eq!(out.code, 0, "{out:?}");
    assert_eq!(out.stdout, generated);
}

#[test]
fn pipeline_schema_covers_every_kind_and_field() {
    let schema = config::pipeline_schema();
    for (section, role) in [("sources", Role::Source), ("stages", Role::Frame)] {
        let variants = schema["properties"][section]["items"]["oneOf"]
            .as_array()
            .unwrap_or_else(|| panic!("{section} has no oneOf"));
        let kinds: Vec<&str> = variants
            .iter()
            .filter_map(|v| v["properties"]["kind"]["const"].as_str())
            .collect();
        let expected: Vec<&str> = reachflow::stages::kinds()
            .iter()
            .filter(|k| (k.role == Role::Source) == (role == Role::Source))
            .filter(|k| k.role != Role::Experiment)
            .map(|k| k.name)
            .collect();
        assert_eq!(kinds, expected, "{section}");
    }
    let mcap = &schema["properties"]["sources"]["items"]["oneOf"][0];
    assert_eq!(mcap["additionalProperties"], false);
    assert_eq!(mcap["required"], serde_json::json!(["id", "kind", "paths"]));
    for field in [
        "paths",
        "topics",
        "sync_tolerance_ms",
        "on_corrupt",
        "generate",
    ] {
        assert!(mcap["properties"][field].is_object(), "mcap.{field}");
    }
}

#[test]
fn stages_lists_every_kind_with_its_fields() {
    let out = cli(root(), &["stages"]);
    assert_eq!(out.code, 0, "{out:?}");
    for kind in reachflow::stages::kinds() {
        let head = format!("{} ({})\n", kind.name, kind.role.name());
        let start = out
            .stdout
            .find(&head)
            .unwrap_or_else(|| panic!("no `{}` section in:\n{}", head.trim(), out.stdout));
        let section = &out.stdout[start..];
        let section = &section[..section.find("\n\n").unwrap_or(section.len())];
        let props: Vec<&str> = kind.schema["properties"]
            .as_object()
            .map(|m| m.keys().map(String::as_str).collect())
            .unwrap_or_default();
        for field in props.into_iter().chain(["id"]) {
            assert!(
                section.contains(&format!("\n    {field} (")),
                "`{}` does not document `{field}`:\n{section}",
                kind.name
            );
        }
    }
    for (kind, field) in [
        ("mcap", "    sync_tolerance_ms (number, default 20.0)"),
        (
            "mcap",
            "    on_corrupt (one of fail | recover, default \"fail\")",
        ),
        ("mcap", "    paths (list of string, required)"),
        ("mcap", "    topics.rgb (list of string"),
        ("sql", "    query (string, required)"),
        ("frame_quality", "    max_depth_m (number, default 4.5)"),
    ] {
        let one = cli(root(), &["stages", kind]);
        assert_eq!(one.code, 0, "{one:?}");
        assert!(
            one.stdout.contains(field),
            "`stages {kind}` lacks {field:?}:\n{}",
            one.stdout
        );
        assert!(out.stdout.contains(field), "{field:?}");
    }
    let sql = cli(root(), &["stages", "sql"]);
    assert!(sql.stdout.starts_with("sql (table stage)"), "{sql:?}");
    assert!(!sql.stdout.contains("mcap (source)"), "{sql:?}");
}

#[test]
fn stages_with_an_unknown_kind_is_a_usage_error() {
    let out = cli(root(), &["stages", "nope"]);
    assert_eq!(out.code, 2, "{out:?}");
    assert!(out.stdout.is_empty(), "{out:?}");
    assert!(
        out.stderr.contains(
            "unknown kind `nope`; kinds are `mcap`, `folders`, `detect`, `depth`, `project`, `featurize`, `label`, `envelope`, `filter`, `perception_eval`, `overlays`, `frame_quality`, `gt_apples`, `previews`, `sql`, `active_learning` or `filter_eval`"
        ),
        "{out:?}"
    );
}

/// A valid pipeline whose stages are listed before the stages they read.
const OUT_OF_ORDER: &str = "\
name: ordered
sources:
  - id: frames
    kind: mcap
    paths: [bags/*.mcap]
stages:
  - id: summary
    kind: sql
    inputs: [quality, frames_sessions]
    query: |
      SELECT s.file, q.session, avg(q.depth_valid_frac) AS valid
      FROM quality q JOIN frames_sessions s ON q.session = s.session
      GROUP BY s.file, q.session
  - id: quality
    kind: frame_quality
    inputs: [frames]
    max_depth_m: 4.0
";

#[test]
fn parse_resolves_nodes_in_dependency_order_and_declares_tables() {
    let p =
        config::parse(Path::new("ordered.yaml"), OUT_OF_ORDER).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(p.name, "ordered");
    assert_eq!(p.run_dir, Path::new("runs/ordered"));
    let order: Vec<(&str, &str, Role)> = p
        .nodes
        .iter()
        .map(|n| (n.id.as_str(), n.kind.as_str(), n.role))
        .collect();
    assert_eq!(
        order,
        [
            ("frames", "mcap", Role::Source),
            ("quality", "frame_quality", Role::Frame),
            ("summary", "sql", Role::Table),
        ]
    );
    let summary = p.node("summary").expect("summary");
    assert_eq!(summary.inputs, ["quality", "frames_sessions"]);
    assert_eq!(summary.upstream, ["quality", "frames"]);
    assert_eq!(p.node("quality").expect("quality").upstream, ["frames"]);
    assert_eq!(
        (summary.pos.line, summary.pos.col),
        (7, 5),
        "a node's position is its item"
    );
    // Defaults are filled in the canonical config.
    assert_eq!(
        p.node("quality").expect("quality").canonical["max_depth_m"],
        4.0
    );
    assert_eq!(
        p.node("frames").expect("frames").canonical["sync_tolerance_ms"],
        20.0
    );

    let tables = p.tables();
    let names: Vec<&str> = tables.keys().map(String::as_str).collect();
    assert_eq!(
        names,
        [
            "frames",
            "frames_sessions",
            "frames_unpaired",
            "quality",
            "summary"
        ]
    );
    for (name, (owner, decl)) in &tables {
        let last = decl.schema.fields().last().expect("columns");
        if decl.by_session {
            assert_eq!(last.name(), "session", "{name}: `session` comes last");
        }
        assert!(p.node(owner).is_some(), "{name} owned by {owner}");
    }
    let (owner, frames) = &tables["frames"];
    assert_eq!(owner, "frames");
    assert!(frames.by_session);
    let cols: Vec<&str> = frames
        .schema
        .fields()
        .iter()
        .map(|f| f.name().as_str())
        .collect();
    assert_eq!(cols.first(), Some(&"frame"));
    assert_eq!(cols.last(), Some(&"session"));
    assert!(
        cols.contains(&"sync_dt_ms") && cols.contains(&"stamp_ns"),
        "{cols:?}"
    );
    assert_eq!(tables["frames_sessions"].0, "frames");
    // The SQL stage's table comes from planning the query: `session` moved last.
    let (_, summary_t) = &tables["summary"];
    let cols: Vec<&str> = summary_t
        .schema
        .fields()
        .iter()
        .map(|f| f.name().as_str())
        .collect();
    assert_eq!(cols, ["file", "valid", "session"]);
    assert!(summary_t.by_session);
}

#[test]
fn parse_reports_problems_without_reading_data() {
    // The paths match nothing and the run directory does not exist: validation does not care.
    let text = OUT_OF_ORDER.replace("max_depth_m: 4.0", "max_depth_m: 0.2");
    match config::parse(Path::new("bad.yaml"), &text) {
        Err(ConfigError::Invalid(d)) => {
            assert_eq!(d.items.len(), 1, "{d}");
            let p = &d.items[0];
            assert_eq!((p.pos.line, p.pos.col), (17, 18), "{d}");
            assert_eq!(p.path, "stages[1].max_depth_m");
            assert!(p.message.contains("must be above min_depth_m"), "{d}");
            let shown = d.to_string();
            assert!(
                shown.starts_with(
                    "bad.yaml: 1 problem found\n  bad.yaml:17:18: stages[1].max_depth_m: "
                ),
                "{shown}"
            );
        }
        other => panic!("expected invalid, got {other:?}"),
    }
}

/// README's table of kinds lists exactly the registry's kinds, in its order, with their roles.
#[test]
fn readme_lists_the_registry_kinds() {
    let readme = std::fs::read_to_string(root().join("README.md")).expect("README.md");
    let start = readme
        .find("<!-- kinds:start -->")
        .expect("a kinds:start marker");
    let end = readme
        .find("<!-- kinds:end -->")
        .expect("a kinds:end marker");
    let listed: Vec<(String, String)> = readme[start..end]
        .lines()
        .filter_map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            let name = cells.get(1)?.strip_prefix('`')?.strip_suffix('`')?;
            Some((name.to_string(), cells.get(2)?.to_string()))
        })
        .collect();
    let registry: Vec<(String, String)> = reachflow::stages::kinds()
        .iter()
        .map(|k| (k.name.to_string(), k.role.name().to_string()))
        .collect();
    assert_eq!(
        listed, registry,
        "README.md's table of kinds (between the kinds markers) differs from the registry in \
         src/stages/mod.rs"
    );
}
