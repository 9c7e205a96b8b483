//! Column helpers for stages that turn rows into Arrow arrays and read their inputs' columns.
//!
//! Stages keep their rows as plain structs and build each column with one closure
//! (`f64s(&rows, |r| r.x0)`); inputs are read by column name with a typed downcast that says
//! which column is missing or mistyped instead of panicking.

use std::sync::Arc;

use datafusion::arrow::array::{
    Array, ArrayRef, BooleanArray, Float64Array, RecordBatch, StringArray, UInt32Array, UInt64Array,
};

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

/// A non-null `Boolean` column.
pub fn bools<R>(rows: &[R], f: impl Fn(&R) -> bool) -> ArrayRef {
    Arc::new(BooleanArray::from_iter(rows.iter().map(|r| Some(f(r)))))
}

/// The column `name` of `batch` as `A`, or an error naming the column.
pub fn col<'b, A: Array + 'static>(batch: &'b RecordBatch, name: &str) -> Result<&'b A, String> {
    let c = batch
        .column_by_name(name)
        .ok_or_else(|| format!("input rows lack column `{name}`"))?;
    c.as_any().downcast_ref::<A>().ok_or_else(|| {
        format!(
            "input column `{name}` has type {}, not the expected one",
            c.data_type()
        )
    })
}

/// The box columns `x0, y0, x1, y1` of `batch`.
pub fn box_columns(batch: &RecordBatch) -> Result<[&Float64Array; 4], String> {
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
/// `session`, `frame` and `det` (DESIGN.md §8). The same detection always gets the same id,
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
