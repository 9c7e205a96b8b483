//! What a report reads: the run's tables through SQL (one DataFusion context for the whole
//! report), found by the kind of stage that wrote them, and small tables rendered as text.

use std::path::Path;

use datafusion::arrow::array::{Array, RecordBatch, StringArray};
use datafusion::arrow::compute::cast;
use datafusion::arrow::datatypes::DataType;
use datafusion::prelude::SessionContext;

use crate::store::manifest::{Manifest, StageRecord};

/// The run's tables, open for queries.
pub struct RunData<'a> {
    /// The run directory.
    pub run_dir: &'a Path,
    /// Its manifest.
    pub manifest: &'a Manifest,
    rt: tokio::runtime::Runtime,
    ctx: SessionContext,
}

/// A small result rendered as text cells, for HTML and Markdown tables.
#[derive(Debug, Clone, PartialEq)]
pub struct TextTable {
    /// Column names.
    pub header: Vec<String>,
    /// Rows of cells (nulls as "").
    pub rows: Vec<Vec<String>>,
}

impl<'a> RunData<'a> {
    /// Open every table of the run's manifest, reading the tables' folders under `tables` (the
    /// run directory, or a reader's snapshot of it).
    pub fn open(run_dir: &'a Path, tables: &Path, manifest: &'a Manifest) -> Result<Self, String> {
        let rt = crate::sql::runtime().map_err(|e| e.to_string())?;
        let ctx = crate::sql::context(&crate::sql::Limits::report()).map_err(|e| e.to_string())?;
        let ctx = rt
            .block_on(crate::sql::open_run_in(ctx, tables, manifest))
            .map_err(|e| format!("opening the tables of {}: {e}", run_dir.display()))?;
        Ok(RunData {
            run_dir,
            manifest,
            rt,
            ctx,
        })
    }

    /// Run `sql`; the error names `what` (the figure or table it was for).
    pub fn query(&self, what: &str, sql: &str) -> Result<Vec<RecordBatch>, String> {
        self.query_with_schema(what, sql).map(|(_, b)| b)
    }

    fn query_with_schema(
        &self,
        what: &str,
        sql: &str,
    ) -> Result<(datafusion::arrow::datatypes::SchemaRef, Vec<RecordBatch>), String> {
        self.rt
            .block_on(crate::sql::collect_within(
                &self.ctx,
                sql,
                &crate::sql::Limits::report(),
            ))
            .map_err(|e| format!("{what}: {e}"))
    }

    /// Run `sql` and render the result as text (the header even when there are no rows).
    pub fn text_table(&self, what: &str, sql: &str) -> Result<TextTable, String> {
        let (schema, batches) = self.query_with_schema(what, sql)?;
        let mut t = text_table(&batches).map_err(|e| format!("{what}: {e}"))?;
        if t.header.is_empty() {
            t.header = schema.fields().iter().map(|f| f.name().clone()).collect();
        }
        Ok(t)
    }

    /// The number of rows of table `name` (0 if the manifest does not list it).
    pub fn rows(&self, name: &str) -> u64 {
        self.manifest.tables().get(name).map_or(0, |t| t.rows)
    }

    /// The stages of kind `K` that finished in this run, by id.
    pub fn stages_of<K: crate::stages::Kind>(&self) -> Vec<(&'a str, &'a StageRecord)> {
        self.manifest
            .stages
            .iter()
            .filter(|(_, s)| s.kind == K::NAME)
            .map(|(id, s)| (id.as_str(), s))
            .collect()
    }

    /// Whether the run has a table called `name` with every one of `columns`.
    pub fn has_table(&self, name: &str, columns: &[&str]) -> bool {
        self.manifest.tables().get(name).is_some_and(|t| {
            columns
                .iter()
                .all(|c| t.schema.iter().any(|col| col.name == *c))
        })
    }
}

/// Batches as text cells: floats with at most four significant decimals, nulls as "".
pub fn text_table(batches: &[RecordBatch]) -> Result<TextTable, String> {
    let Some(first) = batches.first() else {
        return Ok(TextTable {
            header: Vec::new(),
            rows: Vec::new(),
        });
    };
    let header: Vec<String> = first
        .schema()
        .fields()
        .iter()
        .map(|f| f.name().clone())
        .collect();
    let mut rows = Vec::new();
    for b in batches {
        let cols: Vec<Vec<String>> = (0..b.num_columns())
            .map(|i| column_text(b.column(i).as_ref()))
            .collect::<Result<_, _>>()?;
        for r in 0..b.num_rows() {
            rows.push(cols.iter().map(|c| c[r].clone()).collect());
        }
    }
    Ok(TextTable { header, rows })
}

fn column_text(a: &dyn Array) -> Result<Vec<String>, String> {
    if matches!(a.data_type(), DataType::Float32 | DataType::Float64) {
        let f = cast(a, &DataType::Float64).map_err(|e| e.to_string())?;
        let f = f
            .as_any()
            .downcast_ref::<datafusion::arrow::array::Float64Array>()
            .ok_or("float column did not cast")?;
        return Ok((0..f.len())
            .map(|i| {
                if f.is_null(i) {
                    String::new()
                } else {
                    float_text(f.value(i))
                }
            })
            .collect());
    }
    let s = cast(a, &DataType::Utf8).map_err(|e| e.to_string())?;
    let s = s
        .as_any()
        .downcast_ref::<StringArray>()
        .ok_or("column did not cast to text")?;
    Ok((0..s.len())
        .map(|i| {
            if s.is_null(i) {
                String::new()
            } else {
                s.value(i).to_string()
            }
        })
        .collect())
}

/// A float for people: up to four decimals, trailing zeros dropped.
pub fn float_text(v: f64) -> String {
    if !v.is_finite() {
        return v.to_string();
    }
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.to_string() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floats_read_as_people_write_them() {
        assert_eq!(float_text(0.5), "0.5");
        assert_eq!(float_text(12.0), "12");
        assert_eq!(float_text(0.123456), "0.1235");
        assert_eq!(float_text(-0.00001), "0");
        assert_eq!(float_text(f64::NAN), "NaN");
    }
}
