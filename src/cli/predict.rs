//! `reachflow predict`: a saved model applied to candidates that arrive outside a pipeline.
//!
//! Input: a Parquet, CSV (with a header) or NDJSON file holding the model's feature columns, or
//! NDJSON on stdin (no file, or `-`). An optional `candidate_id` column is carried through (else
//! the row's number, from 0). Output: `candidate_id, p_reachable, keep` (keep: p_reachable ≥
//! the threshold), as CSV, NDJSON or a table. A missing, null, non-numeric or non-finite
//! feature is an error naming the row (and line) and the column; nothing is written then.

use std::io::Read;
use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result, anyhow};
use datafusion::arrow::array::{
    Array, ArrayRef, BooleanArray, Float64Array, RecordBatch, UInt64Array,
};
use datafusion::arrow::compute::cast;
use datafusion::arrow::datatypes::{DataType, Field, Schema};

use crate::learn::forest::Forest;
use crate::sql::Format;

/// The candidates read: ids and row-major features.
struct Rows {
    ids: Vec<u64>,
    x: Vec<f64>,
}

/// Score the candidates of `input` (stdin NDJSON when `None` or `-`) with `model`.
pub(super) fn run(
    model: &Path,
    input: Option<&Path>,
    features: &[String],
    threshold: f64,
    format: Format,
    out: Option<&Path>,
) -> Result<i32> {
    let forest = Forest::load(model)?;
    check_feature_names(model, &forest, features)?;
    if !(0.0..=1.0).contains(&threshold) {
        return Err(super::UsageError(format!(
            "--threshold {threshold}: give a probability from 0 to 1"
        ))
        .into());
    }
    let rows = match input {
        None => read_ndjson_stdin(features)?,
        Some(p) if p.as_os_str() == "-" => read_ndjson_stdin(features)?,
        Some(p) => read_file(p, features)?,
    };
    let proba = forest.predict_proba(&rows.x)?;
    let p: Vec<f64> = proba.chunks(2).map(|c| c[1]).collect();
    let keep: BooleanArray = p.iter().map(|&v| Some(v >= threshold)).collect();
    let schema = Arc::new(Schema::new(vec![
        Field::new("candidate_id", DataType::UInt64, false),
        Field::new("p_reachable", DataType::Float64, false),
        Field::new("keep", DataType::Boolean, false),
    ]));
    let batch = RecordBatch::try_new(
        schema.clone(),
        vec![
            Arc::new(UInt64Array::from(rows.ids)) as ArrayRef,
            Arc::new(Float64Array::from(p)),
            Arc::new(keep),
        ],
    )?;
    let text = crate::sql::render(&schema, &[batch], format)?;
    match out {
        Some(path) => std::fs::write(path, &text)
            .with_context(|| format!("cannot write {}", path.display()))?,
        None => std::io::Write::write_all(&mut std::io::stdout().lock(), &text)?,
    }
    Ok(super::EXIT_OK)
}

/// A usage error unless `names` names each of `forest`'s features (read from `model`).
pub(super) fn check_feature_names(model: &Path, forest: &Forest, names: &[String]) -> Result<()> {
    if names.len() == forest.n_features() {
        return Ok(());
    }
    Err(super::UsageError(format!(
        "{}: the model takes {} features, but {} are named ({}); give its feature columns, in \
         its order, with --features a,b,c",
        model.display(),
        forest.n_features(),
        names.len(),
        names.join(",")
    ))
    .into())
}

/// NDJSON candidates on stdin, one object a line (blank lines skipped).
fn read_ndjson_stdin(features: &[String]) -> Result<Rows> {
    let mut text = String::new();
    std::io::stdin()
        .read_to_string(&mut text)
        .context("cannot read stdin (NDJSON, one candidate a line)")?;
    let mut rows = Rows {
        ids: Vec::new(),
        x: Vec::new(),
    };
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let at = |what: String| anyhow!("stdin line {}: {what}", i + 1);
        let v: serde_json::Value =
            serde_json::from_str(line).map_err(|e| at(format!("not a JSON object: {e}")))?;
        let obj = v
            .as_object()
            .ok_or_else(|| at("not a JSON object".into()))?;
        for c in features {
            let x = match obj.get(c) {
                None => return Err(at(format!("column `{c}` is missing"))),
                Some(serde_json::Value::Number(n)) => n.as_f64().unwrap_or(f64::NAN),
                // The strings reachflow's own NDJSON writes for non-finite values.
                Some(serde_json::Value::String(s))
                    if ["NaN", "inf", "-inf"].contains(&s.as_str()) =>
                {
                    f64::NAN
                }
                Some(other) => return Err(at(format!("column `{c}` is {other}, not a number"))),
            };
            if !x.is_finite() {
                return Err(at(format!("column `{c}` is not finite")));
            }
            rows.x.push(x);
        }
        let id = match obj.get("candidate_id") {
            None => rows.ids.len() as u64,
            Some(v) => v.as_u64().ok_or_else(|| {
                at(format!(
                    "column `candidate_id` is {v}, not a whole number ≥ 0"
                ))
            })?,
        };
        rows.ids.push(id);
    }
    Ok(rows)
}

/// The candidates of a Parquet, CSV or NDJSON file (by its extension), in file order.
fn read_file(path: &Path, features: &[String]) -> Result<Rows> {
    use datafusion::prelude::{
        CsvReadOptions, JsonReadOptions, ParquetReadOptions, SessionConfig, SessionContext,
    };
    if !path.is_file() {
        return Err(super::UsageError(format!(
            "{}: {}",
            path.display(),
            crate::stages::not_a_file(&path.display().to_string())
        ))
        .into());
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let name = path.display().to_string();
    let ctx = SessionContext::new_with_config(SessionConfig::new().with_target_partitions(1));
    let rt = crate::sql::runtime()?;
    let (batches, header_lines) = rt.block_on(async {
        let (df, header) = match ext.as_str() {
            "parquet" => (ctx.read_parquet(&name, ParquetReadOptions::default()).await?, 0),
            "csv" => (ctx.read_csv(&name, CsvReadOptions::new()).await?, 1),
            "ndjson" | "jsonl" | "json" => (
                ctx.read_json(&name, JsonReadOptions::default().file_extension(&format!(".{ext}")))
                    .await?,
                0,
            ),
            _ => {
                return Err(anyhow!(
                    "{name}: give a .parquet, .csv (with a header) or .ndjson file, or NDJSON on \
                     stdin"
                ));
            }
        };
        Ok::<_, anyhow::Error>((df.collect().await?, header))
    })
    .with_context(|| format!("cannot read {name}"))?;
    let n: usize = batches.iter().map(|b| b.num_rows()).sum();
    let d = features.len();
    let mut rows = Rows {
        ids: Vec::with_capacity(n),
        x: vec![0.0; n * d],
    };
    let place = |row: usize| match ext.as_str() {
        "parquet" => format!("{name}: row {row}"),
        _ => format!("{name}: row {row} (line {})", row + 1 + header_lines),
    };
    let mut start = 0;
    for b in &batches {
        for (j, c) in features.iter().enumerate() {
            let col = b.column_by_name(c).ok_or_else(|| {
                anyhow!(
                    "{name}: no column `{c}` (it has {})",
                    b.schema()
                        .fields()
                        .iter()
                        .map(|f| f.name().as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            })?;
            let v = cast(col, &DataType::Float64)
                .map_err(|e| anyhow!("{name}: column `{c}` is not numeric: {e}"))?;
            let v = v
                .as_any()
                .downcast_ref::<Float64Array>()
                .ok_or_else(|| anyhow!("{name}: column `{c}` is not numeric"))?;
            for i in 0..v.len() {
                if v.is_null(i) {
                    return Err(anyhow!("{}, column `{c}`: no value", place(start + i)));
                }
                let x = v.value(i);
                if !x.is_finite() {
                    return Err(anyhow!(
                        "{}, column `{c}`: {x} is not finite",
                        place(start + i)
                    ));
                }
                rows.x[(start + i) * d + j] = x;
            }
        }
        match b.column_by_name("candidate_id") {
            Some(col) => {
                let ids = cast(col, &DataType::UInt64)
                    .map_err(|e| anyhow!("{name}: column `candidate_id`: {e}"))?;
                let ids = ids.as_any().downcast_ref::<UInt64Array>().ok_or_else(|| {
                    anyhow!("{name}: column `candidate_id` is not a whole number")
                })?;
                for i in 0..ids.len() {
                    if ids.is_null(i) {
                        return Err(anyhow!(
                            "{}, column `candidate_id`: no value",
                            place(start + i)
                        ));
                    }
                    rows.ids.push(ids.value(i));
                }
            }
            None => rows
                .ids
                .extend((start..start + b.num_rows()).map(|i| i as u64)),
        }
        start += b.num_rows();
    }
    Ok(rows)
}
