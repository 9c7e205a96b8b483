//! What `reachflow sql` prints: an aligned table, CSV or NDJSON.
//!
//! NaN and ±infinity print as `NaN`, `inf` and `-inf` in every format. JSON has no numbers for
//! them, so NDJSON writes them as the strings `"NaN"`, `"inf"`, `"-inf"`, where arrow's writer
//! would write `null` (indistinguishable from a missing value); pandas (`read_json(lines=True)`)
//! and DataFusion (`read_json`) read those strings back into float columns.

use std::sync::{Arc, LazyLock};

use datafusion::arrow::array::{Array, AsArray, RecordBatch};
use datafusion::arrow::datatypes::{DataType, FieldRef, Float32Type, Float64Type, SchemaRef};
use datafusion::arrow::error::ArrowError;
use datafusion::arrow::json::writer::{
    Encoder, EncoderFactory, EncoderOptions, LineDelimited, NullableEncoder, WriterBuilder,
    make_encoder,
};

use super::{SqlError, q};

/// Output formats of `reachflow sql`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// An aligned text table.
    Table,
    /// CSV with a header row.
    Csv,
    /// One JSON object per line (NDJSON).
    Json,
}

/// Render batches in `format`.
pub fn render(
    schema: &SchemaRef,
    batches: &[RecordBatch],
    format: Format,
) -> Result<Vec<u8>, SqlError> {
    let mut out = Vec::new();
    match format {
        Format::Table => {
            let s = datafusion::arrow::util::pretty::pretty_format_batches(batches).map_err(q)?;
            if batches.iter().all(|b| b.num_rows() == 0) {
                let names: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
                out.extend_from_slice(
                    format!("(no rows; columns: {})\n", names.join(", ")).as_bytes(),
                );
            } else {
                out.extend_from_slice(s.to_string().as_bytes());
                out.push(b'\n');
            }
        }
        Format::Csv => {
            let mut w = datafusion::arrow::csv::WriterBuilder::new()
                .with_header(true)
                .build(&mut out);
            if batches.is_empty() {
                w.write(&RecordBatch::new_empty(schema.clone()))
                    .map_err(q)?;
            }
            for b in batches {
                w.write(b).map_err(q)?;
            }
        }
        Format::Json => {
            let mut w = WriterBuilder::new()
                .with_encoder_factory(Arc::new(NonFinite))
                .build::<_, LineDelimited>(&mut out);
            for b in batches {
                w.write(b).map_err(q)?;
            }
            w.finish().map_err(q)?;
        }
    }
    Ok(out)
}

/// Encodes float columns as arrow's JSON writer does, except NaN and ±infinity (see the module
/// docs).
#[derive(Debug)]
struct NonFinite;

/// The options of the default encoder a [`NonFinite`] encoder writes finite values with.
static PLAIN: LazyLock<EncoderOptions> = LazyLock::new(EncoderOptions::default);

impl EncoderFactory for NonFinite {
    fn make_default_encoder<'a>(
        &self,
        field: &'a FieldRef,
        array: &'a dyn Array,
        _options: &'a EncoderOptions,
    ) -> Result<Option<NullableEncoder<'a>>, ArrowError> {
        let value: Box<dyn Fn(usize) -> f64 + 'a> = match array.data_type() {
            DataType::Float64 => {
                let a = array.as_primitive::<Float64Type>();
                Box::new(move |i| a.value(i))
            }
            DataType::Float32 => {
                let a = array.as_primitive::<Float32Type>();
                Box::new(move |i| f64::from(a.value(i)))
            }
            _ => return Ok(None),
        };
        let plain = make_encoder(field, array, &PLAIN)?;
        let nulls = array.nulls().cloned();
        Ok(Some(NullableEncoder::new(
            Box::new(FloatEncoder { value, plain }),
            nulls,
        )))
    }
}

/// One float column's encoder.
struct FloatEncoder<'a> {
    value: Box<dyn Fn(usize) -> f64 + 'a>,
    plain: NullableEncoder<'a>,
}

impl Encoder for FloatEncoder<'_> {
    fn encode(&mut self, idx: usize, out: &mut Vec<u8>) {
        let v = (self.value)(idx);
        if v.is_nan() {
            out.extend_from_slice(b"\"NaN\"");
        } else if v == f64::INFINITY {
            out.extend_from_slice(b"\"inf\"");
        } else if v == f64::NEG_INFINITY {
            out.extend_from_slice(b"\"-inf\"");
        } else {
            self.plain.encode(idx, out);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use datafusion::arrow::array::{Float32Array, Float64Array};
    use datafusion::arrow::datatypes::{Field, Schema};

    fn batch() -> (SchemaRef, RecordBatch) {
        let schema: SchemaRef = Arc::new(Schema::new(vec![
            Field::new("x", DataType::Float64, true),
            Field::new("y", DataType::Float32, true),
        ]));
        let x = Float64Array::from(vec![
            Some(f64::NAN),
            Some(f64::INFINITY),
            Some(f64::NEG_INFINITY),
            Some(1.5),
            None,
        ]);
        let y = Float32Array::from(vec![
            Some(0.25),
            Some(f32::NAN),
            Some(f32::NEG_INFINITY),
            None,
            Some(f32::INFINITY),
        ]);
        let b = RecordBatch::try_new(schema.clone(), vec![Arc::new(x), Arc::new(y)]).unwrap();
        (schema, b)
    }

    fn text(format: Format) -> String {
        let (schema, b) = batch();
        String::from_utf8(render(&schema, &[b], format).unwrap()).unwrap()
    }

    #[test]
    fn nan_and_infinity_print_as_nan_and_inf_in_every_format() {
        assert_eq!(
            text(Format::Json),
            "{\"x\":\"NaN\",\"y\":0.25}\n{\"x\":\"inf\",\"y\":\"NaN\"}\n\
             {\"x\":\"-inf\",\"y\":\"-inf\"}\n{\"x\":1.5}\n{\"y\":\"inf\"}\n"
        );
        assert_eq!(
            text(Format::Csv),
            "x,y\nNaN,0.25\ninf,NaN\n-inf,-inf\n1.5,\n,inf\n"
        );
        let table = text(Format::Table);
        for want in ["| NaN ", "| inf ", "| -inf "] {
            assert!(table.contains(want), "{want} in\n{table}");
        }
    }

    #[test]
    fn datafusion_reads_the_json_and_csv_back_as_floats() {
        let dir = tempfile::tempdir().unwrap();
        let rt = super::super::runtime().unwrap();
        for (format, ext) in [(Format::Json, "json"), (Format::Csv, "csv")] {
            let file = dir.path().join(format!("out.{ext}"));
            std::fs::write(&file, text(format)).unwrap();
            let ctx = datafusion::prelude::SessionContext::new();
            let (_, got) = rt
                .block_on(async {
                    let path = file.to_str().unwrap();
                    let schema = batch().0;
                    match format {
                        Format::Json => {
                            let o = datafusion::prelude::JsonReadOptions::default()
                                .schema(&schema)
                                .file_extension(".json");
                            ctx.register_json("t", path, o).await
                        }
                        _ => {
                            let o = datafusion::prelude::CsvReadOptions::new().schema(&schema);
                            ctx.register_csv("t", path, o).await
                        }
                    }
                    .map_err(|e| SqlError::Query(e.to_string()))?;
                    super::super::collect(&ctx, "SELECT x FROM t").await
                })
                .unwrap();
            let x: Vec<Option<f64>> = got
                .iter()
                .flat_map(|b| {
                    b.column(0)
                        .as_primitive::<Float64Type>()
                        .iter()
                        .collect::<Vec<_>>()
                })
                .collect();
            assert_eq!(x.len(), 5, "{format:?}");
            assert!(x[0].unwrap().is_nan(), "{format:?}: {x:?}");
            assert_eq!(
                &x[1..],
                &[
                    Some(f64::INFINITY),
                    Some(f64::NEG_INFINITY),
                    Some(1.5),
                    None
                ]
            );
        }
    }
}
