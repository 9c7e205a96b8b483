//! `kind: filter` — a saved reachability model applied to new candidates (a table stage): each
//! row of a featurize table gets p_reachable and `keep` (send to IK) = p_reachable ≥ threshold.
//!
//! The model is a forest JSON written by a `filter_eval` experiment (`<run>/_models/<id>.json`)
//! or any `Forest::save`; its content hash is part of the cache key, so a retrained model re-runs
//! the stage. The file must exist when the pipeline is validated: stages run before experiments,
//! so a `filter` stage uses the model of an earlier run (or another pipeline's), never one its
//! own run is about to write. A candidate with a missing or non-finite feature cannot be judged: its p_reachable
//! is null and it is kept (the IK check decides), so the filter never loses fruit silently.

use super::{Kind, Operator, Role, TableInput, TableOutput, TableStage};
use std::path::Path;
use std::sync::Arc;

use datafusion::arrow::array::{
    Array, ArrayRef, BooleanArray, Float64Array, RecordBatch, StringArray, UInt32Array, UInt64Array,
};
use datafusion::arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::table::cols::col;
use super::learn_input::default_features;
use super::{InputTable, SchemaProblem, TableDecl};
use crate::learn::forest::Forest;

/// One line for `reachflow stages`.
pub const SUMMARY: &str = "Applies a saved reachability model (a filter_eval experiment's \
<run>/_models/<id>.json) to a featurize table: session, frame, det, candidate_id, p_reachable \
and keep (p_reachable ≥ threshold; candidates with unusable features are kept). Input: a \
featurize table.";

/// Config of a `filter` stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FilterConfig {
    /// The model file, relative to the working directory. Its content is part of the cache key.
    pub model: String,
    /// Candidates with p_reachable below this are rejected (not sent to IK).
    #[serde(default = "half")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub threshold: f64,
    /// The feature columns, in the model's order.
    #[serde(default = "default_features")]
    pub features: Vec<String>,
}

fn half() -> f64 {
    0.5
}

impl FilterConfig {
    /// Load the model, or say what is wrong with it.
    pub fn load(&self) -> Result<Forest, String> {
        if !Path::new(&self.model).is_file() {
            return Err(format!(
                "model file `{}` {} (paths are relative to the working directory; a \
                 filter_eval experiment writes <run>/_models/<id>.json)",
                self.model,
                crate::stages::not_a_file(&self.model)
            ));
        }
        let f = Forest::load(Path::new(&self.model)).map_err(|e| e.to_string())?;
        if f.n_features() != self.features.len() {
            return Err(format!(
                "{}: the model takes {} features, but `features` lists {}",
                self.model,
                f.n_features(),
                self.features.len()
            ));
        }
        if f.n_classes() != 2 {
            return Err(format!(
                "{}: the model has {} classes; a reachability model has 2",
                self.model,
                f.n_classes()
            ));
        }
        Ok(f)
    }


    /// The query reading input table `t`.
    pub fn input_query(&self, t: &str) -> String {
        let f: Vec<String> = self.features.iter().map(|c| format!("\"{c}\"")).collect();
        format!(
            "SELECT session, frame, det, candidate_id, {} FROM \"{t}\" ORDER BY session, frame, det",
            f.join(", ")
        )
    }

    /// Score the rows of [`Self::input_query`].
    pub fn run(&self, rows: &[RecordBatch], schema: &SchemaRef) -> Result<RecordBatch, String> {
        let model = self.load()?;
        let (mut session, mut frame, mut det, mut id) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut x = Vec::new();
        let mut usable = Vec::new();
        for b in rows {
            let s = col::<StringArray>(b, "session")?;
            let fr = col::<UInt32Array>(b, "frame")?;
            let de = col::<UInt32Array>(b, "det")?;
            let ci = col::<UInt64Array>(b, "candidate_id")?;
            let feats: Vec<&Float64Array> = self
                .features
                .iter()
                .map(|c| col::<Float64Array>(b, c))
                .collect::<Result<_, _>>()?;
            for i in 0..b.num_rows() {
                session.push(s.value(i).to_string());
                frame.push(fr.value(i));
                det.push(de.value(i));
                id.push(ci.value(i));
                let row: Vec<f64> = feats
                    .iter()
                    .map(|f| if f.is_null(i) { f64::NAN } else { f.value(i) })
                    .collect();
                let ok = row.iter().all(|v| v.is_finite());
                usable.push(ok);
                if ok {
                    x.extend(row);
                }
            }
        }
        let proba = model.predict_proba(&x).map_err(|e| e.to_string())?;
        let mut p = proba.chunks(2).map(|c| c[1]);
        let p_reach: Vec<Option<f64>> = usable
            .iter()
            .map(|&ok| if ok { p.next() } else { None })
            .collect();
        let keep: Vec<bool> = p_reach
            .iter()
            .map(|p| p.is_none_or(|v| v >= self.threshold))
            .collect();
        let cols: Vec<ArrayRef> = vec![
            Arc::new(StringArray::from(session)),
            Arc::new(UInt32Array::from(frame)),
            Arc::new(UInt32Array::from(det)),
            Arc::new(UInt64Array::from(id)),
            Arc::new(Float64Array::from(p_reach)),
            Arc::new(BooleanArray::from(keep)),
        ];
        RecordBatch::try_new(schema.clone(), cols).map_err(|e| e.to_string())
    }
}

impl Kind for FilterConfig {
    const NAME: &'static str = "filter";
    const ROLE: Role = Role::Table;
    const SUMMARY: &'static str = SUMMARY;

    /// One input with the key and feature columns; the model is loaded here, so `validate`
    /// reports a missing or broken file.
    fn outputs(
        &self,
        id: &str,
        inputs: &[InputTable],
    ) -> Result<Vec<TableDecl>, SchemaProblem> {
        let [input] = inputs else {
            return Err(SchemaProblem {
                field: Some("inputs"),
                message: format!("needs one input (a featurize table), got {}", inputs.len()),
            });
        };
        let mut needed = vec![
            ("session", DataType::Utf8),
            ("frame", DataType::UInt32),
            ("det", DataType::UInt32),
            ("candidate_id", DataType::UInt64),
        ];
        needed.extend(
            self.features
                .iter()
                .map(|c| (c.as_str(), DataType::Float64)),
        );
        super::require_columns(input, &needed)?;
        self.load().map_err(|message| SchemaProblem {
            field: Some("model"),
            message,
        })?;
        Ok(vec![TableDecl {
            name: id.to_string(),
            schema: Arc::new(Schema::new(vec![
                Field::new("session", DataType::Utf8, false),
                Field::new("frame", DataType::UInt32, false),
                Field::new("det", DataType::UInt32, false),
                Field::new("candidate_id", DataType::UInt64, false),
                Field::new("p_reachable", DataType::Float64, true),
                Field::new("keep", DataType::Boolean, false),
            ])),
            by_session: false,
        }])
    }

    fn hashed_files(&self) -> Vec<(&'static str, &str)> {
        vec![("model_blake3", &self.model)]
    }

    fn operator(&self) -> Result<Operator, String> {
        Ok(Operator::Table(Box::new(self.clone())))
    }
}

impl TableStage for FilterConfig {
    fn run(&self, input: &TableInput<'_>) -> Result<TableOutput, String> {
        let t = input.first_input()?;
        let rows = (input.query)(&self.input_query(t))
            .map_err(|e| format!("reading `{t}` failed: {e}"))?;
        let batch = FilterConfig::run(self, &rows, input.first_schema()?)?;
        Ok(TableOutput::one_each(vec![batch], ""))
    }
}
