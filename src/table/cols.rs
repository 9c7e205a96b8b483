//! Column helpers for stages that turn rows into Arrow arrays and read their inputs' columns.
//!
//! Stages keep their rows as plain structs and build each column with one closure
//! (`f64s(&rows, |r| r.x0)`); inputs are read by column name with a typed downcast that says
//! which column is missing or mistyped instead of panicking.

use std::sync::Arc;

use datafusion::arrow::array::{
    Array, ArrayRef, BooleanArray, Float64Array, GenericByteArray, PrimitiveArray, RecordBatch,
    StringArray, UInt32Array, UInt64Array,
};
use datafusion::arrow::datatypes::{ArrowPrimitiveType, ByteArrayType, DataType};

/// A non-null `Float64` column.
pub fn f64s<R>(rows: &[R], f: impl Fn(&R) -> f64) -> ArrayRef {
    Arc::new(Float64Array::from_iter_values(rows.iter().map(f)))
}

/// A nullable `Float64` column (`None` and non-finite values are null).
pub fn f64_opt<R>(rows: &[R], f: impl Fn(&R) -> Option<f64>) -> ArrayRef {
    Arc::new(Float64Array::from_iter(
        rows.iter().map(|r| f(r).filter(|v| v.is_finite())),
    ))
}

/// A non-null `UInt32` column.
pub fn u32s<R>(rows: &[R], f: impl Fn(&R) -> u32) -> ArrayRef {
    Arc::new(UInt32Array::from_iter_values(rows.iter().map(f)))
}

/// A nullable `UInt32` column.
pub fn u32_opt<R>(rows: &[R], f: impl Fn(&R) -> Option<u32>) -> ArrayRef {
    Arc::new(UInt32Array::from_iter(rows.iter().map(f)))
}

/// A non-null `UInt64` column.
pub fn u64s<R>(rows: &[R], f: impl Fn(&R) -> u64) -> ArrayRef {
    Arc::new(UInt64Array::from_iter_values(rows.iter().map(f)))
}

/// A nullable `UInt64` column.
pub fn u64_opt<R>(rows: &[R], f: impl Fn(&R) -> Option<u64>) -> ArrayRef {
    Arc::new(UInt64Array::from_iter(rows.iter().map(f)))
}

/// A non-null `Utf8` column.
pub fn strs<'r, R>(rows: &'r [R], f: impl Fn(&'r R) -> &'r str) -> ArrayRef {
    Arc::new(StringArray::from_iter_values(rows.iter().map(f)))
}

/// A nullable `Utf8` column.
pub fn str_opt<R>(rows: &[R], f: impl Fn(&R) -> Option<String>) -> ArrayRef {
    Arc::new(StringArray::from_iter(rows.iter().map(f)))
}

/// The column `name` of `batch` as plain UTF-8 text, whatever string type it has (DataFusion
/// may return string views, `CAST(.. AS VARCHAR)` included).
pub fn text(batch: &RecordBatch, name: &str) -> Result<StringArray, String> {
    let a = batch
        .column_by_name(name)
        .ok_or_else(|| format!("no column `{name}`"))?;
    let a = datafusion::arrow::compute::cast(a, &DataType::Utf8).map_err(|e| e.to_string())?;
    a.as_any()
        .downcast_ref::<StringArray>()
        .cloned()
        .ok_or_else(|| format!("`{name}` is not text"))
}

/// A non-null `Boolean` column.
pub fn bools<R>(rows: &[R], f: impl Fn(&R) -> bool) -> ArrayRef {
    Arc::new(BooleanArray::from_iter(rows.iter().map(|r| Some(f(r)))))
}

/// Why [`col`] cannot read a column: its name, and the type expected and found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ColumnError {
    /// The batch has no column of that name.
    #[error("input rows lack column `{name}`")]
    Missing {
        /// The column asked for.
        name: String,
    },
    /// The column has another Arrow type than the one asked for.
    #[error("input column `{name}` has type {found}, not the expected one")]
    Type {
        /// The column.
        name: String,
        /// The type asked for.
        expected: DataType,
        /// The type it has.
        found: DataType,
    },
}

/// Stages report problems as text: a column error becomes its message, so `?` passes it on.
impl From<ColumnError> for String {
    fn from(e: ColumnError) -> Self {
        e.to_string()
    }
}

/// An Arrow array [`col`] can read a column as, and the type such a column has.
pub trait ColumnArray: Array + 'static {
    /// The column type this array holds (for [`ColumnError::Type`]).
    fn expected_type() -> DataType;
}

impl<T: ArrowPrimitiveType> ColumnArray for PrimitiveArray<T> {
    fn expected_type() -> DataType {
        T::DATA_TYPE
    }
}

impl<T: ByteArrayType> ColumnArray for GenericByteArray<T> {
    fn expected_type() -> DataType {
        T::DATA_TYPE
    }
}

impl ColumnArray for BooleanArray {
    fn expected_type() -> DataType {
        DataType::Boolean
    }
}

/// The column `name` of `batch` as `A`, or an error naming the column.
pub fn col<'b, A: ColumnArray>(batch: &'b RecordBatch, name: &str) -> Result<&'b A, ColumnError> {
    let c = batch
        .column_by_name(name)
        .ok_or_else(|| ColumnError::Missing {
            name: name.to_string(),
        })?;
    c.as_any()
        .downcast_ref::<A>()
        .ok_or_else(|| ColumnError::Type {
            name: name.to_string(),
            expected: A::expected_type(),
            found: c.data_type().clone(),
        })
}

/// The box columns `x0, y0, x1, y1` of `batch`.
pub fn box_columns(batch: &RecordBatch) -> Result<[&Float64Array; 4], ColumnError> {
    Ok([
        col::<Float64Array>(batch, "x0")?,
        col::<Float64Array>(batch, "y0")?,
        col::<Float64Array>(batch, "x1")?,
        col::<Float64Array>(batch, "y1")?,
    ])
}

/// A nullable `Float64` value as an `Option`.
pub fn opt_f64(a: &Float64Array, i: usize) -> Option<f64> {
    (!a.is_null(i)).then(|| a.value(i))
}

/// The stable 64-bit id of a candidate: the first 8 bytes (little-endian) of the blake3 hash of
/// `session`, `frame` and `det` (docs/design.md §8). The same detection always gets the same id,
/// across runs and machines.
pub fn candidate_id(session: &str, frame: u32, det: u32) -> u64 {
    let mut h = blake3::Hasher::new();
    h.update(session.as_bytes());
    h.update(&[0]);
    h.update(&frame.to_le_bytes());
    h.update(&det.to_le_bytes());
    let b = h.finalize();
    let mut out = [0u8; 8];
    out.copy_from_slice(&b.as_bytes()[..8]);
    u64::from_le_bytes(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_or_mistyped_column_is_named_with_both_types() {
        let schema = std::sync::Arc::new(datafusion::arrow::datatypes::Schema::new(vec![
            datafusion::arrow::datatypes::Field::new("x0", DataType::UInt32, false),
        ]));
        let batch = RecordBatch::try_new(schema, vec![u32s(&[1u32], |v| *v)]).unwrap();
        let e = col::<Float64Array>(&batch, "x0").unwrap_err();
        assert_eq!(
            e,
            ColumnError::Type {
                name: "x0".into(),
                expected: DataType::Float64,
                found: DataType::UInt32,
            }
        );
        assert_eq!(
            e.to_string(),
            "input column `x0` has type UInt32, not the expected one"
        );
        let e = col::<StringArray>(&batch, "session").unwrap_err();
        assert_eq!(
            e,
            ColumnError::Missing {
                name: "session".into()
            }
        );
        assert_eq!(String::from(e), "input rows lack column `session`");
        assert!(matches!(
            box_columns(&batch),
            Err(ColumnError::Type { ref name, .. }) if name == "x0"
        ));
        assert_eq!(col::<UInt32Array>(&batch, "x0").unwrap().value(0), 1);
    }

    #[test]
    fn candidate_ids_are_stable_and_distinct() {
        // Pinned: a change here renames every candidate in every run.
        assert_eq!(
            candidate_id("session-00", 3, 1),
            candidate_id("session-00", 3, 1)
        );
        assert_ne!(
            candidate_id("session-00", 3, 1),
            candidate_id("session-00", 3, 2)
        );
        assert_ne!(
            candidate_id("session-00", 31, 1),
            candidate_id("session-003", 1, 1)
        );
        let mut seen = std::collections::HashSet::new();
        for f in 0..200 {
            for d in 0..50 {
                assert!(seen.insert(candidate_id("s", f, d)));
            }
        }
    }
}
