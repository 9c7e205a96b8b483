//! What the learning experiments read: a featurize table and a label table, joined on
//! `candidate_id` (docs/design.md §6–§7), and optionally a source's sessions table, whose
//! `config` column says which orchard configuration each session was recorded in (protocol C).
//!
//! The inputs may come in any order; the one with `reachable` is the labels table, the one with
//! `config` (and no `reachable`) the sessions table, the other the features table. Rows are
//! sorted by `candidate_id`, so a seed draws the same split whatever order the partitions were
//! written in. Rows with a missing or
//! non-finite feature are left out and counted (the featurize stage writes NaN for a feature it
//! could not compute).

use std::collections::HashSet;

use datafusion::arrow::array::{Array, BooleanArray, Float64Array, RecordBatch, UInt64Array};
use datafusion::arrow::datatypes::DataType;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{InputTable, LoopData, RemoteLoops, SchemaProblem, TableInput};
use crate::learn::committee::CommitteeConfig;
use crate::table::cols::{col, text};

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

/// The tables an experiment reads.
#[derive(Debug, Clone, PartialEq)]
pub struct InputNames {
    /// The featurize table.
    pub features: String,
    /// The label table.
    pub labels: String,
    /// The sessions table with a `config` column, when given.
    pub sessions: Option<String>,
}

/// Which input is which.
pub fn check_inputs(
    inputs: &[InputTable],
    features: &[String],
) -> Result<InputNames, SchemaProblem> {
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
    let has = |t: &InputTable, c: &str| t.schema.field_with_name(c).is_ok();
    let (pair, sessions): (Vec<&InputTable>, Vec<&InputTable>) = inputs
        .iter()
        .partition(|t| has(t, "reachable") || !has(t, "config"));
    let (a, b) = match (pair.as_slice(), sessions.as_slice()) {
        ([a, b], [] | [_]) => (*a, *b),
        _ => {
            return Err(problem(format!(
                "needs a featurize table and a label table (and, for protocol C, a sessions \
                 table with a `config` column), got {} inputs: {}",
                inputs.len(),
                inputs
                    .iter()
                    .map(|t| format!("`{}`", t.name))
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
    };
    if let [t] = sessions.as_slice() {
        for c in ["session", "config"] {
            let text = t.schema.field_with_name(c).is_ok_and(|f| {
                matches!(
                    f.data_type(),
                    DataType::Utf8 | DataType::Utf8View | DataType::LargeUtf8
                )
            });
            if !text {
                return Err(problem(format!(
                    "the sessions table `{}` needs a text column `{c}`",
                    t.name
                )));
            }
        }
    }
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
    Ok(InputNames {
        features: f.name.clone(),
        labels: l.name.clone(),
        sessions: sessions.first().map(|t| t.name.clone()),
    })
}

/// The query joining the two tables.
pub fn query(features_table: &str, labels_table: &str, features: &[String]) -> String {
    let cols: Vec<String> = features.iter().map(|c| format!("f.\"{c}\"")).collect();
    format!(
        "SELECT f.candidate_id, l.reachable, l.p_arm_x, l.p_arm_y, l.p_arm_z, \
         l.session || '/' || CAST(l.frame AS VARCHAR) AS frame_key, {}, \
         CAST(l.session AS VARCHAR) AS candidate_session \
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
    /// Each row's session, an index into `sessions`.
    pub session: Vec<u32>,
    /// The sessions' names, in order of first appearance.
    pub sessions: Vec<String>,
    /// Each row's orchard configuration, an index into `configs` ([`NO_CONFIG`]: none known);
    /// empty when the experiment reads no sessions table.
    pub config: Vec<u32>,
    /// The configurations' names, sorted.
    pub configs: Vec<String>,
}

/// A row whose session's configuration is not known.
pub const NO_CONFIG: u32 = u32::MAX;

impl Candidates {
    /// Read the rows of [`query`].
    pub fn from_batches(batches: &[RecordBatch], d: usize) -> Result<Self, String> {
        let mut c = Candidates {
            d,
            ..Candidates::default()
        };
        let mut frames: HashSet<String> = HashSet::new();
        let mut session_of: std::collections::HashMap<String, u32> = Default::default();
        let mut row = vec![0.0; d];
        for b in batches {
            let id = col::<UInt64Array>(b, "candidate_id")?;
            let reach = col::<BooleanArray>(b, "reachable")?;
            let px = col::<Float64Array>(b, "p_arm_x")?;
            let py = col::<Float64Array>(b, "p_arm_y")?;
            let pz = col::<Float64Array>(b, "p_arm_z")?;
            // The concatenation may come back as a string view: read as plain UTF-8.
            let fk = text(b, "frame_key").map_err(|e| format!("the join's frame key: {e}"))?;
            let sess =
                text(b, "candidate_session").map_err(|e| format!("the join's session: {e}"))?;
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
                let name = if sess.is_null(i) { "" } else { sess.value(i) };
                let next = c.sessions.len() as u32;
                let k = *session_of.entry(name.to_string()).or_insert(next);
                if k == next {
                    c.sessions.push(name.to_string());
                }
                c.session.push(k);
            }
        }
        c.frames = frames.len();
        Ok(c)
    }

    /// Give each row its session's configuration from `of` (session → configuration).
    pub fn set_configs(&mut self, of: &std::collections::HashMap<String, String>) {
        let mut configs: Vec<String> = self
            .sessions
            .iter()
            .filter_map(|s| of.get(s).cloned())
            .collect();
        configs.sort();
        configs.dedup();
        let index: Vec<u32> = self
            .sessions
            .iter()
            .map(|s| {
                of.get(s)
                    .and_then(|k| configs.iter().position(|c| c == k))
                    .map_or(NO_CONFIG, |i| i as u32)
            })
            .collect();
        self.config = self.session.iter().map(|&s| index[s as usize]).collect();
        self.configs = configs;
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

/// The rows whose configuration (an index into `configs`) is `name`, in row order.
pub fn rows_of(config: &[u32], configs: &[String], name: &str) -> Vec<usize> {
    match configs.iter().position(|c| c == name) {
        Some(k) => (0..config.len())
            .filter(|&i| config[i] == k as u32)
            .collect(),
        None => Vec::new(),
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
        config: data.config.clone(),
        configs: data.configs.clone(),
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
    let names = check_inputs(input.inputs, features).map_err(|p| p.message)?;
    let (f, l) = (&names.features, &names.labels);
    let rows = (input.query)(&query(f, l, features))
        .map_err(|e| format!("reading `{f}` joined with `{l}` failed: {e}"))?;
    let mut c = Candidates::from_batches(&rows, features.len())?;
    if let Some(t) = &names.sessions {
        let rows = (input.query)(&format!(
            "SELECT CAST(session AS VARCHAR) AS session, CAST(config AS VARCHAR) AS config \
             FROM \"{t}\""
        ))
        .map_err(|e| format!("reading the configurations of `{t}` failed: {e}"))?;
        let mut of: std::collections::HashMap<String, String> = Default::default();
        let text = |b: &RecordBatch, name: &str| text(b, name).map_err(|e| format!("`{t}`: {e}"));
        for b in &rows {
            let (s, k) = (text(b, "session")?, text(b, "config")?);
            for i in 0..b.num_rows() {
                if !s.is_null(i) && !k.is_null(i) {
                    of.insert(s.value(i).to_string(), k.value(i).to_string());
                }
            }
        }
        c.set_configs(&of);
    }
    if c.dropped > 0 {
        eprintln!(
            "note: {} candidates of `{f}` have a missing or non-finite feature and are left out",
            c.dropped
        );
    }
    Ok(c)
}
