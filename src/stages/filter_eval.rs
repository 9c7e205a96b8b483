//! `kind: filter_eval` — the classifier as a filter in front of the IK check (docs/design.md §7; paper:
//! 38 % of candidates filtered before IK).
//!
//! Per repetition it trains the paper's model (entropy sampling, initial 50, 100 queries, on the
//! protocol-A split of that seed) and applies it to the held-out candidates: a candidate is
//! rejected (never sent to IK) when p_reachable < threshold. It reports the share rejected, the
//! reachable fruit lost (1 − recall), and the IK calls and time saved per frame from measured
//! costs: both oracles are timed on a sample of candidates (reachable and unreachable apart, since
//! the numeric oracle's search is far slower when it fails; only the IK call is counted, not the
//! corridor check a rejected candidate also skips), the classifier on one thread in frame-sized
//! batches, as a filter in front of IK would run it. The threshold that keeps recall ≥ `recall_target` is chosen on each
//! repetition's test set and evaluated on its held-out set, so the figure is not fitted to the
//! rows it is scored on.
//!
//! Tables: `<id>` (one row per oracle and rule: the default threshold and the recall-target
//! one; with the IK time saved net of scoring, and the break-even IK cost per candidate above
//! which the filter saves time, the classifier's cost over the rejected share), `<id>_sweep`
//! (thresholds 0.00 … 1.00: rejected share, recall, calls and milliseconds saved per frame). The first repetition's model is written to `<run>/_models/<id>.json` for
//! the `filter` stage.

use super::{Kind, Operator, Role, StageContext, TableInput, TableOutput, TableStage};
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use datafusion::arrow::array::{ArrayRef, RecordBatch};
use datafusion::arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::active_learning::StrategyName;
use crate::table::cols::{f64_opt, strs, u32s};
use super::label::{Collision, DEFAULT_URDF, LabelOracle, OracleKind};
use super::learn_input::{Candidates, LearnSetup, check_inputs, remote_loops};
use super::{InputTable, LoopData, RemoteLoops, SchemaProblem, TableDecl};
use crate::arm::margin::MarginConfig;
use crate::arm::numeric::NumericConfig;
use crate::learn::forest::{Forest, ForestConfig};
use crate::learn::pool::{self, Oracle, Sets, Spec};
use crate::learn::protocol::{self, SplitConfig};
use crate::learn::stats;

/// One line for `reachflow stages`.
pub const SUMMARY: &str = "Trains the paper's filter model (entropy, initial 50, 100 queries) per \
repetition and applies it to held-out candidates before IK: share rejected, reachable fruit \
lost, IK calls and time saved per frame with measured oracle (analytic and numeric) and \
classifier costs, and the threshold that keeps recall ≥ 99 % (chosen on the test set). Tables \
<id> and <id>_sweep; the first model goes to <run>/_models/<id>.json. Inputs: a featurize table \
and a label table.";

/// Config of a `filter_eval` experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct FilterEvalConfig {
    /// The repetitions, their splits, the learner and its features.
    #[serde(flatten)]
    pub setup: LearnSetup,
    /// How the model's training labels were chosen.
    pub strategy: StrategyName,
    /// Initial labelled size.
    #[schemars(range(min = 2))]
    pub initial: u32,
    /// Queries after the initial set.
    pub queries: u32,
    /// Queries per round.
    #[schemars(range(min = 1))]
    pub batch: u32,
    /// The default rule rejects candidates with p_reachable below this.
    #[schemars(range(min = 0.0, max = 1.0))]
    pub threshold: f64,
    /// The recall the second rule must keep.
    #[schemars(range(min = 0.0, max = 1.0))]
    pub recall_target: f64,
    /// The arm whose oracles are timed, relative to the working directory.
    pub urdf: String,
    /// The numeric oracle's settings.
    pub numeric: NumericConfig,
    /// The collision rule of the timed oracles; give the label stage's (`margin`, the
    /// default, or `corridor`, whose corridor check is not timed).
    pub collision: Collision,
    /// The margins of `collision: margin`; give the label stage's.
    pub margin: MarginConfig,
    /// How many held-out candidates each oracle is timed on (each call three times; the median
    /// counts).
    #[schemars(range(min = 1))]
    pub cost_sample: u32,
}

impl Default for FilterEvalConfig {
    fn default() -> Self {
        FilterEvalConfig {
            setup: LearnSetup::default(),
            strategy: StrategyName::Entropy,
            initial: 50,
            queries: 100,
            batch: 1,
            threshold: 0.5,
            recall_target: 0.99,
            urdf: DEFAULT_URDF.to_string(),
            numeric: NumericConfig::default(),
            collision: Collision::Margin,
            margin: MarginConfig::default(),
            cost_sample: 500,
        }
    }
}

/// The thresholds of the sweep: 0.00, 0.01, …, 1.00.
fn grid() -> Vec<f64> {
    (0..=100).map(|i| i as f64 / 100.0).collect()
}

/// The tables an evaluation with `id` writes, by what they hold (in declaration order); the
/// report finds them here.
#[derive(Debug, Clone, PartialEq)]
pub struct Tables {
    /// `<id>`: per oracle and rule, the filter's costs and savings.
    pub costs: String,
    /// `<id>_sweep`: per threshold, rejected share, recall, calls and time saved.
    pub sweep: String,
}

impl Tables {
    /// The tables of evaluation `id`.
    pub fn of(id: &str) -> Self {
        Tables {
            costs: id.to_string(),
            sweep: format!("{id}_sweep"),
        }
    }
}

/// The names of the tables of evaluation `id`, in declaration order.
pub fn table_names(id: &str) -> Vec<String> {
    let t = Tables::of(id);
    vec![t.costs, t.sweep]
}

fn summary_fields() -> Vec<Field> {
    let o = |n: &str| Field::new(n, DataType::Float64, true);
    vec![
        Field::new("oracle", DataType::Utf8, false),
        Field::new("rule", DataType::Utf8, false),
        Field::new("n_seeds", DataType::UInt32, false),
        o("threshold_mean"),
        o("threshold_ci_lo"),
        o("threshold_ci_hi"),
        o("rejected_frac_mean"),
        o("rejected_frac_ci_lo"),
        o("rejected_frac_ci_hi"),
        o("recall_mean"),
        o("recall_ci_lo"),
        o("recall_ci_hi"),
        o("reachable_lost_frac_mean"),
        o("candidates_per_frame"),
        o("ik_calls_saved_per_frame"),
        o("oracle_us_reachable"),
        o("oracle_us_unreachable"),
        o("classifier_us_per_candidate"),
        o("ik_ms_per_frame_unfiltered"),
        o("ik_ms_saved_per_frame"),
        o("net_ms_saved_per_frame"),
        o("break_even_us_per_candidate"),
    ]
}

fn sweep_fields() -> Vec<Field> {
    let f = |n: &str| Field::new(n, DataType::Float64, true);
    vec![
        f("threshold"),
        f("rejected_frac"),
        f("recall"),
        f("reachable_lost_frac"),
        f("ik_calls_saved_per_frame"),
        f("analytic_ms_saved_per_frame"),
        f("numeric_ms_saved_per_frame"),
    ]
}

/// What one repetition's filter does on its held-out set at a threshold.
#[derive(Debug, Clone, Copy, Default)]
struct Effect {
    rejected: f64,
    recall: f64,
    /// Shares of all held-out candidates rejected while reachable / unreachable.
    rejected_pos: f64,
    rejected_neg: f64,
}

fn effect(p: &[f64], y: &[u32], t: f64) -> Effect {
    let n = p.len().max(1) as f64;
    let pos = y.iter().filter(|&&c| c == 1).count();
    let (mut rp, mut rn) = (0usize, 0usize);
    for (&pi, &yi) in p.iter().zip(y) {
        if pi < t {
            if yi == 1 {
                rp += 1;
            } else {
                rn += 1;
            }
        }
    }
    Effect {
        rejected: (rp + rn) as f64 / n,
        recall: if pos == 0 {
            f64::NAN
        } else {
            (pos - rp) as f64 / pos as f64
        },
        rejected_pos: rp as f64 / n,
        rejected_neg: rn as f64 / n,
    }
}

/// One repetition's outcome.
#[derive(Serialize, Deserialize)]
struct Rep {
    model: Forest,
    /// The held-out rows (indices into the candidates).
    heldout: Vec<usize>,
    heldout_p: Vec<f64>,
    heldout_y: Vec<u32>,
    recall_threshold: f64,
}

/// Measured mean costs of one oracle, microseconds.
#[derive(Debug, Clone, Copy)]
struct Cost {
    reachable_us: f64,
    unreachable_us: f64,
}

impl FilterEvalConfig {
    /// Train, evaluate, time; write the first model to `model_path`.
    pub fn run(
        &self,
        data: &Candidates,
        schemas: &[SchemaRef],
        model_path: &Path,
        on_rep_done: &(dyn Fn() + Sync),
        remote: Option<&dyn RemoteLoops>,
    ) -> Result<Vec<RecordBatch>, String> {
        let reps: Vec<Rep> = match remote {
            None => (0..self.setup.repetitions as usize)
                .into_par_iter()
                .map(|r| {
                    let rep = self.rep(&data.x, data.d, &data.y, r)?;
                    on_rep_done();
                    Ok(rep)
                })
                .collect::<Result<_, String>>()?,
            Some(remote) => remote_loops(
                remote,
                data,
                self.setup.repetitions as usize,
                on_rep_done,
                "repetition",
            )?,
        };
        let first = reps.first().ok_or("no repetition ran")?;
        if let Some(dir) = model_path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        }
        first.model.save(model_path).map_err(|e| e.to_string())?;
        // Costs, measured after the training so the two cores are free.
        let sample: Vec<usize> = first
            .heldout
            .iter()
            .copied()
            .take(self.cost_sample as usize)
            .collect();
        let analytic = self.cost(OracleKind::Analytic, data, &sample)?;
        let numeric = self.cost(OracleKind::Numeric, data, &sample)?;
        let per_frame = data.len() as f64 / data.frames.max(1) as f64;
        let classifier_us = classifier_cost(&first.model, data, &first.heldout, per_frame)?;
        let [summary_schema, sweep_schema] = schemas else {
            return Err("filter_eval declares two tables".into());
        };
        let summary = self.summary(&reps, per_frame, classifier_us, analytic, numeric);
        let sweep = sweep(&reps, per_frame, analytic, numeric);
        Ok(vec![
            RecordBatch::try_new(summary_schema.clone(), summary).map_err(|e| e.to_string())?,
            RecordBatch::try_new(sweep_schema.clone(), sweep).map_err(|e| e.to_string())?,
        ])
    }

    /// Repetition `r` on the rows `x` (`d` features each) with labels `y`: train, choose the
    /// recall threshold on test, score held-out.
    fn rep(&self, x: &[f64], d: usize, y: &[u32], r: usize) -> Result<Rep, String> {
        let split_cfg = SplitConfig {
            labelled: self.setup.labelled as usize,
            test_fraction: self.setup.test_fraction,
            heldout: self.setup.heldout as usize,
            pool: Some(0),
        };
        let seed = self.setup.seed + r as u64;
        let s = protocol::draw(y, &split_cfg, seed).map_err(|e| e.to_string())?;
        let k = self.initial as usize;
        let spec = Spec {
            query: self.strategy.query(&self.setup.committee),
            batch: self.batch.max(1) as usize,
            budget: self.queries as usize,
            forest: ForestConfig {
                n_trees: self.setup.trees as usize,
                ..ForestConfig::default()
            },
            seed,
            heldout_at: Vec::new(),
        };
        let sets = Sets {
            initial: &s.train[..k],
            pool: &s.train[k..],
            test: &s.test,
            heldout: &[],
        };
        let out = pool::run(x, d, &mut Oracle::new(y), sets, &spec)
            .map_err(|e| e.to_string())?;
        let p1 = |rows: &[usize]| -> Result<Vec<f64>, String> {
            let proba = out
                .model
                .predict_proba(&pool::gather(x, d, rows))
                .map_err(|e| e.to_string())?;
            Ok(pool::p_one(&proba, 2))
        };
        let test_p = p1(&s.test)?;
        let test_y: Vec<u32> = s.test.iter().map(|&i| y[i]).collect();
        // The largest grid threshold whose test recall still meets the target.
        let recall_threshold = grid()
            .into_iter()
            .filter(|&t| {
                // A test set without a reachable candidate certifies nothing: no
                // threshold above 0 (keep everything) is chosen then.
                let r = effect(&test_p, &test_y, t).recall;
                !r.is_nan() && r >= self.recall_target
            })
            .fold(0.0, f64::max);
        let heldout_p = p1(&s.heldout)?;
        let heldout_y = s.heldout.iter().map(|&i| y[i]).collect();
        Ok(Rep {
            model: out.model,
            heldout: s.heldout,
            heldout_p,
            heldout_y,
            recall_threshold,
        })
    }

    fn cost(&self, kind: OracleKind, data: &Candidates, rows: &[usize]) -> Result<Cost, String> {
        let oracle = LabelOracle::load(
            &self.urdf,
            kind,
            &self.numeric,
            self.collision,
            &self.margin,
        )?;
        // Grouped by the label (what the filter decides on), not by the IK verdict: a candidate
        // blocked by fruit still costs a successful IK call.
        let (mut sum, mut n) = ([0.0f64; 2], [0usize; 2]);
        for &i in rows {
            let target = data.p_arm[i];
            if !target.iter().all(|v| v.is_finite()) {
                continue;
            }
            // The median of three calls: one preempted call (the machine is shared) does not
            // count, and the fastest of a warm back-to-back series would flatter the oracle.
            let mut t: Vec<u64> = (0..3).map(|_| oracle.solve_timed(target).1).collect();
            t.sort_unstable();
            let ns = t[1];
            let c = data.y[i] as usize;
            sum[c] += ns as f64 / 1e3;
            n[c] += 1;
        }
        let avg = |s: f64, k: usize| if k == 0 { f64::NAN } else { s / k as f64 };
        Ok(Cost {
            reachable_us: avg(sum[1], n[1]),
            unreachable_us: avg(sum[0], n[0]),
        })
    }

    fn summary(
        &self,
        reps: &[Rep],
        per_frame: f64,
        classifier_us: f64,
        analytic: Cost,
        numeric: Cost,
    ) -> Vec<ArrayRef> {
        struct Row {
            oracle: &'static str,
            rule: String,
            thr: stats::Summary,
            rejected: stats::Summary,
            recall: stats::Summary,
            cost: Cost,
            saved_calls: f64,
            saved_ms: f64,
            unfiltered_ms: f64,
        }
        let mut rows = Vec::new();
        type Rule<'r> = (String, Box<dyn Fn(&Rep) -> f64 + 'r>);
        let rules: [Rule; 2] = [
            (
                format!("p < {}", self.threshold),
                Box::new(|_| self.threshold),
            ),
            (
                format!("recall ≥ {} on test", self.recall_target),
                Box::new(|r| r.recall_threshold),
            ),
        ];
        for (oracle, cost) in [("analytic", analytic), ("numeric", numeric)] {
            for (rule, thr) in &rules {
                let eff: Vec<(f64, Effect)> = reps
                    .iter()
                    .map(|r| {
                        let t = thr(r);
                        (t, effect(&r.heldout_p, &r.heldout_y, t))
                    })
                    .collect();
                let mean = |f: fn(&Effect) -> f64| {
                    stats::summary(&eff.iter().map(|(_, e)| f(e)).collect::<Vec<_>>()).mean
                };
                let pos_share = stats::summary(
                    &reps
                        .iter()
                        .map(|r| {
                            r.heldout_y.iter().filter(|&&c| c == 1).count() as f64
                                / r.heldout_y.len().max(1) as f64
                        })
                        .collect::<Vec<_>>(),
                )
                .mean;
                let saved_us = per_frame
                    * (mean(|e| e.rejected_pos) * cost.reachable_us
                        + mean(|e| e.rejected_neg) * cost.unreachable_us);
                let unfiltered_us = per_frame
                    * (pos_share * cost.reachable_us + (1.0 - pos_share) * cost.unreachable_us);
                rows.push(Row {
                    oracle,
                    rule: rule.clone(),
                    thr: stats::summary(&eff.iter().map(|(t, _)| *t).collect::<Vec<_>>()),
                    rejected: stats::summary(
                        &eff.iter().map(|(_, e)| e.rejected).collect::<Vec<_>>(),
                    ),
                    recall: stats::summary(&eff.iter().map(|(_, e)| e.recall).collect::<Vec<_>>()),
                    cost,
                    saved_calls: per_frame * mean(|e| e.rejected),
                    saved_ms: saved_us / 1e3,
                    unfiltered_ms: unfiltered_us / 1e3,
                });
            }
        }
        let n = reps.len() as u32;
        vec![
            strs(&rows, |r| r.oracle),
            strs(&rows, |r| r.rule.as_str()),
            u32s(&rows, |_| n),
            f64_opt(&rows, |r| Some(r.thr.mean)),
            f64_opt(&rows, |r| Some(r.thr.ci_lo)),
            f64_opt(&rows, |r| Some(r.thr.ci_hi)),
            f64_opt(&rows, |r| Some(r.rejected.mean)),
            f64_opt(&rows, |r| Some(r.rejected.ci_lo)),
            f64_opt(&rows, |r| Some(r.rejected.ci_hi)),
            f64_opt(&rows, |r| Some(r.recall.mean)),
            f64_opt(&rows, |r| Some(r.recall.ci_lo)),
            f64_opt(&rows, |r| Some(r.recall.ci_hi)),
            f64_opt(&rows, |r| Some(1.0 - r.recall.mean)),
            f64_opt(&rows, |_| Some(per_frame)),
            f64_opt(&rows, |r| Some(r.saved_calls)),
            f64_opt(&rows, |r| Some(r.cost.reachable_us)),
            f64_opt(&rows, |r| Some(r.cost.unreachable_us)),
            f64_opt(&rows, |_| Some(classifier_us)),
            f64_opt(&rows, |r| Some(r.unfiltered_ms)),
            f64_opt(&rows, |r| Some(r.saved_ms)),
            f64_opt(&rows, |r| {
                Some(r.saved_ms - per_frame * classifier_us / 1e3)
            }),
            // The filter pays when a candidate's IK costs more than this: scoring every
            // candidate against the IK calls of the rejected share.
            f64_opt(&rows, |r| {
                (r.rejected.mean > 0.0).then(|| classifier_us / r.rejected.mean)
            }),
        ]
    }
}

/// The classifier's cost per candidate on one thread, as a filter pays it: `rows` scored in
/// frame-sized batches (`per_frame` candidates, rounded), the best of five passes.
fn classifier_cost(
    model: &Forest,
    data: &Candidates,
    rows: &[usize],
    per_frame: f64,
) -> Result<f64, String> {
    let batch = (per_frame.round() as usize).max(1);
    let batches: Vec<Vec<f64>> = rows
        .chunks(batch)
        .map(|c| pool::gather(&data.x, data.d, c))
        .collect();
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| e.to_string())?;
    // The whole timing runs on the one thread: entering a pool for each batch would time the
    // hand-over between threads (tens of µs on a VM), not the scoring.
    let best = one.install(|| {
        let mut best = f64::INFINITY;
        for _ in 0..5 {
            let t0 = Instant::now();
            for x in &batches {
                model.predict_proba(x).map_err(|e| e.to_string())?;
            }
            best = best.min(t0.elapsed().as_secs_f64());
        }
        Ok::<_, String>(best)
    })?;
    Ok(best * 1e6 / rows.len().max(1) as f64)
}

fn sweep(reps: &[Rep], per_frame: f64, analytic: Cost, numeric: Cost) -> Vec<ArrayRef> {
    let rows: Vec<(f64, Effect)> = grid()
        .into_iter()
        .map(|t| {
            let es: Vec<Effect> = reps
                .iter()
                .map(|r| effect(&r.heldout_p, &r.heldout_y, t))
                .collect();
            let m =
                |f: fn(&Effect) -> f64| stats::summary(&es.iter().map(f).collect::<Vec<_>>()).mean;
            (
                t,
                Effect {
                    rejected: m(|e| e.rejected),
                    recall: m(|e| e.recall),
                    rejected_pos: m(|e| e.rejected_pos),
                    rejected_neg: m(|e| e.rejected_neg),
                },
            )
        })
        .collect();
    let ms = |e: &Effect, c: Cost| {
        per_frame * (e.rejected_pos * c.reachable_us + e.rejected_neg * c.unreachable_us) / 1e3
    };
    vec![
        f64_opt(&rows, |r| Some(r.0)),
        f64_opt(&rows, |r| Some(r.1.rejected)),
        f64_opt(&rows, |r| Some(r.1.recall)),
        f64_opt(&rows, |r| Some(1.0 - r.1.recall)),
        f64_opt(&rows, |r| Some(per_frame * r.1.rejected)),
        f64_opt(&rows, |r| Some(ms(&r.1, analytic))),
        f64_opt(&rows, |r| Some(ms(&r.1, numeric))),
    ]
}

impl Kind for FilterEvalConfig {
    const NAME: &'static str = "filter_eval";
    const ROLE: Role = Role::Experiment;
    const SUMMARY: &'static str = SUMMARY;

    fn table_names(id: &str) -> Vec<String> {
        table_names(id)
    }

    /// The tables, from the inputs' schemas; the URDF is checked here.
    fn outputs(
        &self,
        id: &str,
        inputs: &[InputTable],
    ) -> Result<Vec<TableDecl>, SchemaProblem> {
        check_inputs(inputs, &self.setup.features)?;
        let train =
            self.setup.labelled as usize - (self.setup.labelled as f64 * self.setup.test_fraction).round() as usize;
        if (self.initial + self.queries) as usize > train {
            return Err(SchemaProblem {
                field: Some("queries"),
                message: format!(
                    "initial {} + queries {} exceeds the {train} train candidates",
                    self.initial, self.queries
                ),
            });
        }
        for kind in [OracleKind::Analytic, OracleKind::Numeric] {
            LabelOracle::load(
                &self.urdf,
                kind,
                &self.numeric,
                self.collision,
                &self.margin,
            )
            .map_err(|message| SchemaProblem {
                field: Some("urdf"),
                message,
            })?;
        }
        let names = table_names(id);
        let d = |name: &String, fields| TableDecl {
            name: name.clone(),
            schema: Arc::new(Schema::new(fields)),
            by_session: false,
        };
        Ok(vec![
            d(&names[0], summary_fields()),
            d(&names[1], sweep_fields()),
        ])
    }

    fn hashed_files(&self) -> Vec<(&'static str, &str)> {
        vec![("urdf_blake3", &self.urdf)]
    }

    fn operator(&self) -> Result<Operator, String> {
        Ok(Operator::Table(Box::new(self.clone())))
    }
}

impl TableStage for FilterEvalConfig {
    fn progress(&self) -> Option<(u64, &'static str)> {
        Some((u64::from(self.setup.repetitions), "repetitions"))
    }

    fn side_files(&self, ctx: &StageContext) -> Vec<std::path::PathBuf> {
        vec![model_path(ctx)]
    }

    fn run(&self, input: &TableInput<'_>) -> Result<TableOutput, String> {
        let data = super::learn_input::candidates(input, &self.setup.features)?;
        let model = model_path(input.ctx);
        let out = FilterEvalConfig::run(
            self,
            &data,
            &input.schemas(),
            &model,
            input.tick,
            input.remote,
        )?;
        let place = if input.remote.is_some() {
            ", its repetitions on the cluster"
        } else {
            ""
        };
        Ok(TableOutput::one_each(
            out,
            format!("model written to {}{place}", model.display()),
        ))
    }

    /// Repetition `index` of [`FilterEvalConfig::run`], its outcome as CBOR.
    fn run_loop(&self, data: &LoopData, index: usize) -> Result<Vec<u8>, String> {
        if index >= self.setup.repetitions as usize {
            return Err(format!(
                "the experiment has {} repetitions, not {}",
                self.setup.repetitions,
                index + 1
            ));
        }
        let rep = self.rep(&data.x, data.d, &data.y, index)?;
        let mut out = Vec::new();
        ciborium::into_writer(&rep, &mut out).map_err(|e| e.to_string())?;
        Ok(out)
    }
}

/// Where the experiment saves its model: `<run>/_models/<id>.json`.
pub fn model_path(ctx: &StageContext) -> std::path::PathBuf {
    ctx.run_dir.join("_models").join(format!("{}.json", ctx.id))
}
