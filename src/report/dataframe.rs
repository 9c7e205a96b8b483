//! Arrow record batches (what DataFusion returns) as polars DataFrames, the report's analysis
//! frame.
//!
//! polars carries its own Arrow implementation, not arrow-rs, so batches cannot be handed over
//! as they are. Report inputs are small summaries (hundreds of rows), so each column is copied
//! through `Option` vectors of the types the run's tables use; nulls stay nulls. Written here
//! because polars' arrow-rs interop is tied to one arrow-rs version and ours moves with
//! DataFusion.

use datafusion::arrow::array::{
    Array, BooleanArray, Float64Array, Int64Array, RecordBatch, StringArray, UInt64Array,
};
use datafusion::arrow::compute::cast;
use datafusion::arrow::datatypes::DataType;
use polars::prelude::{Column, DataFrame, NamedFrom, Series};

/// The batches as one DataFrame (an empty list gives an empty frame). Integer columns become
/// Int64 or UInt64, floats Float64, text String, booleans Boolean; other types are errors that
/// name the column.
pub fn to_polars(batches: &[RecordBatch]) -> Result<DataFrame, String> {
    let Some(first) = batches.first() else {
        return Ok(DataFrame::empty());
    };
    let schema = first.schema();
    let mut columns = Vec::with_capacity(schema.fields().len());
    for (i, field) in schema.fields().iter().enumerate() {
        let name = field.name().as_str();
        let parts: Vec<&dyn Array> = batches.iter().map(|b| b.column(i).as_ref()).collect();
        let series = match field.data_type() {
            DataType::Boolean => {
                let v: Vec<Option<bool>> =
                    gather::<BooleanArray, _>(&parts, &DataType::Boolean, name, |a, j| a.value(j))?;
                Series::new(name.into(), v)
            }
            DataType::Int8 | DataType::Int16 | DataType::Int32 | DataType::Int64 => {
                let v: Vec<Option<i64>> =
                    gather::<Int64Array, _>(&parts, &DataType::Int64, name, |a, j| a.value(j))?;
                Series::new(name.into(), v)
            }
            DataType::UInt8 | DataType::UInt16 | DataType::UInt32 | DataType::UInt64 => {
                let v: Vec<Option<u64>> =
                    gather::<UInt64Array, _>(&parts, &DataType::UInt64, name, |a, j| a.value(j))?;
                Series::new(name.into(), v)
            }
            DataType::Float16 | DataType::Float32 | DataType::Float64 => {
                let v: Vec<Option<f64>> =
                    gather::<Float64Array, _>(&parts, &DataType::Float64, name, |a, j| a.value(j))?;
                Series::new(name.into(), v)
            }
            DataType::Utf8
            | DataType::LargeUtf8
            | DataType::Utf8View
            | DataType::Dictionary(..) => {
                let v: Vec<Option<String>> =
                    gather::<StringArray, _>(&parts, &DataType::Utf8, name, |a, j| {
                        a.value(j).to_string()
                    })?;
                Series::new(name.into(), v)
            }
            other => {
                return Err(format!(
                    "column `{name}` has type {other}, which the report does not read"
                ));
            }
        };
        columns.push(Column::from(series));
    }
    DataFrame::new_infer_height(columns).map_err(|e| e.to_string())
}

/// Cast every part to `to`, downcast to `A` and read each row with `get` (`None` for nulls).
fn gather<A: Array + 'static, T>(
    parts: &[&dyn Array],
    to: &DataType,
    name: &str,
    get: impl Fn(&A, usize) -> T,
) -> Result<Vec<Option<T>>, String> {
    let mut out = Vec::new();
    for part in parts {
        let cast = cast(*part, to).map_err(|e| format!("column `{name}`: {e}"))?;
        let a = cast
            .as_any()
            .downcast_ref::<A>()
            .ok_or_else(|| format!("column `{name}` did not cast to {to}"))?;
        out.extend((0..a.len()).map(|j| (!a.is_null(j)).then(|| get(a, j))));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use datafusion::arrow::array::UInt32Array;
    use datafusion::arrow::datatypes::{Field, Schema};

    use super::*;

    #[test]
    fn columns_and_nulls_survive_over_several_batches() {
        let schema = Arc::new(Schema::new(vec![
            Field::new("strategy", DataType::Utf8, false),
            Field::new("init_size", DataType::UInt32, false),
            Field::new("mean", DataType::Float64, true),
            Field::new("significant", DataType::Boolean, true),
        ]));
        let batch = |s: &str, n: u32, m: Option<f64>, sig: Option<bool>| {
            RecordBatch::try_new(
                schema.clone(),
                vec![
                    Arc::new(StringArray::from(vec![s])),
                    Arc::new(UInt32Array::from(vec![n])),
                    Arc::new(Float64Array::from(vec![m])),
                    Arc::new(BooleanArray::from(vec![sig])),
                ],
            )
            .unwrap()
        };
        let df = to_polars(&[
            batch("random", 10, Some(0.7), None),
            batch("entropy", 30, None, Some(true)),
        ])
        .unwrap();
        assert_eq!(df.shape(), (2, 4));
        let s = df.column("strategy").unwrap().str().unwrap();
        assert_eq!(s.get(1), Some("entropy"));
        let n = df.column("init_size").unwrap().u64().unwrap();
        assert_eq!(n.get(1), Some(30));
        let m = df.column("mean").unwrap().f64().unwrap();
        assert_eq!((m.get(0), m.get(1)), (Some(0.7), None));
        let sig = df.column("significant").unwrap().bool().unwrap();
        assert_eq!((sig.get(0), sig.get(1)), (None, Some(true)));
        assert_eq!(to_polars(&[]).unwrap().shape(), (0, 0));
    }
}
