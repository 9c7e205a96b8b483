//! What the learning experiments read: a featurize table and a label table, joined on
//! `candidate_id` (docs/design.md §6–§7).
//!
//! The two inputs may come in either order; the one with the feature columns is the features
//! table, the one with `reachable` the labels. Rows are sorted by `candidate_id`, so a seed draws
//! the same split whatever order the partitions were written in. Rows with a missing or
//! non-finite feature are left out and counted (the featurize stage writes NaN for a feature it
//! could not compute).

use std::collections::HashSet;

use datafusion::arrow::array::{Array, BooleanArray, Float64Array, RecordBatch, UInt64Array};
use datafusion::arrow::datatypes::DataType;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{InputTable, LoopData, RemoteLoops, SchemaProblem, TableInput};
use crate::learn::committee::CommitteeConfig;
use crate::table::cols::col;

/// The default `features` list of a learning config: the featurize stage's 9 columns.
pub fn default_features() -> Vec<String> {
    super::featurize::FEATURES
        .iter()
        .map(|s| s.to_string())
        .collect()
}

// Defaults the learning kinds share: the protocols' sizes, so that an `active_learning` and a
// `filter_eval` experiment with the same seed draw the same splits.

/// Seed of the first repetition.
pub const DEFAULT_SEED: u64 = 2026;
/// Paired repetitions.
pub const DEFAULT_REPETITIONS: u32 = 30;
/// The labelled set (train + test).
pub const DEFAULT_LABELLED: u32 = 1000;
/// Share of the labelled set kept for testing.
pub const DEFAULT_TEST_FRACTION: f64 = 0.2;
/// Held-out candidates.
pub const DEFAULT_HELDOUT: u32 = 2000;
/// Trees of the learner (scikit-learn's default).
pub const DEFAULT_TREES: u32 = 100;

/// What both learning experiments share: the repetitions and their splits, the learner and its
/// features. `active_learning` and `filter_eval` flatten it into their configs, so a pipeline
/// file gives these keys beside the kind's own; experiments with the same values draw the same
/// splits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default)]
pub struct LearnSetup {
    /// Paired repetitions: repetition r draws its split from seed `seed + r`, so experiments
    /// with the same seed and sizes share their splits.
    #[schemars(range(min = 1, max = 10000))]
    pub repetitions: u32,
    /// The first repetition's seed.
    pub seed: u64,
    /// Candidates in the labelled set (train + test).
    #[schemars(range(min = 4))]
    pub labelled: u32,
    /// Share of the labelled set used for testing (and, in `filter_eval`, for choosing the
    /// recall threshold).
    #[schemars(range(min = 0.01, max = 0.9))]
    pub test_fraction: f64,
    /// Held-out candidates, outside the labelled set and the pool: a large-sample evaluation.
    #[schemars(range(min = 1))]
    pub heldout: u32,
    /// The committee, when a strategy is `qbc`.
    pub committee: CommitteeConfig,
    /// Trees of the learner (scikit-learn default 100; every other setting is sklearn's).
    #[schemars(range(min = 1, max = 2000))]
    pub trees: u32,
    /// The feature columns, in the model's order.
    pub features: Vec<String>,
}

impl Default for LearnSetup {
    fn default() -> Self {
        LearnSetup {
            repetitions: DEFAULT_REPETITIONS,
            seed: DEFAULT_SEED,
            labelled: DEFAULT_LABELLED,
            test_fraction: DEFAULT_TEST_FRACTION,
            heldout: DEFAULT_HELDOUT,
            committee: CommitteeConfig::default(),
            trees: DEFAULT_TREES,
            features: default_features(),
        }
    }
}

/// Which input is which: (features table, labels table).
pub fn check_inputs(
    inputs: &[InputTable],
    features: &[String],
) -> Result<(String, String), SchemaProblem> {
    let problem = |message: String| SchemaProblem {
        field: Some("inputs"),
        message,
    };
    if features.is_empty() {
        return Err(SchemaProblem {
            field: Some("features"),
            message: "lists no feature column".into(),
        });
    }
    if let Some((i, f)) = features
        .iter()
        .enumerate()
        .find(|(i, f)| features[..*i].contains(f))
    {
        return Err(SchemaProblem {
            field: Some("features"),
            message: format!("lists `{f}` twice (again at position {i})"),
        });
    }
    let [a, b] = inputs else {
        return Err(problem(format!(
            "needs two inputs, a featurize table and a label table, got {}",
            inputs.len()
        )));
    };
    let has = |t: &InputTable, c: &str| t.schema.field_with_name(c).is_ok();
    let (f, l) = if has(a, "reachable") && !has(b, "reachable") {
        (b, a)
    } else {
        (a, b)
    };
    if !has(l, "reachable") {
        return Err(problem(format!(
            "neither `{}` nor `{}` has a `reachable` column; one input must be a label stage",
            a.name, b.name
        )));
    }
    let mut needed: Vec<(&str, DataType)> = vec![("candidate_id", DataType::UInt64)];
    needed.extend(features.iter().map(|c| (c.as_str(), DataType::Float64)));
    super::require_columns(f, &needed)?;
    super::require_columns(
        l,
        &[
            ("candidate_id", DataType::UInt64),
            ("reachable", DataType::Boolean),
            ("p_arm_x", DataType::Float64),
            ("p_arm_y", DataType::Float64),
            ("p_arm_z", DataType::Float64),
            ("frame", DataType::UInt32),
            ("session", DataType::Utf8),
        ],
    )?;
    Ok((f.name.clone(), l.name.clone()))
}

/// The query joining the two tables.
pub fn query(features_table: &str, labels_table: &str, features: &[String]) -> String {
    let cols: Vec<String> = features.iter().map(|c| format!("f.\"{c}\"")).collect();
    format!(
        "SELECT f.candidate_id, l.reachable, l.p_arm_x, l.p_arm_y, l.p_arm_z, \
         l.session || '/' || CAST(l.frame AS VARCHAR) AS frame_key, {} \
         FROM \"{features_table}\" f JOIN \"{labels_table}\" l ON f.candidate_id = l.candidate_id \
         ORDER BY f.candidate_id",
        cols.join(", ")
    )
}

/// The joined candidates, one row each.
#[derive(Debug, Clone, Default)]
pub struct Candidates {
    /// Stable ids.
    pub id: Vec<u64>,
    /// Features, row-major, `d` a row.
    pub x: Vec<f64>,
    /// Number of features.
    pub d: usize,
    /// The oracle's label (1 = reachable).
    pub y: Vec<u32>,
    /// The target in the arm frame.
    pub p_arm: Vec<[f64; 3]>,
    /// Frames (session, frame) holding at least one candidate.
    pub frames: usize,
    /// Rows left out for a missing or non-finite feature.
    pub dropped: usize,
}

impl Candidates {
    /// Read the rows of [`query`].
    pub fn from_batches(batches: &[RecordBatch], d: usize) -> Result<Self, String> {
        let mut c = Candidates {
            d,
            ..Candidates::default()
        };
        let mut frames: HashSet<String> = HashSet::new();
        let mut row = vec![0.0; d];
        for b in batches {
            let id = col::<UInt64Array>(b, "candidate_id")?;
            let reach = col::<BooleanArray>(b, "reachable")?;
            let px = col::<Float64Array>(b, "p_arm_x")?;
            let py = col::<Float64Array>(b, "p_arm_y")?;
            let pz = col::<Float64Array>(b, "p_arm_z")?;
            // The concatenation may come back as a string view: cast to plain UTF-8.
            let fk = b
                .column_by_name("frame_key")
                .ok_or("the join lacks its frame key")?;
            let fk = datafusion::arrow::compute::cast(fk, &DataType::Utf8)
                .map_err(|e| format!("the join's frame key: {e}"))?;
            let fk = fk
                .as_any()
                .downcast_ref::<datafusion::arrow::array::StringArray>()
                .ok_or("the join's frame key is not text")?;
            let feats: Vec<&Float64Array> = (0..d)
                .map(|j| {
                    b.column(6 + j)
                        .as_any()
                        .downcast_ref::<Float64Array>()
                        .ok_or_else(|| format!("feature column {j} is not Float64"))
                })
                .collect::<Result<_, _>>()?;
            for i in 0..b.num_rows() {
                if !fk.is_null(i) {
                    frames.insert(fk.value(i).to_string());
                }
                let mut ok = !(id.is_null(i) || reach.is_null(i));
                for (j, f) in feats.iter().enumerate() {
                    row[j] = if f.is_null(i) { f64::NAN } else { f.value(i) };
                    ok &= row[j].is_finite();
                }
                if !ok {
                    c.dropped += 1;
                    continue;
                }
                c.id.push(id.value(i));
                c.y.push(reach.value(i) as u32);
                c.x.extend_from_slice(&row);
                let get = |a: &Float64Array| if a.is_null(i) { f64::NAN } else { a.value(i) };
                c.p_arm.push([get(px), get(py), get(pz)]);
            }
        }
        c.frames = frames.len();
        Ok(c)
    }

    /// Number of candidates.
    pub fn len(&self) -> usize {
        self.y.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.y.is_empty()
    }
}

/// Run `count` loops of an experiment on `remote` with `data`'s features and labels, and read
/// each loop's result (CBOR, as the stage's `run_loop` writes it) as a `T`, in loop order;
/// `what` names a loop in messages ("loop", "repetition").
pub fn remote_loops<T: serde::de::DeserializeOwned>(
    remote: &dyn RemoteLoops,
    data: &Candidates,
    count: usize,
    tick: &(dyn Fn() + Sync),
    what: &str,
) -> Result<Vec<T>, String> {
    let loop_data = LoopData {
        x: data.x.clone(),
        d: data.d,
        y: data.y.clone(),
    };
    let results = remote.run(&loop_data, count, tick)?;
    if results.len() != count {
        return Err(format!(
            "the cluster returned results of {} {what}s for {count}",
            results.len()
        ));
    }
    results
        .iter()
        .map(|bytes| {
            ciborium::from_reader(bytes.as_slice())
                .map_err(|e| format!("a {what}'s result from the cluster is unreadable: {e}"))
        })
        .collect()
}

/// The joined candidates of a learning experiment's two inputs (features ⋈ labels), read with
/// one query; candidates with a missing or non-finite feature are left out, with a note.
pub fn candidates(input: &TableInput<'_>, features: &[String]) -> Result<Candidates, String> {
    let (f, l) = check_inputs(input.inputs, features).map_err(|p| p.message)?;
    let rows = (input.query)(&query(&f, &l, features))
        .map_err(|e| format!("reading `{f}` joined with `{l}` failed: {e}"))?;
    let c = Candidates::from_batches(&rows, features.len())?;
    if c.dropped > 0 {
        eprintln!(
            "note: {} candidates of `{f}` have a missing or non-finite feature and are left out",
            c.dropped
        );
    }
    Ok(c)
}
