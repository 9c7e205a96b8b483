//! `kind: active_learning` — the paper's experiments (docs/design.md §7): pool-based active learning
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

mod adaptation;
mod columns;
mod summary;

pub use adaptation::{ProtocolC, StartName};

use columns::{curves_fields, decl, queries_fields, splits_fields, summary_fields};

use crate::table::cols::{bools, f64_opt, f64s, str_opt, strs, u32_opt, u32s, u64s};
use super::learn_input::{Candidates, LearnSetup, check_inputs, remote_loops};
use super::{LoopData, RemoteLoops};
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
    /// Adaptation to a new orchard configuration ([`adaptation`]).
    C,
}

impl ProtocolName {
    fn as_str(self) -> &'static str {
        match self {
            ProtocolName::A => "A",
            ProtocolName::B => "B",
            ProtocolName::C => "C",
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
    /// Protocol C (adaptation; needs a sessions table with a `config` column as an input).
    pub protocol_c: ProtocolC,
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
            protocol_c: ProtocolC::default(),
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

/// One loop to run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct Task {
    rep: usize,
    protocol: ProtocolName,
    strategy: StrategyName,
    init: usize,
    /// Protocol C: the (source, target) pair's place in [`ProtocolC::pair_list`], and the start.
    #[serde(default)]
    pair: Option<(u16, StartName)>,
}

/// Every repetition's splits: of all candidates (protocols A and B), and of each configuration's
/// candidates (protocol C), by (repetition, configuration).
struct Splits {
    all: Vec<Split>,
    of_config: BTreeMap<(usize, String), Split>,
}

/// One loop's result.
#[derive(Serialize, Deserialize)]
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
        if self.protocols.contains(&ProtocolName::C) {
            self.protocol_c.check(train).or_else(|m| bad("protocol_c", m))?;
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
        // Protocols A and C: one loop run to the largest budget, held out every few queries and
        // at each budget.
        let to_budgets = |budgets: &[u32], batch: u32, every: u32| {
            let budget = budgets.iter().copied().max().unwrap_or(0) as usize;
            let mut at: Vec<usize> = (0..=budget).step_by(every.max(1) as usize).collect();
            at.extend(budgets.iter().map(|&b| b as usize));
            Spec {
                query,
                batch: batch.max(1) as usize,
                budget,
                forest,
                seed,
                heldout_at: at,
            }
        };
        match t.protocol {
            ProtocolName::A => {
                let a = &self.protocol_a;
                to_budgets(&a.budgets, a.batch, a.heldout_every)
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
            ProtocolName::C => {
                let c = &self.protocol_c;
                to_budgets(&c.budgets, c.batch, c.heldout_every)
            }
        }
    }

    /// Repetition `rep`'s split of configuration `name`'s candidates (rows of the whole table),
    /// drawn as protocol A draws the whole table's.
    fn config_split(
        &self,
        y: &[u32],
        config: &[u32],
        configs: &[String],
        name: &str,
        rep: usize,
    ) -> Result<Split, String> {
        let rows = super::learn_input::rows_of(config, configs, name);
        if rows.is_empty() {
            return Err(format!(
                "protocol C: no candidate comes from a session of configuration `{name}` (the \
                 sessions table has {}); record it, or change `protocol_c`",
                if configs.is_empty() {
                    "no configuration".to_string()
                } else {
                    configs.join(", ")
                }
            ));
        }
        let truth: Vec<u32> = rows.iter().map(|&i| y[i]).collect();
        let cfg = SplitConfig {
            pool: Some(0),
            ..self.split_config()
        };
        let sp = protocol::draw(&truth, &cfg, self.setup.seed + rep as u64)
            .map_err(|e| format!("protocol C, configuration `{name}`: {e}"))?;
        let map = |v: Vec<usize>| v.into_iter().map(|i| rows[i]).collect::<Vec<_>>();
        Ok(Split {
            train: map(sp.train),
            test: map(sp.test),
            heldout: map(sp.heldout),
            rest: Vec::new(),
        })
    }

    /// The splits `tasks` need: of the whole table for protocols A and B, of each configuration
    /// a protocol C pair names.
    fn draw_splits(
        &self,
        y: &[u32],
        config: &[u32],
        configs: &[String],
        tasks: &[Task],
    ) -> Result<Splits, String> {
        let reps = self.setup.repetitions as usize;
        let all = if tasks.iter().any(|t| t.protocol != ProtocolName::C) {
            let mut v = Vec::with_capacity(reps);
            for r in 0..reps {
                v.push(self.split(y, r)?);
            }
            v
        } else {
            Vec::new()
        };
        let pairs = self.protocol_c.pair_list();
        let mut of_config = BTreeMap::new();
        for t in tasks {
            if let Some((p, _)) = t.pair {
                let (src, dst) = &pairs[p as usize];
                for name in [src, dst] {
                    if let std::collections::btree_map::Entry::Vacant(e) =
                        of_config.entry((t.rep, name.clone()))
                    {
                        e.insert(self.config_split(y, config, configs, name, t.rep)?);
                    }
                }
            }
        }
        Ok(Splits { all, of_config })
    }

    /// What loop `t` starts from, queries and is measured on.
    fn task_sets<'a>(&self, t: &Task, sp: &'a Splits) -> Result<Sets<'a>, String> {
        let missing = || format!("no split drawn for loop {t:?}");
        match t.protocol {
            ProtocolName::A | ProtocolName::B => {
                let s = sp.all.get(t.rep).ok_or_else(missing)?;
                Ok(if t.protocol == ProtocolName::A {
                    Sets {
                        initial: &s.train[..t.init],
                        pool: &s.train[t.init..],
                        test: &s.test,
                        heldout: &s.heldout,
                    }
                } else {
                    Sets {
                        initial: &s.train,
                        pool: &s.rest,
                        test: &s.test,
                        heldout: &s.heldout,
                    }
                })
            }
            ProtocolName::C => {
                let (p, start) = t.pair.ok_or_else(missing)?;
                let pairs = self.protocol_c.pair_list();
                let (src, dst) = pairs.get(p as usize).ok_or_else(missing)?;
                let get = |n: &String| sp.of_config.get(&(t.rep, n.clone())).ok_or_else(missing);
                let (s, d) = (get(src)?, get(dst)?);
                Ok(match start {
                    StartName::Warm => Sets {
                        initial: &s.train,
                        pool: &d.train,
                        test: &d.test,
                        heldout: &d.heldout,
                    },
                    StartName::Cold => Sets {
                        initial: &d.train[..t.init],
                        pool: &d.train[t.init..],
                        test: &d.test,
                        heldout: &d.heldout,
                    },
                })
            }
        }
    }

    /// Protocol C's references: per (repetition, target), the held-out accuracy of a forest fit
    /// on all of the target's train rows.
    fn references(
        &self,
        data: &Candidates,
        sp: &Splits,
    ) -> Result<BTreeMap<(usize, String), f64>, String> {
        let targets: Vec<String> = {
            let mut v: Vec<String> = self
                .protocol_c
                .pair_list()
                .into_iter()
                .map(|(_, t)| t)
                .collect();
            v.sort();
            v.dedup();
            v
        };
        let keys: Vec<(usize, String)> = sp
            .of_config
            .keys()
            .filter(|(_, n)| targets.contains(n))
            .cloned()
            .collect();
        let accs: Vec<f64> = keys
            .par_iter()
            .map(|k| {
                let s = &sp.of_config[k];
                let sets = Sets {
                    initial: &s.train,
                    pool: &[],
                    test: &s.test,
                    heldout: &s.heldout,
                };
                let spec = Spec {
                    query: Query::Single(crate::learn::strategy::Strategy::Random),
                    batch: 1,
                    budget: 0,
                    forest: ForestConfig {
                        n_trees: self.setup.trees as usize,
                        ..ForestConfig::default()
                    },
                    seed: self.setup.seed + k.0 as u64,
                    heldout_at: vec![0],
                };
                let mut oracle = Oracle::new(&data.y);
                let out = pool::run(&data.x, data.d, &mut oracle, sets, &spec)
                    .map_err(|e| e.to_string())?;
                out.curve
                    .first()
                    .and_then(|p| p.heldout)
                    .map(|m| m.accuracy)
                    .ok_or_else(|| "the reference forest was not evaluated".to_string())
            })
            .collect::<Result<_, String>>()?;
        Ok(keys.into_iter().zip(accs).collect())
    }

    /// Repetition `rep`'s split of the labelled rows.
    fn split(&self, y: &[u32], rep: usize) -> Result<Split, String> {
        protocol::draw(y, &self.split_config(), self.setup.seed + rep as u64)
            .map_err(|e| e.to_string())
    }

    /// Run loop `t` on the rows `x` (`d` features each) with labels `y`, on the sets of `sp`.
    fn run_task(
        &self,
        x: &[f64],
        d: usize,
        y: &[u32],
        sp: &Splits,
        t: &Task,
    ) -> Result<Done, String> {
        let sets = self.task_sets(t, sp)?;
        let spec = self.spec(t, self.setup.seed + t.rep as u64);
        let mut oracle = Oracle::new(y);
        let out = pool::run(x, d, &mut oracle, sets, &spec).map_err(|e| e.to_string())?;
        Ok(Done {
            task: *t,
            curve: out.curve,
            asked: out.asked,
        })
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
                                    pair: None,
                                });
                            }
                        }
                        ProtocolName::B => v.push(Task {
                            rep,
                            protocol,
                            strategy,
                            init: self.train_size(),
                            pair: None,
                        }),
                        ProtocolName::C => {
                            let pairs = self.protocol_c.pair_list().len();
                            for p in 0..pairs {
                                for &start in &self.protocol_c.starts {
                                    v.push(Task {
                                        rep,
                                        protocol,
                                        strategy,
                                        init: match start {
                                            StartName::Warm => self.train_size(),
                                            StartName::Cold => {
                                                self.protocol_c.cold_initial as usize
                                            }
                                        },
                                        pair: Some((p as u16, start)),
                                    });
                                }
                            }
                        }
                    }
                }
            }
        }
        // Protocol B's loops are the long ones: start them first so the pool stays busy.
        v.sort_by_key(|t| std::cmp::Reverse(t.protocol));
        v
    }

    /// Run every loop on `data` and build the tables in the order of [`Self::outputs`]. The
    /// loops run here (rayon), or on `remote`'s executors when given: each is deterministic, so
    /// the tables are the same either way.
    pub fn run(
        &self,
        data: &Candidates,
        schemas: &[SchemaRef],
        on_loop_done: &(dyn Fn() + Sync),
        remote: Option<&dyn RemoteLoops>,
    ) -> Result<Vec<RecordBatch>, String> {
        let tasks = self.tasks();
        let sp = self.draw_splits(&data.y, &data.config, &data.configs, &tasks)?;
        let splits = &sp.all;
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
        let references = self.references(data, &sp)?;
        let done: Vec<Done> = match remote {
            None => tasks
                .par_iter()
                .map(|t| {
                    let d = self.run_task(&data.x, data.d, &data.y, &sp, t)?;
                    on_loop_done();
                    Ok(d)
                })
                .collect::<Result<_, String>>()?,
            Some(remote) => {
                let done: Vec<Done> =
                    remote_loops(remote, data, tasks.len(), on_loop_done, "loop")?;
                for (d, t) in done.iter().zip(&tasks) {
                    if d.task != *t {
                        return Err(format!(
                            "the cluster returned loop {:?} in the place of {t:?}",
                            d.task
                        ));
                    }
                }
                done
            }
        };
        let batch = |schema: &SchemaRef, cols: Vec<ArrayRef>| {
            RecordBatch::try_new(schema.clone(), cols).map_err(|e| e.to_string())
        };
        let [c, q, s, sp_schema, cl] = schemas else {
            return Err("active_learning declares five tables".into());
        };
        Ok(vec![
            batch(c, self.curves(&done))?,
            batch(q, self.queries(&done, data))?,
            batch(s, self.summary(&done, &references))?,
            batch(sp_schema, self.splits(splits, data))?,
            batch(cl, self.claims(&done, splits, data))?,
        ])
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
        let names = check_inputs(inputs, &self.setup.features)?;
        self.check()?;
        if self.protocols.contains(&ProtocolName::C) && names.sessions.is_none() {
            return Err(SchemaProblem {
                field: Some("inputs"),
                message: "protocol C needs the sessions table of the frames' source (with its \
                          `config` column) as a third input, e.g. `inputs: [features, labels, \
                          frames_sessions]`"
                    .into(),
            });
        }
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
        let out = ActiveLearningConfig::run(self, &data, &input.schemas(), input.tick, input.remote)?;
        let place = if input.remote.is_some() {
            ", its loops on the cluster"
        } else {
            ""
        };
        Ok(TableOutput::one_each(out, format!("{} candidates{place}", data.len())))
    }

    /// Loop `index` of [`ActiveLearningConfig::run`]'s loops (the same order), its [`Done`] as
    /// CBOR.
    fn run_loop(&self, data: &LoopData, index: usize) -> Result<Vec<u8>, String> {
        let tasks = self.tasks();
        let t = tasks.get(index).ok_or_else(|| {
            format!("the experiment has {} loops, not {}", tasks.len(), index + 1)
        })?;
        let sp = if t.protocol == ProtocolName::C {
            self.draw_splits(&data.y, &data.config, &data.configs, std::slice::from_ref(t))?
        } else {
            // Only this loop's repetition is drawn; it sits at its place.
            let mut all = vec![Split::default(); t.rep];
            all.push(self.split(&data.y, t.rep)?);
            Splits {
                all,
                of_config: BTreeMap::new(),
            }
        };
        let done = self.run_task(&data.x, data.d, &data.y, &sp, t)?;
        let mut out = Vec::new();
        ciborium::into_writer(&done, &mut out).map_err(|e| e.to_string())?;
        Ok(out)
    }
}
