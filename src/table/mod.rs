//! Tables as every layer sees them: a node's declared output ([`TableDecl`]), an input as a
//! stage sees it ([`InputTable`]), the checks a stage makes of its inputs' schemas, and the
//! Arrow column helpers ([`cols`]). This module depends on nothing else in the crate.

pub mod cols;

use std::sync::Arc;

use datafusion::arrow::datatypes::{DataType, Field, Schema, SchemaRef};

/// A table a node writes: its name (queryable in SQL), Arrow schema and layout.
#[derive(Debug, Clone)]
pub struct TableDecl {
    /// Table name: the node id, or `<id>_<suffix>` for a node's extra tables.
    pub name: String,
    /// Full schema, including the `session` column (last) when `by_session`.
    pub schema: SchemaRef,
    /// Hive-partitioned by `session` (rows belong to frames of a session).
    pub by_session: bool,
}

impl TableDecl {
    /// A session-partitioned table whose other columns are `fields`. `session` comes last, as
    /// DataFusion lists Hive partition columns after the file columns, so the declared schema is
    /// exactly the schema SQL sees.
    pub fn by_session(name: impl Into<String>, fields: Vec<Field>) -> Self {
        let mut all = fields;
        all.push(Field::new("session", DataType::Utf8, false));
        Self {
            name: name.into(),
            schema: Arc::new(Schema::new(all)),
            by_session: true,
        }
    }
}

/// The columns a table's files hold: its schema without `session` when it is partitioned by
/// session (the Hive path holds that column, as DataFusion reads it).
pub fn file_schema(schema: &SchemaRef, by_session: bool) -> SchemaRef {
    if !by_session {
        return schema.clone();
    }
    let fields: Vec<_> = schema
        .fields()
        .iter()
        .filter(|f| f.name() != "session")
        .cloned()
        .collect();
    Arc::new(Schema::new(fields))
}

impl TableDecl {
    /// The columns this table's files hold ([`file_schema`]).
    pub fn file_schema(&self) -> SchemaRef {
        file_schema(&self.schema, self.by_session)
    }
}

/// A config problem found while declaring output schemas: which field, and what is wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct SchemaProblem {
    /// The config key at fault (`query`), or `None` for the stage as a whole.
    pub field: Option<&'static str>,
    /// What is wrong and how to fix it.
    pub message: String,
}

/// The schema of one input table as a stage sees it.
#[derive(Debug, Clone)]
pub struct InputTable {
    /// Table name.
    pub name: String,
    /// Its schema.
    pub schema: SchemaRef,
    /// Whether the producing node is a source or frame stage (frame-aligned rows).
    pub frame_aligned: bool,
}

/// The one input of a frame stage: a frames table (from a source or another frame stage) with
/// `session` and `frame`.
pub fn frames_input(inputs: &[InputTable]) -> Result<&InputTable, SchemaProblem> {
    let [input] = inputs else {
        return Err(SchemaProblem {
            field: Some("inputs"),
            message: format!(
                "needs exactly one input (a frames table), got {}",
                inputs.len()
            ),
        });
    };
    if !input.frame_aligned {
        return Err(SchemaProblem {
            field: Some("inputs"),
            message: format!(
                "input `{}` is not a frames table; a frame stage reads a source or another frame stage",
                input.name
            ),
        });
    }
    require_columns(
        input,
        &[("session", DataType::Utf8), ("frame", DataType::UInt32)],
    )?;
    Ok(input)
}

/// Check that `input` has each `(column, type)`; the message lists what it does have.
pub fn require_columns(
    input: &InputTable,
    needed: &[(&str, DataType)],
) -> Result<(), SchemaProblem> {
    for (name, ty) in needed {
        match input.schema.field_with_name(name) {
            Ok(f) if f.data_type() == ty => {}
            Ok(f) => {
                return Err(SchemaProblem {
                    field: Some("inputs"),
                    message: format!(
                        "input `{}` has column `{name}` of type {}, but {ty} is needed",
                        input.name,
                        f.data_type()
                    ),
                });
            }
            Err(_) => {
                let have: Vec<&str> = input
                    .schema
                    .fields()
                    .iter()
                    .map(|f| f.name().as_str())
                    .collect();
                return Err(SchemaProblem {
                    field: Some("inputs"),
                    message: format!(
                        "input `{}` has no column `{name}` ({ty}); its columns are {}",
                        input.name,
                        have.join(", ")
                    ),
                });
            }
        }
    }
    Ok(())
}

/// A session name as a Hive partition value and a file name: characters other than ASCII
/// letters, digits, `_`, `-` and `.` become `_`, and a value never starts with `.`.
pub fn safe_partition_value(s: &str) -> String {
    let v: String = s
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect();
    if v.is_empty() || v.starts_with('.') {
        format!("_{v}")
    } else {
        v
    }
}
