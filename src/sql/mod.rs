//! SQL over a run's tables, on DataFusion.
//!
//! Every table in a run's manifest is registered under its name as a Parquet listing table;
//! session-partitioned tables expose `session` from their Hive paths. The same session serves
//! `reachflow sql`, the `sql` table stage, and schema planning at validate time (against empty
//! in-memory tables of the declared schemas, so no data is read).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use datafusion::arrow::array::RecordBatch;
use datafusion::arrow::datatypes::{DataType, SchemaRef};
use datafusion::common::tree_node::TreeNodeRecursion;
use datafusion::datasource::MemTable;
use datafusion::datasource::file_format::parquet::ParquetFormat;
use datafusion::datasource::listing::{ListingOptions, ListingTable, ListingTableUrl};
use datafusion::logical_expr::LogicalPlan;
use datafusion::prelude::SessionContext;
use thiserror::Error;

use crate::store::manifest::{Manifest, ManifestError, TableRecord};
use crate::store::parquet::TableError;

mod limits;
mod render;
pub use limits::{Fix, Limits, collect_within, context, default_memory, human_bytes};
pub use render::{Format, render};

/// Why a query failed.
#[derive(Debug, Error)]
pub enum SqlError {
    /// DataFusion rejected or failed the query.
    #[error("{0}")]
    Query(String),
    /// The run directory has no usable manifest.
    #[error("{0}")]
    Run(String),
    /// The manifest records a table's schema that cannot be read back.
    #[error(transparent)]
    Manifest(#[from] ManifestError),
    /// A table the manifest lists does not hold on disk what the manifest records.
    #[error("table `{table}` is damaged: {source}; re-run the pipeline to write it again")]
    Damaged {
        /// The table.
        table: String,
        /// What is wrong with its files.
        #[source]
        source: TableError,
    },
    /// The query ran longer than its timeout.
    #[error("the query ran longer than its time limit of {} s and was stopped; {fix}", limit.as_secs_f64())]
    Timeout {
        /// The limit.
        limit: std::time::Duration,
        /// How to raise it, or what to do instead.
        fix: &'static str,
    },
    /// The query needed more memory than the pool holds.
    #[error(
        "the query needs more memory than its limit of {} and was stopped; {fix}. DataFusion \
         said: {what}",
        limits::human_bytes(*limit)
    )]
    Memory {
        /// The pool's size, bytes.
        limit: u64,
        /// DataFusion's message.
        what: String,
        /// How to raise it, or what to do instead.
        fix: &'static str,
    },
    /// DataFusion's memory pool is full (a [`SqlError::Memory`] once the limit is known).
    #[error("{0}")]
    Exhausted(String),
    /// Output could not be written.
    #[error("cannot write {}: {source}", path.display())]
    Io {
        /// The output path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

fn q(e: impl std::fmt::Display) -> SqlError {
    SqlError::Query(e.to_string())
}

/// A tokio runtime for DataFusion's async API (reachflow itself is synchronous).
pub fn runtime() -> Result<tokio::runtime::Runtime, SqlError> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(q)
}

/// Register the tables of a run (as its manifest lists them) in a new session.
pub async fn open_run(run_dir: &Path, manifest: &Manifest) -> Result<SessionContext, SqlError> {
    open_run_in(SessionContext::new(), run_dir, manifest).await
}

/// Register the tables of a run in `ctx` (a local session, or one whose queries run on a
/// Ballista cluster, whose executors then read the tables' files at the same paths).
pub async fn open_run_in(
    ctx: SessionContext,
    run_dir: &Path,
    manifest: &Manifest,
) -> Result<SessionContext, SqlError> {
    for (name, t) in manifest.tables() {
        // One missing table should not make the others unqueryable.
        if let Err(e) = register(&ctx, run_dir, name, t).await {
            eprintln!("warning: {e}");
        }
    }
    Ok(ctx)
}

/// Register one table of a run.
pub async fn register(
    ctx: &SessionContext,
    run_dir: &Path,
    name: &str,
    t: &TableRecord,
) -> Result<(), SqlError> {
    let dir = run_dir.join(&t.path);
    let dir = std::fs::canonicalize(&dir).map_err(|e| {
        SqlError::Run(format!(
            "table `{name}` is listed in the manifest but {} is missing ({e}); re-run the pipeline",
            dir.display()
        ))
    })?;
    crate::store::parquet::check_table(&dir, t.rows).map_err(|source| SqlError::Damaged {
        table: name.to_string(),
        source,
    })?;
    let schema = t.arrow_schema()?;
    let mut opts =
        ListingOptions::new(Arc::new(ParquetFormat::default())).with_file_extension(".parquet");
    if t.by_session {
        opts = opts.with_table_partition_cols(vec![("session".to_string(), DataType::Utf8)]);
    }
    let file_schema = crate::table::file_schema(&schema, t.by_session);
    let url = format!("{}/", dir.display());
    ctx.register_listing_table(name, url, opts, Some(file_schema), None)
        .await
        .map_err(q)
}

/// Run `sql` and collect the batches. The run's tables are read-only here: `INSERT`, `CREATE`,
/// `DROP` and the like are refused, and so is a `COPY` into a registered table's folder (it would
/// add its files to the table); `COPY` anywhere else is how a query's result leaves as files.
pub async fn collect(
    ctx: &SessionContext,
    sql: &str,
) -> Result<(SchemaRef, Vec<RecordBatch>), SqlError> {
    let plan = ctx.state().create_logical_plan(sql).await.map_err(q)?;
    check_read_only(ctx, &plan).await?;
    let df = ctx.execute_logical_plan(plan).await.map_err(q)?;
    let schema: SchemaRef = Arc::new(df.schema().as_arrow().clone());
    let batches = df.collect().await.map_err(|e| {
        if limits::exhausted(&e) {
            SqlError::Exhausted(e.to_string())
        } else {
            q(e)
        }
    })?;
    Ok((schema, batches))
}

/// Refuse a plan that would change a run's tables: any DML or DDL node, or a `COPY` whose target
/// lies inside the folder of a listing table registered in `ctx`.
async fn check_read_only(ctx: &SessionContext, plan: &LogicalPlan) -> Result<(), SqlError> {
    let mut refused = None;
    let mut targets = Vec::new();
    plan.apply_with_subqueries(|node| {
        match node {
            LogicalPlan::Dml(d) => refused = Some(d.op.to_string()),
            LogicalPlan::Ddl(d) => refused = Some(d.name().to_string()),
            LogicalPlan::Copy(c) => targets.push(c.output_url.clone()),
            _ => {}
        }
        Ok(TreeNodeRecursion::Continue)
    })
    .map_err(q)?;
    if let Some(what) = refused {
        return Err(SqlError::Query(format!(
            "{what} is not run: reachflow's SQL reads a run's tables and never changes them \
             (`reachflow run` writes them); SELECT what you need, or COPY it to files outside the \
             run's table folders"
        )));
    }
    if targets.is_empty() {
        return Ok(());
    }
    let mut folders = Vec::new();
    for name in ctx.catalog_names() {
        let Some(catalog) = ctx.catalog(&name) else {
            continue;
        };
        for schema in catalog.schema_names() {
            let Some(schema) = catalog.schema(&schema) else {
                continue;
            };
            for table in schema.table_names() {
                let Ok(Some(provider)) = schema.table(&table).await else {
                    continue;
                };
                if let Some(listing) = provider.as_ref().downcast_ref::<ListingTable>() {
                    for url in listing.table_paths() {
                        if let Ok(dir) = url.get_url().to_file_path() {
                            folders.push((table.clone(), dir));
                        }
                    }
                }
            }
        }
    }
    if let Some(p) = ctx.state().config().get_extension::<Protected>() {
        folders.extend(p.0.iter().cloned());
    }
    for target in targets {
        // Where DataFusion will write: its own parse of the target (URL escapes, `file:` forms).
        let local = ListingTableUrl::parse(&target)
            .ok()
            .and_then(|u| u.get_url().to_file_path().ok())
            .unwrap_or_else(|| PathBuf::from(&target));
        if let Some(table) = table_folder_holding(&local, &folders) {
            return Err(SqlError::Query(format!(
                "COPY to `{target}` would write into the folder of table `{table}` and change it; \
                 COPY to a folder outside the run's tables"
            )));
        }
    }
    Ok(())
}

/// Table folders a `COPY` may not write into besides those of the tables registered in a
/// session: a run's own, when the session reads a snapshot of it.
#[derive(Debug, Default)]
struct Protected(Vec<(String, PathBuf)>);

/// Refuse `COPY` into the folders of `run_dir`'s tables (as `manifest` lists them) in `ctx`,
/// which reads them elsewhere (a reader's snapshot).
pub fn protect_run(ctx: &SessionContext, run_dir: &Path, manifest: &Manifest) {
    let folders = manifest
        .tables()
        .iter()
        .map(|(name, t)| (name.to_string(), run_dir.join(&t.path)))
        .collect();
    ctx.state_ref()
        .write()
        .config_mut()
        .set_extension(Arc::new(Protected(folders)));
}

/// The table (of `folders`: name and folder) whose folder holds `path`, or is `path`. `path`
/// need not exist: `..` is taken by the text, then its longest existing ancestor is resolved
/// (links) and the rest added.
pub fn table_folder_holding<'a>(path: &Path, folders: &'a [(String, PathBuf)]) -> Option<&'a str> {
    let path = resolve_partly(path);
    folders
        .iter()
        .find(|(_, dir)| {
            let dir = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.clone());
            path.starts_with(dir)
        })
        .map(|(name, _)| name.as_str())
}

fn resolve_partly(path: &Path) -> PathBuf {
    use std::path::Component;
    // `..` taken by the text, as a URL is (a COPY target is one).
    let mut abs = PathBuf::new();
    for c in std::path::absolute(path)
        .unwrap_or_else(|_| path.to_path_buf())
        .components()
    {
        match c {
            Component::ParentDir => {
                abs.pop();
            }
            Component::CurDir => {}
            other => abs.push(other),
        }
    }
    let mut existing = abs.as_path();
    let mut rest = Vec::new();
    loop {
        if let Ok(real) = std::fs::canonicalize(existing) {
            let mut out = real;
            for part in rest.iter().rev() {
                out.push(part);
            }
            return out;
        }
        match (existing.parent(), existing.file_name()) {
            (Some(parent), Some(name)) => {
                rest.push(name.to_os_string());
                existing = parent;
            }
            _ => return abs,
        }
    }
}

/// The output schema of `sql` over empty tables with the given schemas (no data read).
pub fn plan_schema(tables: &[(String, SchemaRef)], sql: &str) -> Result<SchemaRef, SqlError> {
    let rt = runtime()?;
    rt.block_on(async {
        let ctx = SessionContext::new();
        for (name, schema) in tables {
            let t = MemTable::try_new(schema.clone(), vec![vec![]]).map_err(q)?;
            ctx.register_table(name.as_str(), Arc::new(t)).map_err(q)?;
        }
        let df = ctx.sql(sql).await.map_err(q)?;
        Ok(Arc::new(df.schema().as_arrow().clone()))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use datafusion::arrow::datatypes::{Field, Schema};

    #[test]
    fn a_query_is_planned_over_the_schemas_alone() {
        let t: SchemaRef = Arc::new(Schema::new(vec![Field::new("x", DataType::Float64, false)]));
        let tables = [("t".to_string(), t)];
        let s = plan_schema(&tables, "SELECT x * 2 AS y FROM t").unwrap();
        assert_eq!(s.field(0).name(), "y");
        let e = plan_schema(&tables, "SELECT z FROM t").unwrap_err();
        assert!(matches!(e, SqlError::Query(_)), "{e:?}");
        assert!(e.to_string().contains("No field named z"), "{e}");
    }
}
