//! `kind: active_learning` — the paper's experiments (DESIGN.md §7): pool-based active learning
//! with the IK oracle's labels, under protocol A (Table 1) and protocol B (the implementation
//! setting), over repeated paired seeds, with the statistics to say which differences hold.
//!
//! Repetition r uses seed `seed + r`: one split (see [`crate::learn::protocol`]) serves every
//! strategy and both protocols, so comparisons are paired. Protocol A runs one loop per (seed,
//! strategy, initial size) to the largest budget with one query a round; the smaller budgets are
//! read off the same curve (a loop is deterministic, so a 50-query run is exactly the first 50
//! queries of the 100-query run). Protocol B starts from all of train and asks batches from the
//! rest. Loops run in parallel (rayon); each is deterministic, so the tables do not depend on the
//! thread count.
//!
//! Tables: `<id>_curves` (every evaluation of every loop), `<id>_queries` (every query),
//! `<id>_summary` (per protocol, strategy, initial size and budget: mean, std and 95 % CI of the
//! test metrics and of held-out accuracy, normalised area under the curve, labels to reach the
//! target accuracy, paired Wilcoxon against random with Holm's correction), `<id>_splits` (every
//! repetition's sets, for tools that re-run the protocols — `benches/modal_baseline.py`),
//! `<id>_claims` (the paper's claims tested one by one: [`super::claims`]).

use super::{Kind, Operator, Role, TableInput, TableOutput, TableStage};
use std::collections::BTreeMap;
use std::sync::Arc;

use datafusion::arrow::array::{ArrayRef, RecordBatch};
use datafusion::arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::table::cols::{bools, f64_opt, f64s, strs, u32_opt, u32s, u64s};
use super::learn_input::{Candidates, LearnSetup, check_inputs};
use super::{InputTable, SchemaProblem, TableDecl};
use crate::learn::committee::CommitteeConfig;
use crate::learn::forest::ForestConfig;
use crate::learn::metrics::Metrics;
use crate::learn::pool::{self, Oracle, Point, Query, Sets, Spec};
use crate::learn::protocol::{self, Split, SplitConfig};
use crate::learn::stats;
use crate::learn::strategy::Strategy;

/// One line for `reachflow stages`.
pub const SUMMARY: &str = "Pool-based active learning with the label stage as oracle: protocol A \
(paper Table 1: 1,000 labelled, 80/20 split, initial 10/30/50, budgets 50/100, one query a \
round) and protocol B (800 initial, the other candidates as the pool, batches of 50), for \
random, uncertainty, margin, entropy and query-by-committee, over paired seeds. Tables \
<id>_curves, <id>_queries, <id>_summary (mean, std, 95 % CI, normalised AULC, labels to the \
target accuracy, Wilcoxon vs random with Holm), <id>_splits and <id>_claims (the paper's claims, \
each with our mean, 95 % CI, paired test, Holm and a verdict). Inputs: a featurize table and \
a label table.";

/// A strategy as pipeline files name it.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum StrategyName {
    /// Uniform random queries (the baseline every other strategy is tested against).
    Random,
    /// Least confident.
    Uncertainty,
    /// Smallest margin.
    Margin,
    /// Largest entropy.
    Entropy,
    /// Query by committee.
    Qbc,
}

impl StrategyName {
    /// The name in pipeline files.
    pub fn as_str(self) -> &'static str {
        match self {
            StrategyName::Random => "random",
            StrategyName::Uncertainty => "uncertainty",
            StrategyName::Margin => "margin",
            StrategyName::Entropy => "entropy",
            StrategyName::Qbc => "qbc",
        }
    }

    /// The loop's query for this strategy.
    pub fn query(self, committee: &CommitteeConfig) -> Query {
        match self {
            StrategyName::Random => Query::Single(Strategy::Random),
            StrategyName::Uncertainty => Query::Single(Strategy::Uncertainty),
            StrategyName::Margin => Query::Single(Strategy::Margin),
            StrategyName::Entropy => Query::Single(Strategy::Entropy),
            StrategyName::Qbc => Query::Committee(*committee),
        }
    }
}

/// A protocol as pipeline files name it.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, JsonSchema,
)]
pub enum ProtocolName {
    /// The paper's Table 1.
    A,
    /// The paper's implementation setting.
    B,
}

impl ProtocolName {
    fn as_str(self) -> &'static str {
        match self {
            ProtocolName::A => "A",
            ProtocolName::B => "B",
        }
    }
}

/// Protocol A's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ProtocolA {
    /// Initial labelled sizes, drawn from train (both classes guaranteed).
    #[schemars(length(min = 1))]
    pub initial_sizes: Vec<u32>,
    /// Query budgets; each is read off one loop run to the largest.
    #[schemars(length(min = 1))]
    pub budgets: Vec<u32>,
    /// Queries per round.
    #[schemars(range(min = 1))]
    pub batch: u32,
    /// Evaluate the held-out set every this many queries (and at every budget).
    #[schemars(range(min = 1))]
    pub heldout_every: u32,
}

/// Protocol B's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ProtocolB {
    /// At most this many candidates outside the labelled and held-out sets form the pool
    /// (`null`: all of them).
    pub pool: Option<u32>,
    /// Queries per round.
    #[schemars(range(min = 1))]
    pub batch: u32,
    /// Rounds of queries.
    #[schemars(range(min = 1))]
    pub rounds: u32,
}

impl Default for ProtocolA {
    fn default() -> Self {
        ProtocolA {
            initial_sizes: vec![10, 30, 50],
            budgets: vec![50, 100],
            batch: 1,
            heldout_every: 10,
        }
    }
}

impl Default for ProtocolB {
    fn default() -> Self {
        ProtocolB {
            pool: Some(24_000),
            batch: 50,
            rounds: 20,
        }
    }
}

/// Config of an `active_learning` experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ActiveLearningConfig {
    /// The protocols to run.
    #[schemars(length(min = 1))]
    pub protocols: Vec<ProtocolName>,
    /// The strategies; `random` is needed for the significance tests.
    #[schemars(length(min = 1))]
    pub strategies: Vec<StrategyName>,
    /// The repetitions, their splits, the learner and its features.
    #[serde(flatten)]
    pub setup: LearnSetup,
    /// Protocol A.
    pub protocol_a: ProtocolA,
    /// Protocol B.
    pub protocol_b: ProtocolB,
    /// The test accuracy whose first crossing `labels_to_target` reports.
    #[schemars(range(min = 0.0, max = 1.0))]
    pub target_accuracy: f64,
}

impl Default for ActiveLearningConfig {
    fn default() -> Self {
        ActiveLearningConfig {
            setup: LearnSetup::default(),
            protocols: vec![ProtocolName::A, ProtocolName::B],
            strategies: vec![
                StrategyName::Random,
                StrategyName::Uncertainty,
                StrategyName::Margin,
                StrategyName::Entropy,
                StrategyName::Qbc,
            ],
            protocol_a: ProtocolA::default(),
            protocol_b: ProtocolB::default(),
            target_accuracy: 0.95,
        }
    }
}

/// The tables an experiment with `id` writes, by what they hold (in declaration order); the
/// report finds them here.
#[derive(Debug, Clone, PartialEq)]
pub struct Tables {
    /// `<id>_curves`: every evaluation of every loop.
    pub curves: String,
    /// `<id>_queries`: every query.
    pub queries: String,
    /// `<id>_summary`: per protocol, strategy, initial size and budget.
    pub summary: String,
    /// `<id>_splits`: every repetition's split.
    pub splits: String,
    /// `<id>_claims`: the paper's claims tested one by one.
    pub claims: String,
}

impl Tables {
    /// The tables of experiment `id`.
    pub fn of(id: &str) -> Self {
        let t = |s: &str| format!("{id}_{s}");
        Tables {
            curves: t("curves"),
            queries: t("queries"),
            summary: t("summary"),
            splits: t("splits"),
            claims: t("claims"),
        }
    }

    /// Their names, in declaration order.
    pub fn names(self) -> Vec<String> {
        vec![self.curves, self.queries, self.summary, self.splits, self.claims]
    }
}

/// The names of the tables of experiment `id`, in declaration order.
pub fn table_names(id: &str) -> Vec<String> {
    Tables::of(id).names()
}

/// The metrics summarised per cell: (column stem, how to read it off a loop's result).
const SUMMARISED: [&str; 9] = [
    "accuracy",
    "precision",
    "recall",
    "f1",
    "auc",
    "heldout_accuracy",
    "heldout_f1",
    "heldout_auc",
    "aulc",
];

fn curves_fields() -> Vec<Field> {
    let f = |n: &str, t: DataType| Field::new(n, t, false);
    let o = |n: &str| Field::new(n, DataType::Float64, true);
    vec![
        f("protocol", DataType::Utf8),
        f("rep", DataType::UInt32),
        f("seed", DataType::UInt64),
        f("strategy", DataType::Utf8),
        f("init_size", DataType::UInt32),
        f("batch", DataType::UInt32),
        f("round", DataType::UInt32),
        f("queries", DataType::UInt32),
        f("labelled", DataType::UInt32),
        f("oracle_calls", DataType::UInt32),
        f("accuracy", DataType::Float64),
        f("precision", DataType::Float64),
        f("recall", DataType::Float64),
        f("f1", DataType::Float64),
        o("auc"),
        o("heldout_accuracy"),
        o("heldout_precision"),
        o("heldout_recall"),
        o("heldout_f1"),
        o("heldout_auc"),
        f("fit_ms", DataType::Float64),
        f("score_ms", DataType::Float64),
    ]
}

fn queries_fields() -> Vec<Field> {
    let f = |n: &str, t: DataType| Field::new(n, t, false);
    vec![
        f("protocol", DataType::Utf8),
        f("rep", DataType::UInt32),
        f("strategy", DataType::Utf8),
        f("init_size", DataType::UInt32),
        f("round", DataType::UInt32),
        f("rank", DataType::UInt32),
        f("candidate_id", DataType::UInt64),
        f("score", DataType::Float64),
        f("p_reachable", DataType::Float64),
        f("reachable", DataType::Boolean),
    ]
}

fn summary_fields() -> Vec<Field> {
    let f = |n: &str, t: DataType| Field::new(n, t, false);
    let o = |n: String| Field::new(n, DataType::Float64, true);
    let mut v = vec![
        f("protocol", DataType::Utf8),
        f("strategy", DataType::Utf8),
        f("init_size", DataType::UInt32),
        f("budget", DataType::UInt32),
        f("n_seeds", DataType::UInt32),
        o("queries_mean".into()),
        o("oracle_calls_mean".into()),
    ];
    for m in SUMMARISED {
        for s in ["mean", "std", "ci_lo", "ci_hi"] {
            v.push(o(format!("{m}_{s}")));
        }
    }
    v.extend([
        o("target_accuracy".into()),
        Field::new("labels_to_target_median", DataType::UInt32, true),
        o("target_reached_frac".into()),
        o("delta_accuracy_vs_random".into()),
        o("wilcoxon_p".into()),
        o("holm_p".into()),
        Field::new("significant", DataType::Boolean, true),
        o("delta_heldout_accuracy_vs_random".into()),
        o("heldout_wilcoxon_p".into()),
        o("heldout_holm_p".into()),
        Field::new("heldout_significant", DataType::Boolean, true),
        o("fit_ms_mean".into()),
        o("score_ms_mean".into()),
    ]);
    v
}

fn splits_fields() -> Vec<Field> {
    vec![
        Field::new("rep", DataType::UInt32, false),
        Field::new("seed", DataType::UInt64, false),
        Field::new("candidate_id", DataType::UInt64, false),
        Field::new("role", DataType::Utf8, false),
        Field::new("train_order", DataType::UInt32, true),
    ]
}

fn decl(name: String, fields: Vec<Field>) -> TableDecl {
    TableDecl {
        name,
        schema: Arc::new(Schema::new(fields)),
        by_session: false,
    }
}

/// One loop to run.
#[derive(Debug, Clone, Copy)]
struct Task {
    rep: usize,
    protocol: ProtocolName,
    strategy: StrategyName,
    init: usize,
}

/// One loop's result.
struct Done {
    task: Task,
    curve: Vec<Point>,
    asked: Vec<pool::Asked>,
}

impl ActiveLearningConfig {
    fn split_config(&self) -> SplitConfig {
        SplitConfig {
            labelled: self.setup.labelled as usize,
            test_fraction: self.setup.test_fraction,
            heldout: self.setup.heldout as usize,
            pool: if self.protocols.contains(&ProtocolName::B) {
                self.protocol_b.pool.map(|p| p as usize)
            } else {
                Some(0)
            },
        }
    }

    fn train_size(&self) -> usize {
        let l = self.setup.labelled as usize;
        l - (l as f64 * self.setup.test_fraction).round() as usize
    }

    /// Config checks that need no data.
    fn check(&self) -> Result<(), SchemaProblem> {
        let bad = |field: &'static str, message: String| {
            Err(SchemaProblem {
                field: Some(field),
                message,
            })
        };
        let train = self.train_size();
        if self.protocols.contains(&ProtocolName::A) {
            let a = &self.protocol_a;
            if let Some(&k) = a.initial_sizes.iter().find(|&&k| k < 2) {
                return bad(
                    "protocol_a",
                    format!("initial size {k} cannot hold both classes; use 2 or more"),
                );
            }
            let biggest = a.initial_sizes.iter().copied().max().unwrap_or(0) as usize;
            let budget = a.budgets.iter().copied().max().unwrap_or(0) as usize;
            if biggest + budget > train {
                return bad(
                    "protocol_a",
                    format!(
                        "initial size {biggest} + budget {budget} exceeds the {train} train \
                         candidates (labelled {} × (1 − test_fraction {}))",
                        self.setup.labelled, self.setup.test_fraction
                    ),
                );
            }
            if a.budgets.contains(&0) {
                return bad("protocol_a", "a budget of 0 asks nothing".into());
            }
            for (what, list) in [("budgets", &a.budgets), ("initial_sizes", &a.initial_sizes)] {
                let mut v = list.clone();
                v.sort_unstable();
                v.dedup();
                if v.len() != list.len() {
                    return bad(
                        "protocol_a",
                        format!("`{what}` lists a value twice (it would count its seeds twice)"),
                    );
                }
            }
            if let Some(b) = a.budgets.iter().find(|&&b| b % a.batch.max(1) != 0) {
                return bad(
                    "protocol_a",
                    format!(
                        "budget {b} is not a multiple of the batch {}; a curve has points only \
                         after whole batches",
                        a.batch
                    ),
                );
            }
        }
        if self.strategies.len() > 1 && !self.strategies.contains(&StrategyName::Random) {
            return bad(
                "strategies",
                "the significance tests compare with `random`; add it to the list".into(),
            );
        }
        let mut seen = self.strategies.clone();
        seen.sort_by_key(|s| *s as u8);
        seen.dedup();
        if seen.len() != self.strategies.len() {
            return bad("strategies", "lists a strategy twice".into());
        }
        let mut seen = self.protocols.clone();
        seen.sort_unstable();
        seen.dedup();
        if seen.len() != self.protocols.len() {
            return bad(
                "protocols",
                "lists a protocol twice (it would run its loops twice and count every seed twice)"
                    .into(),
            );
        }
        Ok(())
    }


    fn spec(&self, t: &Task, seed: u64) -> Spec {
        let forest = ForestConfig {
            n_trees: self.setup.trees as usize,
            ..ForestConfig::default()
        };
        let query = t.strategy.query(&self.setup.committee);
        match t.protocol {
            ProtocolName::A => {
                let a = &self.protocol_a;
                let budget = a.budgets.iter().copied().max().unwrap_or(0) as usize;
                let every = a.heldout_every.max(1) as usize;
                let mut at: Vec<usize> = (0..=budget).step_by(every).collect();
                at.extend(a.budgets.iter().map(|&b| b as usize));
                Spec {
                    query,
                    batch: a.batch.max(1) as usize,
                    budget,
                    forest,
                    seed,
                    heldout_at: at,
                }
            }
            ProtocolName::B => {
                let b = &self.protocol_b;
                let batch = b.batch.max(1) as usize;
                let budget = batch * b.rounds as usize;
                Spec {
                    query,
                    batch,
                    budget,
                    forest,
                    seed,
                    heldout_at: (0..=budget).step_by(batch).collect(),
                }
            }
        }
    }

    /// How many loops [`Self::run`] runs.
    pub fn loop_count(&self) -> usize {
        self.tasks().len()
    }

    fn tasks(&self) -> Vec<Task> {
        let mut v = Vec::new();
        for rep in 0..self.setup.repetitions as usize {
            for &protocol in &self.protocols {
                for &strategy in &self.strategies {
                    match protocol {
                        ProtocolName::A => {
                            for &k in &self.protocol_a.initial_sizes {
                                v.push(Task {
                                    rep,
                                    protocol,
                                    strategy,
                                    init: k as usize,
                                });
                            }
                        }
                        ProtocolName::B => v.push(Task {
                            rep,
                            protocol,
                            strategy,
                            init: self.train_size(),
                        }),
                    }
                }
            }
        }
        // Protocol B's loops are the long ones: start them first so the pool stays busy.
        v.sort_by_key(|t| std::cmp::Reverse(t.protocol));
        v
    }

    /// Run every loop on `data` and build the tables in the order of [`Self::outputs`].
    pub fn run(
        &self,
        data: &Candidates,
        schemas: &[SchemaRef],
        on_loop_done: &(dyn Fn() + Sync),
    ) -> Result<Vec<RecordBatch>, String> {
        let split_cfg = self.split_config();
        let splits: Vec<Split> = (0..self.setup.repetitions as usize)
            .map(|r| protocol::draw(&data.y, &split_cfg, self.setup.seed + r as u64))
            .collect::<Result<_, _>>()
            .map_err(|e| e.to_string())?;
        if self.protocols.contains(&ProtocolName::B) {
            let need = (self.protocol_b.batch * self.protocol_b.rounds) as usize;
            if let Some(s) = splits.iter().find(|s| s.rest.len() < need) {
                return Err(format!(
                    "protocol B's pool holds {} candidates, fewer than batch × rounds = {need}; \
                     lower `protocol_b.rounds` or `heldout`/`labelled`, or record more frames",
                    s.rest.len()
                ));
            }
        }
        let tasks = self.tasks();
        let done: Vec<Done> = tasks
            .par_iter()
            .map(|t| {
                let s = &splits[t.rep];
                let sets = match t.protocol {
                    ProtocolName::A => Sets {
                        initial: &s.train[..t.init],
                        pool: &s.train[t.init..],
                        test: &s.test,
                        heldout: &s.heldout,
                    },
                    ProtocolName::B => Sets {
                        initial: &s.train,
                        pool: &s.rest,
                        test: &s.test,
                        heldout: &s.heldout,
                    },
                };
                let spec = self.spec(t, self.setup.seed + t.rep as u64);
                let mut oracle = Oracle::new(&data.y);
                let out = pool::run(&data.x, data.d, &mut oracle, sets, &spec)
                    .map_err(|e| e.to_string())?;
                on_loop_done();
                Ok(Done {
                    task: *t,
                    curve: out.curve,
                    asked: out.asked,
                })
            })
            .collect::<Result<_, String>>()?;
        let batch = |schema: &SchemaRef, cols: Vec<ArrayRef>| {
            RecordBatch::try_new(schema.clone(), cols).map_err(|e| e.to_string())
        };
        let [c, q, s, sp, cl] = schemas else {
            return Err("active_learning declares five tables".into());
        };
        Ok(vec![
            batch(c, self.curves(&done))?,
            batch(q, self.queries(&done, data))?,
            batch(s, self.summary(&done))?,
            batch(sp, self.splits(&splits, data))?,
            batch(cl, self.claims(&done, &splits, data))?,
        ])
    }

    fn curves(&self, done: &[Done]) -> Vec<ArrayRef> {
        let rows: Vec<(&Done, &Point)> = done
            .iter()
            .flat_map(|d| d.curve.iter().map(move |p| (d, p)))
            .collect();
        let batch_of = |d: &Done| match d.task.protocol {
            ProtocolName::A => self.protocol_a.batch,
            ProtocolName::B => self.protocol_b.batch,
        };
        let h = |f: fn(&Metrics) -> f64| f64_opt(&rows, move |(_, p)| p.heldout.as_ref().map(f));
        vec![
            strs(&rows, |(d, _)| d.task.protocol.as_str()),
            u32s(&rows, |(d, _)| d.task.rep as u32),
            u64s(&rows, |(d, _)| self.setup.seed + d.task.rep as u64),
            strs(&rows, |(d, _)| {
                d.task.strategy.query(&self.setup.committee).name()
            }),
            u32s(&rows, |(d, _)| d.task.init as u32),
            u32s(&rows, |(d, _)| batch_of(d)),
            u32s(&rows, |(_, p)| p.round as u32),
            u32s(&rows, |(_, p)| p.queries as u32),
            u32s(&rows, |(_, p)| p.labelled as u32),
            u32s(&rows, |(_, p)| p.oracle_calls as u32),
            f64s(&rows, |(_, p)| p.test.accuracy),
            f64s(&rows, |(_, p)| p.test.precision),
            f64s(&rows, |(_, p)| p.test.recall),
            f64s(&rows, |(_, p)| p.test.f1),
            f64_opt(&rows, |(_, p)| Some(p.test.auc)),
            h(|m| m.accuracy),
            h(|m| m.precision),
            h(|m| m.recall),
            h(|m| m.f1),
            h(|m| m.auc),
            f64s(&rows, |(_, p)| p.fit_s * 1e3),
            f64s(&rows, |(_, p)| p.score_s * 1e3),
        ]
    }

    /// The paper's claims ([`super::claims`]) from protocol A's held-out results at each
    /// budget.
    fn claims(&self, done: &[Done], splits: &[Split], data: &Candidates) -> Vec<ArrayRef> {
        // Each repetition's share of reachable held-out candidates, once.
        let positive: Vec<f64> = splits
            .iter()
            .map(|s| {
                let n = s.heldout.iter().filter(|&&i| data.y[i] == 1).count();
                n as f64 / s.heldout.len().max(1) as f64
            })
            .collect();
        let mut cells = super::claims::Cells::new();
        for d in done.iter().filter(|d| d.task.protocol == ProtocolName::A) {
            let positive = positive[d.task.rep];
            for &b in &self.protocol_a.budgets {
                let b = b as usize;
                let at = d
                    .curve
                    .iter()
                    .rfind(|p| p.queries <= b && p.heldout.is_some());
                if let Some(m) = at.and_then(|p| p.heldout) {
                    cells
                        .entry((d.task.strategy, d.task.init, b))
                        .or_default()
                        .insert(
                            d.task.rep,
                            super::claims::RepValues {
                                accuracy: m.accuracy,
                                rejected: m.rejected,
                                positive,
                            },
                        );
                }
            }
        }
        super::claims::table(&cells, &self.strategies)
    }

    fn queries(&self, done: &[Done], data: &Candidates) -> Vec<ArrayRef> {
        let rows: Vec<(&Done, &pool::Asked)> = done
            .iter()
            .flat_map(|d| d.asked.iter().map(move |a| (d, a)))
            .collect();
        vec![
            strs(&rows, |(d, _)| d.task.protocol.as_str()),
            u32s(&rows, |(d, _)| d.task.rep as u32),
            strs(&rows, |(d, _)| {
                d.task.strategy.query(&self.setup.committee).name()
            }),
            u32s(&rows, |(d, _)| d.task.init as u32),
            u32s(&rows, |(_, a)| a.round as u32),
            u32s(&rows, |(_, a)| a.rank as u32),
            u64s(&rows, |(_, a)| data.id[a.row]),
            f64s(&rows, |(_, a)| a.score),
            f64s(&rows, |(_, a)| a.p1),
            bools(&rows, |(_, a)| a.label == 1),
        ]
    }

    fn splits(&self, splits: &[Split], data: &Candidates) -> Vec<ArrayRef> {
        let mut rows: Vec<(u32, u64, &'static str, Option<u32>)> = Vec::new();
        for (r, s) in splits.iter().enumerate() {
            let r = r as u32;
            for (i, &row) in s.train.iter().enumerate() {
                rows.push((r, data.id[row], "train", Some(i as u32)));
            }
            for (set, role) in [
                (&s.test, "test"),
                (&s.heldout, "heldout"),
                (&s.rest, "pool"),
            ] {
                rows.extend(set.iter().map(|&row| (r, data.id[row], role, None)));
            }
        }
        vec![
            u32s(&rows, |r| r.0),
            u64s(&rows, |r| self.setup.seed + r.0 as u64),
            u64s(&rows, |r| r.1),
            strs(&rows, |r| r.2),
            u32_opt(&rows, |r| r.3),
        ]
    }

    /// The per-cell statistics. A cell is (protocol, strategy, initial size, budget); within it
    /// every repetition contributes the curve point at the budget (or its last point, if the pool
    /// ran dry first — `queries_mean` then falls short of the budget).
    fn summary(&self, done: &[Done]) -> Vec<ArrayRef> {
        type Key = (ProtocolName, usize, usize, u8); // protocol, init, budget, strategy order
        let mut cells: BTreeMap<Key, (StrategyName, Vec<(usize, CellValues)>)> = BTreeMap::new();
        for d in done {
            let t = &d.task;
            let budgets: Vec<usize> = match t.protocol {
                ProtocolName::A => self
                    .protocol_a
                    .budgets
                    .iter()
                    .map(|&b| b as usize)
                    .collect(),
                ProtocolName::B => {
                    vec![self.protocol_b.batch as usize * self.protocol_b.rounds as usize]
                }
            };
            let order = self
                .strategies
                .iter()
                .position(|s| *s == t.strategy)
                .unwrap_or(0) as u8;
            for b in budgets {
                let v = CellValues::of(&d.curve, b, self.target_accuracy);
                cells
                    .entry((t.protocol, t.init, b, order))
                    .or_insert_with(|| (t.strategy, Vec::new()))
                    .1
                    .push((t.rep, v));
            }
        }
        // Paired tests against random in the same (protocol, init, budget).
        struct Row {
            key: Key,
            strategy: StrategyName,
            vals: Vec<(usize, CellValues)>,
            delta: Option<f64>,
            p: Option<f64>,
            delta_h: Option<f64>,
            p_h: Option<f64>,
            holm: Option<f64>,
            holm_h: Option<f64>,
        }
        let mut rows: Vec<Row> = cells
            .into_iter()
            .map(|(key, (strategy, mut vals))| {
                vals.sort_by_key(|v| v.0);
                Row {
                    key,
                    strategy,
                    vals,
                    delta: None,
                    p: None,
                    delta_h: None,
                    p_h: None,
                    holm: None,
                    holm_h: None,
                }
            })
            .collect();
        let random: BTreeMap<(ProtocolName, usize, usize), Vec<(usize, CellValues)>> = rows
            .iter()
            .filter(|r| r.strategy == StrategyName::Random)
            .map(|r| ((r.key.0, r.key.1, r.key.2), r.vals.clone()))
            .collect();
        for r in rows.iter_mut() {
            if r.strategy == StrategyName::Random {
                continue;
            }
            let Some(base) = random.get(&(r.key.0, r.key.1, r.key.2)) else {
                continue;
            };
            let paired = |f: fn(&CellValues) -> f64| {
                let (mut a, mut b) = (Vec::new(), Vec::new());
                for (rep, v) in &r.vals {
                    if let Some((_, w)) = base.iter().find(|(q, _)| q == rep) {
                        a.push(f(v));
                        b.push(f(w));
                    }
                }
                let d: Vec<f64> = a.iter().zip(&b).map(|(x, y)| x - y).collect();
                (stats::summary(&d).mean, stats::wilcoxon(&a, &b))
            };
            let (d, p) = paired(|v| v.accuracy);
            r.delta = Some(d);
            r.p = Some(p);
            let (d, p) = paired(|v| v.heldout_accuracy);
            r.delta_h = Some(d).filter(|d| d.is_finite());
            r.p_h = r.delta_h.map(|_| p);
        }
        // Holm over each protocol's comparisons. Strategies whose every repetition gave exactly
        // the same value in a cell (for a binary label uncertainty, margin and entropy always
        // do) test one hypothesis, counted once; its adjusted p is copied to each of them.
        for proto in [ProtocolName::A, ProtocolName::B] {
            for heldout in [false, true] {
                let value = |r: &Row| -> Vec<u64> {
                    r.vals
                        .iter()
                        .map(|(_, v)| {
                            if heldout {
                                v.heldout_accuracy
                            } else {
                                v.accuracy
                            }
                            .to_bits()
                        })
                        .collect()
                };
                let idx: Vec<usize> = (0..rows.len())
                    .filter(|&i| {
                        rows[i].key.0 == proto
                            && if heldout { rows[i].p_h } else { rows[i].p }.is_some()
                    })
                    .collect();
                // One representative per distinct hypothesis.
                let mut reps: Vec<usize> = Vec::new();
                let mut of: Vec<usize> = Vec::with_capacity(idx.len());
                for &i in &idx {
                    let same = reps.iter().position(|&j| {
                        rows[j].key.1 == rows[i].key.1
                            && rows[j].key.2 == rows[i].key.2
                            && value(&rows[j]) == value(&rows[i])
                    });
                    match same {
                        Some(k) => of.push(k),
                        None => {
                            of.push(reps.len());
                            reps.push(i);
                        }
                    }
                }
                let ps: Vec<f64> = reps
                    .iter()
                    .map(|&i| if heldout { rows[i].p_h } else { rows[i].p }.unwrap_or(1.0))
                    .collect();
                let adj = stats::holm(&ps);
                for (&i, &k) in idx.iter().zip(&of) {
                    if heldout {
                        rows[i].holm_h = Some(adj[k]);
                    } else {
                        rows[i].holm = Some(adj[k]);
                    }
                }
            }
        }
        let mut cols: Vec<ArrayRef> = vec![
            strs(&rows, |r| r.key.0.as_str()),
            strs(&rows, |r| r.strategy.query(&self.setup.committee).name()),
            u32s(&rows, |r| r.key.1 as u32),
            u32s(&rows, |r| r.key.2 as u32),
            u32s(&rows, |r| r.vals.len() as u32),
            f64_opt(&rows, |r| Some(mean(&r.vals, |v| v.queries))),
            f64_opt(&rows, |r| Some(mean(&r.vals, |v| v.oracle_calls))),
        ];
        let getters: [fn(&CellValues) -> f64; 9] = [
            |v| v.accuracy,
            |v| v.precision,
            |v| v.recall,
            |v| v.f1,
            |v| v.auc,
            |v| v.heldout_accuracy,
            |v| v.heldout_f1,
            |v| v.heldout_auc,
            |v| v.aulc,
        ];
        for g in getters {
            let sums: Vec<stats::Summary> = rows
                .iter()
                .map(|r| stats::summary(&r.vals.iter().map(|(_, v)| g(v)).collect::<Vec<_>>()))
                .collect();
            cols.push(f64_opt(&sums, |s| Some(s.mean)));
            cols.push(f64_opt(&sums, |s| Some(s.std)));
            cols.push(f64_opt(&sums, |s| Some(s.ci_lo)));
            cols.push(f64_opt(&sums, |s| Some(s.ci_hi)));
        }
        let target = self.target_accuracy;
        cols.extend([
            f64_opt(&rows, |_| Some(target)),
            u32_opt(&rows, |r| {
                let mut reached: Vec<u32> = r
                    .vals
                    .iter()
                    .filter_map(|(_, v)| v.labels_to_target)
                    .collect();
                reached.sort_unstable();
                // The median over all repetitions, counting misses as "never": defined only when
                // at least half reached the target.
                let n = r.vals.len();
                (n > 0 && (n - 1) / 2 < reached.len()).then(|| reached[(n - 1) / 2])
            }),
            f64_opt(&rows, |r| {
                let hit = r
                    .vals
                    .iter()
                    .filter(|(_, v)| v.labels_to_target.is_some())
                    .count();
                Some(hit as f64 / r.vals.len().max(1) as f64)
            }),
            f64_opt(&rows, |r| r.delta),
            f64_opt(&rows, |r| r.p),
            f64_opt(&rows, |r| r.holm),
            Arc::new(datafusion::arrow::array::BooleanArray::from_iter(
                rows.iter().map(|r| r.holm.map(|p| p < 0.05)),
            )),
            f64_opt(&rows, |r| r.delta_h),
            f64_opt(&rows, |r| r.p_h),
            f64_opt(&rows, |r| r.holm_h),
            Arc::new(datafusion::arrow::array::BooleanArray::from_iter(
                rows.iter().map(|r| r.holm_h.map(|p| p < 0.05)),
            )),
            f64_opt(&rows, |r| Some(mean(&r.vals, |v| v.fit_ms))),
            f64_opt(&rows, |r| Some(mean(&r.vals, |v| v.score_ms))),
        ]);
        cols
    }
}

fn mean(vals: &[(usize, CellValues)], f: fn(&CellValues) -> f64) -> f64 {
    stats::summary(&vals.iter().map(|(_, v)| f(v)).collect::<Vec<_>>()).mean
}

/// What one repetition contributes to a cell.
#[derive(Debug, Clone, Copy)]
struct CellValues {
    queries: f64,
    oracle_calls: f64,
    accuracy: f64,
    precision: f64,
    recall: f64,
    f1: f64,
    auc: f64,
    heldout_accuracy: f64,
    heldout_f1: f64,
    heldout_auc: f64,
    aulc: f64,
    labels_to_target: Option<u32>,
    fit_ms: f64,
    score_ms: f64,
}

impl CellValues {
    fn of(curve: &[Point], budget: usize, target: f64) -> Self {
        let upto: Vec<&Point> = curve.iter().filter(|p| p.queries <= budget).collect();
        let end = upto.last().copied().or(curve.first());
        let nan = f64::NAN;
        let Some(end) = end else {
            return CellValues {
                queries: nan,
                oracle_calls: nan,
                accuracy: nan,
                precision: nan,
                recall: nan,
                f1: nan,
                auc: nan,
                heldout_accuracy: nan,
                heldout_f1: nan,
                heldout_auc: nan,
                aulc: nan,
                labels_to_target: None,
                fit_ms: nan,
                score_ms: nan,
            };
        };
        let xs: Vec<f64> = upto.iter().map(|p| p.labelled as f64).collect();
        let ys: Vec<f64> = upto.iter().map(|p| p.test.accuracy).collect();
        let h = end.heldout;
        CellValues {
            queries: end.queries as f64,
            oracle_calls: end.oracle_calls as f64,
            accuracy: end.test.accuracy,
            precision: end.test.precision,
            recall: end.test.recall,
            f1: end.test.f1,
            auc: end.test.auc,
            heldout_accuracy: h.map_or(nan, |m| m.accuracy),
            heldout_f1: h.map_or(nan, |m| m.f1),
            heldout_auc: h.map_or(nan, |m| m.auc),
            aulc: stats::normalised_area(&xs, &ys),
            labels_to_target: upto
                .iter()
                .find(|p| p.test.accuracy >= target)
                .map(|p| p.labelled as u32),
            fit_ms: upto.iter().map(|p| p.fit_s * 1e3).sum::<f64>() / upto.len().max(1) as f64,
            // Per round that asked within the budget (the point at the budget asks for the next
            // budget, or nothing).
            score_ms: {
                let asked: Vec<f64> = upto
                    .iter()
                    .filter(|p| p.queries < budget)
                    .map(|p| p.score_s * 1e3)
                    .collect();
                stats::summary(&asked).mean
            },
        }
    }
}

impl Kind for ActiveLearningConfig {
    const NAME: &'static str = "active_learning";
    const ROLE: Role = Role::Experiment;
    const SUMMARY: &'static str = SUMMARY;

    fn table_names(id: &str) -> Vec<String> {
        table_names(id)
    }

    /// The tables, from the inputs' schemas.
    fn outputs(
        &self,
        id: &str,
        inputs: &[InputTable],
    ) -> Result<Vec<TableDecl>, SchemaProblem> {
        check_inputs(inputs, &self.setup.features)?;
        self.check()?;
        let n = table_names(id);
        Ok(vec![
            decl(n[0].clone(), curves_fields()),
            decl(n[1].clone(), queries_fields()),
            decl(n[2].clone(), summary_fields()),
            decl(n[3].clone(), splits_fields()),
            decl(n[4].clone(), super::claims::fields()),
        ])
    }

    fn operator(&self) -> Result<Operator, String> {
        Ok(Operator::Table(Box::new(self.clone())))
    }
}

impl TableStage for ActiveLearningConfig {
    fn progress(&self) -> Option<(u64, &'static str)> {
        Some((self.loop_count() as u64, "loops"))
    }

    fn run(&self, input: &TableInput<'_>) -> Result<TableOutput, String> {
        let data = super::learn_input::candidates(input, &self.setup.features)?;
        let out = ActiveLearningConfig::run(self, &data, &input.schemas(), input.tick)?;
        Ok(TableOutput::one_each(out, format!("{} candidates", data.len())))
    }
}
