//! `<id>_summary`: per cell (protocol, strategy, initial size, budget; for protocol C also the
//! (source, target) pair and the start) the mean, spread and 95 % interval of every metric over
//! the paired repetitions, labels to the target accuracy (protocol C: target labels to the
//! reference), and the paired tests against random with Holm's correction.

use super::*;

impl ActiveLearningConfig {
    /// The per-cell statistics. A cell is (protocol, strategy, initial size, budget); within it
    /// every repetition contributes the curve point at the budget (or its last point, if the pool
    /// ran dry first — `queries_mean` then falls short of the budget).
    pub(super) fn summary(
        &self,
        done: &[Done],
        references: &BTreeMap<(usize, String), f64>,
    ) -> Vec<ArrayRef> {
        // (protocol, pair and start, init, budget, strategy order)
        type Cell = (ProtocolName, Option<(u16, StartName)>, usize, usize);
        type Key = (Cell, u8);
        let pairs = self.protocol_c.pair_list();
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
                ProtocolName::C => self
                    .protocol_c
                    .budgets
                    .iter()
                    .map(|&b| b as usize)
                    .collect(),
            };
            // Protocol C: the reference to reach, and the labels the start did not take on the
            // target (a warm start's source train set).
            let reference = t.pair.and_then(|(p, start)| {
                let target = &pairs.get(p as usize)?.1;
                let acc = references.get(&(t.rep, target.clone()))?;
                let offset = match start {
                    StartName::Warm => t.init,
                    StartName::Cold => 0,
                };
                Some(Reference {
                    accuracy: *acc,
                    threshold: acc - self.protocol_c.within_points / 100.0,
                    offset,
                })
            });
            let order = self
                .strategies
                .iter()
                .position(|s| *s == t.strategy)
                .unwrap_or(0) as u8;
            for b in budgets {
                let v = CellValues::of(&d.curve, b, self.target_accuracy, reference);
                cells
                    .entry(((t.protocol, t.pair, t.init, b), order))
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
        let random: BTreeMap<Cell, Vec<(usize, CellValues)>> = rows
            .iter()
            .filter(|r| r.strategy == StrategyName::Random)
            .map(|r| (r.key.0, r.vals.clone()))
            .collect();
        for r in rows.iter_mut() {
            if r.strategy == StrategyName::Random {
                continue;
            }
            let Some(base) = random.get(&r.key.0) else {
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
        for proto in [ProtocolName::A, ProtocolName::B, ProtocolName::C] {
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
                        rows[i].key.0.0 == proto
                            && if heldout { rows[i].p_h } else { rows[i].p }.is_some()
                    })
                    .collect();
                // One representative per distinct hypothesis.
                let mut reps: Vec<usize> = Vec::new();
                let mut of: Vec<usize> = Vec::with_capacity(idx.len());
                for &i in &idx {
                    let same = reps.iter().position(|&j| {
                        rows[j].key.0 == rows[i].key.0 && value(&rows[j]) == value(&rows[i])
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
            strs(&rows, |r| r.key.0.0.as_str()),
            strs(&rows, |r| r.strategy.query(&self.setup.committee).name()),
            u32s(&rows, |r| r.key.0.2 as u32),
            u32s(&rows, |r| r.key.0.3 as u32),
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
        // Protocol C: the pair and start, the reference and the target labels to reach it.
        let pair_of = |r: &Row| {
            r.key
                .0
                .1
                .and_then(|(p, start)| pairs.get(p as usize).map(|st| (st, start)))
        };
        cols.extend([
            str_opt(&rows, |r| pair_of(r).map(|((s, _), _)| s.clone())),
            str_opt(&rows, |r| pair_of(r).map(|((_, t), _)| t.clone())),
            str_opt(&rows, |r| pair_of(r).map(|(_, st)| st.as_str().to_string())),
        ]);
        let reached = |r: &Row| -> Option<Vec<f64>> {
            r.vals
                .iter()
                .map(|(_, v)| v.reference.map(|x| x.labels))
                .collect()
        };
        let lab_sum: Vec<Option<stats::Summary>> = rows
            .iter()
            .map(|r| reached(r).map(|v| stats::summary(&v)))
            .collect();
        cols.extend([
            f64_opt(&rows, |r| {
                let v: Option<Vec<f64>> = r
                    .vals
                    .iter()
                    .map(|(_, v)| v.reference.map(|x| x.accuracy))
                    .collect();
                v.map(|v| stats::summary(&v).mean)
            }),
            u32_opt(&rows, |r| {
                let mut v = reached(r)?;
                v.sort_by(f64::total_cmp);
                v.get(v.len().checked_sub(1)? / 2).map(|x| *x as u32)
            }),
            f64_opt(&lab_sum, |s| s.map(|s| s.mean)),
            f64_opt(&lab_sum, |s| s.map(|s| s.ci_lo)),
            f64_opt(&lab_sum, |s| s.map(|s| s.ci_hi)),
            f64_opt(&rows, |r| {
                let v: Option<Vec<bool>> = r
                    .vals
                    .iter()
                    .map(|(_, v)| v.reference.map(|x| x.reached))
                    .collect();
                v.map(|v| v.iter().filter(|x| **x).count() as f64 / v.len().max(1) as f64)
            }),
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
    /// Protocol C: the reference and how many target labels reached it.
    reference: Option<Reached>,
}

/// What a protocol C loop is measured against.
#[derive(Debug, Clone, Copy)]
pub(super) struct Reference {
    /// The reference forest's held-out accuracy.
    accuracy: f64,
    /// The held-out accuracy that counts as reaching it.
    threshold: f64,
    /// Labels of the curve's `labelled` that are not target labels.
    offset: usize,
}

/// A protocol C loop against its reference, within a budget.
#[derive(Debug, Clone, Copy)]
struct Reached {
    /// The reference's held-out accuracy.
    accuracy: f64,
    /// Target labels at the first held-out point at or above the threshold; if none, the
    /// target labels at the budget (the count is then a lower bound).
    labels: f64,
    /// Whether the threshold was reached within the budget.
    reached: bool,
}

impl CellValues {
    fn of(curve: &[Point], budget: usize, target: f64, reference: Option<Reference>) -> Self {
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
                reference: None,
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
            reference: reference.map(|r| {
                let on_target = |p: &Point| p.labelled.saturating_sub(r.offset) as f64;
                let hit = upto
                    .iter()
                    .find(|p| p.heldout.is_some_and(|m| m.accuracy >= r.threshold));
                Reached {
                    accuracy: r.accuracy,
                    labels: on_target(hit.copied().unwrap_or(end)),
                    reached: hit.is_some(),
                }
            }),
        }
    }
}
