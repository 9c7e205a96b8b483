//! Table operators: table stages and experiments, run once over finished tables.
//!
//! The node's inputs are registered in a DataFusion session under their names; its operator
//! queries them through [`TableInput::query`] and returns one list of batches per declared
//! table, which are conformed to the declared schemas (columns by name) and written atomically.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use datafusion::arrow::array::RecordBatch;
use datafusion::prelude::SessionContext;

use super::cluster::ClusterLoops;
use super::context::{Ctx, finish_table, stage_table};
use super::plan::node_key;
use super::progress::Task;
use super::{RunError, node_err};
use crate::config::Node;
use crate::stages::{Operator, RemoteLoops, StageContext, TableInput, TableOutput, TableStage};
use crate::store::manifest::TableRecord;
use crate::table::{InputTable, TableDecl};

/// Run the table stage or experiment `n`, unless its key is unchanged and its tables (and side
/// files) are in place.
pub(super) fn run(cx: &mut Ctx<'_>, n: &Node) -> Result<(), RunError> {
    let start = Instant::now();
    let (key, inputs) = node_key(n, &cx.keys);
    cx.keys.insert(n.id.clone(), key.clone());
    let Operator::Table(op) = n.config.operator().map_err(|e| node_err(n, e))? else {
        return Err(node_err(n, "is not a table stage"));
    };
    let ctx = StageContext {
        run_dir: cx.run_dir().to_path_buf(),
        id: n.id.clone(),
    };
    let side_files_lost = op.side_files(&ctx).iter().any(|f| !f.is_file());
    if cx.fresh(n, &key) && !side_files_lost {
        cx.skip(n);
        return Ok(());
    }
    if n.outputs.is_empty() {
        return Err(node_err(n, "declares no table"));
    }
    let produced = execute(cx, n, op.as_ref(), &ctx)?;
    let mut staged = Vec::new();
    for (decl, batches) in n.outputs.iter().zip(produced) {
        let fixed = conform(n, decl, batches)?;
        staged.push((decl, stage_table(cx.run_dir(), n, decl, fixed.into_iter())?));
    }
    // The tables and the manifest's record of them in one commit.
    let _commit = cx.commit()?;
    let mut tables = BTreeMap::new();
    for (decl, w) in staged {
        let rows = finish_table(n, w)?;
        tables.insert(decl.name.clone(), TableRecord::of(decl, rows));
    }
    cx.record(n, key, inputs, tables, start.elapsed().as_secs_f64(), None)
}

/// Register `n`'s inputs and run its operator: one list of batches per declared table.
fn execute(
    cx: &Ctx<'_>,
    n: &Node,
    op: &dyn TableStage,
    ctx: &StageContext,
) -> Result<Vec<Vec<RecordBatch>>, RunError> {
    let rt = crate::sql::runtime().map_err(|e| node_err(n, e.to_string()))?;
    // On a cluster, the stage's queries run there too (its executors read the tables' files).
    let session = match &cx.opts.cluster {
        None => SessionContext::new(),
        Some(address) => rt
            .block_on(super::cluster::remote_context(address))
            .map_err(|e| node_err(n, e))?,
    };
    let registered: Vec<(String, TableRecord)> = n
        .inputs
        .iter()
        .filter_map(|name| {
            let t = cx
                .manifest
                .tables()
                .get(name.as_str())
                .map(|t| (*t).clone());
            t.map(|t| (name.clone(), t))
        })
        .collect();
    let run_dir: PathBuf = cx.run_dir().to_path_buf();
    rt.block_on(async {
        for (name, t) in &registered {
            crate::sql::register(&session, &run_dir, name, t)
                .await
                .map_err(|e| e.to_string())?;
        }
        Ok::<(), String>(())
    })
    .map_err(|e| node_err(n, e))?;
    let query = |sql: &str| -> Result<Vec<RecordBatch>, String> {
        rt.block_on(crate::sql::collect(&session, sql))
            .map(|r| r.1)
            .map_err(|e| e.to_string())
    };
    let task = op
        .progress()
        .map(|(total, unit)| Task::new(cx.opts.progress, &n.id, total, unit));
    let tick = || {
        if let Some(t) = &task {
            t.inc(1)
        }
    };
    let inputs = input_tables(cx, n);
    // On a cluster, an experiment's loops run on its executors.
    let remote = cx.opts.cluster.as_ref().map(|address| ClusterLoops {
        address: address.clone(),
        node: n.id.clone(),
        kind: n.config.name().to_string(),
        fields: n.config.fields(),
        run_dir: cx.run_dir().to_path_buf(),
    });
    let input = TableInput {
        ctx,
        inputs: &inputs,
        outputs: &n.outputs,
        query: &query,
        tick: &tick,
        remote: remote.as_ref().map(|r| r as &dyn RemoteLoops),
    };
    let TableOutput { tables, done } = op.run(&input).map_err(|e| node_err(n, e))?;
    if let Some(t) = &task {
        t.finish(&done);
    }
    if tables.len() != n.outputs.len() {
        let what = format!(
            "produced {} tables but declares {}",
            tables.len(),
            n.outputs.len()
        );
        return Err(node_err(n, what));
    }
    Ok(tables)
}

/// The schemas of `n`'s inputs, as its operator sees them.
fn input_tables(cx: &Ctx<'_>, n: &Node) -> Vec<InputTable> {
    let declared = cx.p.tables();
    n.inputs
        .iter()
        .filter_map(|name| {
            declared.get(name).map(|(_, t)| InputTable {
                name: name.clone(),
                schema: t.schema.clone(),
                frame_aligned: t.by_session,
            })
        })
        .collect()
}

/// The batches with the declared schema: columns by name, since the declared order puts a
/// partition column last.
fn conform(
    n: &Node,
    decl: &TableDecl,
    batches: Vec<RecordBatch>,
) -> Result<Vec<RecordBatch>, RunError> {
    let mut fixed = Vec::with_capacity(batches.len());
    for b in batches {
        let cols = decl
            .schema
            .fields()
            .iter()
            .map(|f| {
                b.column_by_name(f.name()).cloned().ok_or_else(|| {
                    let what = format!(
                        "result lacks planned column `{}` of `{}`",
                        f.name(),
                        decl.name
                    );
                    node_err(n, what)
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let b = RecordBatch::try_new(decl.schema.clone(), cols).map_err(|e| {
            let what = format!(
                "result does not match the planned schema of `{}`: {e}",
                decl.name
            );
            node_err(n, what)
        })?;
        fixed.push(b);
    }
    Ok(fixed)
}
