//! The columns of an experiment's tables: their fields, and the arrays of `<id>_curves`,
//! `<id>_queries`, `<id>_splits` and `<id>_claims` built from the finished loops.

use super::*;

/// The metrics summarised per cell: (column stem, how to read it off a loop's result).
pub(super) const SUMMARISED: [&str; 9] = [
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

pub(super) fn curves_fields() -> Vec<Field> {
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
    .into_iter()
    .chain(pair_fields())
    .collect()
}

/// Protocol C's three columns (source, target, start; null for A and B), in the order every
/// table of the experiment appends them.
pub(super) fn pair_fields() -> [Field; 3] {
    [
        Field::new("source", DataType::Utf8, true),
        Field::new("target", DataType::Utf8, true),
        Field::new("start", DataType::Utf8, true),
    ]
}

pub(super) fn queries_fields() -> Vec<Field> {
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
    .into_iter()
    .chain(pair_fields())
    .collect()
}

pub(super) fn summary_fields() -> Vec<Field> {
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
    v.extend(pair_fields());
    v.extend([
        o("reference_heldout_accuracy_mean".into()),
        Field::new("labels_to_reference_median", DataType::UInt32, true),
        o("labels_to_reference_mean".into()),
        o("labels_to_reference_ci_lo".into()),
        o("labels_to_reference_ci_hi".into()),
        o("reference_reached_frac".into()),
    ]);
    v
}

pub(super) fn splits_fields() -> Vec<Field> {
    vec![
        Field::new("rep", DataType::UInt32, false),
        Field::new("seed", DataType::UInt64, false),
        Field::new("candidate_id", DataType::UInt64, false),
        Field::new("role", DataType::Utf8, false),
        Field::new("train_order", DataType::UInt32, true),
    ]
}

pub(super) fn decl(name: String, fields: Vec<Field>) -> TableDecl {
    TableDecl {
        name,
        schema: Arc::new(Schema::new(fields)),
        by_session: false,
    }
}

impl ActiveLearningConfig {
    pub(super) fn curves(&self, done: &[Done]) -> Vec<ArrayRef> {
        let rows: Vec<(&Done, &Point)> = done
            .iter()
            .flat_map(|d| d.curve.iter().map(move |p| (d, p)))
            .collect();
        let batch_of = |d: &Done| match d.task.protocol {
            ProtocolName::A => self.protocol_a.batch,
            ProtocolName::B => self.protocol_b.batch,
            ProtocolName::C => self.protocol_c.batch,
        };
        let pair = self.pair_columns(&rows, |(d, _)| &d.task);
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
        .into_iter()
        .chain(pair)
        .collect()
    }

    /// Protocol C's columns (source, target, start) of `rows`, each of whose loop `task` gives.
    pub(super) fn pair_columns<R>(&self, rows: &[R], task: impl Fn(&R) -> &Task) -> [ArrayRef; 3] {
        let pairs = self.protocol_c.pair_list();
        let of = |r: &R| {
            task(r)
                .pair
                .and_then(|(p, start)| pairs.get(p as usize).map(|st| (st, start)))
        };
        [
            str_opt(rows, |r| of(r).map(|((s, _), _)| s.clone())),
            str_opt(rows, |r| of(r).map(|((_, t), _)| t.clone())),
            str_opt(rows, |r| of(r).map(|(_, start)| start.as_str().to_string())),
        ]
    }

    /// The paper's claims ([`super::claims`]) from protocol A's held-out results at each
    /// budget.
    pub(super) fn claims(&self, done: &[Done], splits: &[Split], data: &Candidates) -> Vec<ArrayRef> {
        // Each repetition's share of reachable held-out candidates, once.
        let positive: Vec<f64> = splits
            .iter()
            .map(|s| {
                let n = s.heldout.iter().filter(|&&i| data.y[i] == 1).count();
                n as f64 / s.heldout.len().max(1) as f64
            })
            .collect();
        let mut cells = crate::stages::claims::Cells::new();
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
                            crate::stages::claims::RepValues {
                                accuracy: m.accuracy,
                                rejected: m.rejected,
                                positive,
                            },
                        );
                }
            }
        }
        // Protocol C at its smallest budget: per (strategy, start, seed) the mean over the pairs.
        let mut adaptation = crate::stages::claims::Adaptation {
            budget: self.protocol_c.budgets.iter().copied().min().unwrap_or(0) as usize,
            ..Default::default()
        };
        let mut sums: BTreeMap<(StrategyName, &'static str, usize), (f64, usize)> =
            BTreeMap::new();
        for d in done.iter().filter(|d| d.task.protocol == ProtocolName::C) {
            let Some((_, start)) = d.task.pair else {
                continue;
            };
            let at = d
                .curve
                .iter()
                .rfind(|p| p.queries <= adaptation.budget && p.heldout.is_some());
            if let Some(m) = at.and_then(|p| p.heldout) {
                let e = sums
                    .entry((d.task.strategy, start.as_str(), d.task.rep))
                    .or_default();
                e.0 += m.accuracy;
                e.1 += 1;
            }
        }
        for ((s, start, rep), (sum, n)) in sums {
            adaptation
                .cells
                .entry((s, start))
                .or_default()
                .insert(rep, sum / n as f64);
        }
        crate::stages::claims::table(&cells, &self.strategies, &adaptation)
    }

    pub(super) fn queries(&self, done: &[Done], data: &Candidates) -> Vec<ArrayRef> {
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
        .into_iter()
        .chain(self.pair_columns(&rows, |(d, _)| &d.task))
        .collect()
    }

    pub(super) fn splits(&self, splits: &[Split], data: &Candidates) -> Vec<ArrayRef> {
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
}
