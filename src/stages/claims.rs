//! `<id>_claims` of an `active_learning` experiment: the paper's claims, tested one by one.
//!
//! One row per claim of the paper (PAKDD 2026) that the experiment can test, on **held-out
//! accuracy** of protocol A (the held-out candidates lie outside every pool; orchard.yaml has
//! 2,000, so differences are not the 0.5-point steps of a 200-row test set), in percentage
//! points or in %:
//!
//! | claim | the paper | ours |
//! |---|---|---|
//! | `a_active_vs_random` | active learning 6–8 points above random at low labels | entropy − random at the smallest initial size and budget, paired per seed |
//! | `b_entropy_vs_qbc` | entropy and margin beat QBC at low labels | entropy − QBC there |
//! | `b_entropy_vs_uncertainty` | entropy and margin beat uncertainty | not testable when the three give the same curves (a binary label ranks the pool identically) |
//! | `c_convergence` | the strategies converge as labels grow | spread (max − min over strategies) at the low cell minus the spread at the largest initial size and budget |
//! | `d_filtered_share` | about 38 % of test candidates filtered before IK | share of held-out candidates with p_reachable ≤ 0.5 under entropy at the largest initial size and budget (the filter's model) |
//! | `e_accuracy_level` | accuracy levels 91–99 % | the mean of the active strategies' Table 1 cells; note: their range |
//! | `majority_baseline` | — | held-out accuracy of always predicting the majority class (a reference, no verdict) |
//! | `adaptation` | the abstract: "label-efficient adaptation to new orchard configurations" (no experiment) | protocol C at its smallest budget, held-out accuracy on the target averaged over the (source, target) pairs per seed: warm − cold start for each strategy, and each active strategy − random for each start |
//!
//! Each row: our mean with its 95 % t interval over the paired seeds, the two-sided Wilcoxon
//! signed-rank p (for the differences), Holm's adjustment over the table's tests, and a verdict:
//! `holds` (significant in the paper's direction, and where the paper gives a range, our
//! interval meets it), `does not hold`, `not testable`, or `reference`. The note says why.

use std::collections::BTreeMap;

use datafusion::arrow::array::ArrayRef;
use datafusion::arrow::datatypes::{DataType, Field};

use super::active_learning::StrategyName;
use crate::learn::stats;
use crate::table::cols::{f64_opt, strs, u32s};

/// The claims table's columns.
pub fn fields() -> Vec<Field> {
    let s = |n: &str| Field::new(n, DataType::Utf8, false);
    let o = |n: &str| Field::new(n, DataType::Float64, true);
    vec![
        s("claim"),
        s("statement"),
        s("paper"),
        s("measure"),
        o("ours_mean"),
        o("ours_ci_lo"),
        o("ours_ci_hi"),
        Field::new("n_seeds", DataType::UInt32, false),
        o("wilcoxon_p"),
        o("holm_p"),
        s("verdict"),
        s("note"),
    ]
}

/// One repetition's protocol-A result in one cell, held-out: (accuracy, share rejected at 0.5,
/// share of reachable candidates in the held-out set).
#[derive(Debug, Clone, Copy)]
pub struct RepValues {
    /// Held-out accuracy (0–1).
    pub accuracy: f64,
    /// Share of held-out rows predicted unreachable.
    pub rejected: f64,
    /// Share of held-out rows that are reachable.
    pub positive: f64,
}

/// Protocol A's cells: (strategy, initial size, budget) → repetition → values.
pub type Cells = BTreeMap<(StrategyName, usize, usize), BTreeMap<usize, RepValues>>;

/// Protocol C at one budget: (strategy, start) → repetition → held-out accuracy on the target
/// (0–1), averaged over the (source, target) pairs.
#[derive(Debug, Clone, Default)]
pub struct Adaptation {
    /// The budget (target queries) the values are read at.
    pub budget: usize,
    /// The values.
    pub cells: BTreeMap<(StrategyName, &'static str), BTreeMap<usize, f64>>,
}

struct Row {
    claim: &'static str,
    statement: &'static str,
    paper: &'static str,
    measure: String,
    s: stats::Summary,
    p: Option<f64>,
    holm: Option<f64>,
    /// The verdict's rule once Holm's p is known.
    judge: Judge,
    note: String,
}

enum Judge {
    /// A difference that must be significantly positive and, with a range, meet it.
    Positive(Option<(f64, f64)>),
    /// A level whose interval must meet the range.
    Level(f64, f64),
    /// Every cell mean within the range (the values given).
    AllWithin(f64, f64, Vec<f64>),
    Fixed(&'static str),
}

/// Paired values of two cells (repetitions present in both).
fn paired(a: &BTreeMap<usize, RepValues>, b: &BTreeMap<usize, RepValues>) -> (Vec<f64>, Vec<f64>) {
    a.iter()
        .filter_map(|(r, v)| b.get(r).map(|w| (100.0 * v.accuracy, 100.0 * w.accuracy)))
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .unzip()
}

fn diff(a: &[f64], b: &[f64]) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| x - y).collect()
}

fn fmt_ci(s: &stats::Summary) -> String {
    format!("{:.1} [{:.1}, {:.1}]", s.mean, s.ci_lo, s.ci_hi)
}

/// Paired values of two per-repetition maps (percentage points).
fn paired_values(a: &BTreeMap<usize, f64>, b: &BTreeMap<usize, f64>) -> (Vec<f64>, Vec<f64>) {
    a.iter()
        .filter_map(|(r, x)| b.get(r).map(|y| (100.0 * x, 100.0 * y)))
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .unzip()
}

/// Protocol C's rows: warm against cold for each strategy, active against random for each start.
fn adaptation_rows(a: &Adaptation, strategies: &[StrategyName]) -> Vec<Row> {
    let mut rows = Vec::new();
    let b = a.budget;
    let mut compare = |statement: &'static str, measure: String, x, y| {
        let (Some(x), Some(y)) = (a.cells.get(&x), a.cells.get(&y)) else {
            return;
        };
        let (u, v) = paired_values(x, y);
        if u.is_empty() {
            return;
        }
        let d = diff(&u, &v);
        let same = d.iter().all(|x| *x == 0.0);
        rows.push(Row {
            claim: "adaptation",
            statement,
            paper: "label-efficient adaptation (abstract; not tested in the paper)",
            measure,
            s: stats::summary(&d),
            p: (!same).then(|| stats::wilcoxon(&u, &v)),
            holm: None,
            judge: if same {
                Judge::Fixed("not testable")
            } else {
                Judge::Positive(None)
            },
            note: format!(
                "{:.1} against {:.1} %",
                stats::summary(&u).mean,
                stats::summary(&v).mean
            ),
        });
    };
    for &s in strategies {
        compare(
            "A warm start from the source orchard's labels beats a cold start on the target",
            format!(
                "held-out accuracy on the target, warm − cold start, {} ({b} target queries, \
                 mean over the pairs), points",
                s.as_str()
            ),
            (s, "warm"),
            (s, "cold"),
        );
    }
    for start in ["warm", "cold"] {
        for &s in strategies.iter().filter(|s| **s != StrategyName::Random) {
            compare(
                "Active learning beats random sampling when adapting to a new orchard",
                format!(
                    "held-out accuracy on the target, {} − random, {start} start ({b} target \
                     queries, mean over the pairs), points",
                    s.as_str()
                ),
                (s, start),
                (StrategyName::Random, start),
            );
        }
    }
    rows
}

/// The claims rows from protocol A's cells and protocol C's (empty columns when neither ran).
pub fn table(cells: &Cells, strategies: &[StrategyName], adaptation: &Adaptation) -> Vec<ArrayRef> {
    let inits: Vec<usize> = cells.keys().map(|k| k.1).collect();
    let budgets: Vec<usize> = cells.keys().map(|k| k.2).collect();
    let mut rows: Vec<Row> = Vec::new();
    if let (Some(&lo_i), Some(&hi_i), Some(&lo_b), Some(&hi_b)) = (
        inits.iter().min(),
        inits.iter().max(),
        budgets.iter().min(),
        budgets.iter().max(),
    ) {
        let cell = |s: StrategyName, i: usize, b: usize| cells.get(&(s, i, b));
        let low = format!("initial {lo_i}, {lo_b} queries");
        let high = format!("initial {hi_i}, {hi_b} queries");
        let vs = |claim, statement, paper, other: StrategyName, range: Option<(f64, f64)>| {
            let (Some(e), Some(o)) = (
                cell(StrategyName::Entropy, lo_i, lo_b),
                cell(other, lo_i, lo_b),
            ) else {
                return None;
            };
            let (a, b) = paired(e, o);
            let d = diff(&a, &b);
            let same = d.iter().all(|x| *x == 0.0);
            Some(Row {
                claim,
                statement,
                paper,
                measure: format!(
                    "held-out accuracy, entropy − {} ({low}), points",
                    other.as_str()
                ),
                s: stats::summary(&d),
                p: (!same).then(|| stats::wilcoxon(&a, &b)),
                holm: None,
                judge: if same {
                    Judge::Fixed("not testable")
                } else {
                    Judge::Positive(range)
                },
                note: if same {
                    format!(
                        "entropy and {} gave the same accuracy on every seed",
                        other.as_str()
                    )
                } else {
                    String::new()
                },
            })
        };
        rows.extend(vs(
            "a_active_vs_random",
            "Active learning is 6–8 points above random sampling at low label counts",
            "+6 to +8 points",
            StrategyName::Random,
            Some((6.0, 8.0)),
        ));
        rows.extend(vs(
            "b_entropy_vs_qbc",
            "Entropy and margin sampling beat query-by-committee at low label counts",
            "entropy/margin above QBC",
            StrategyName::Qbc,
            None,
        ));
        if let Some(mut r) = vs(
            "b_entropy_vs_uncertainty",
            "Entropy and margin sampling beat uncertainty sampling at low label counts",
            "entropy/margin above uncertainty",
            StrategyName::Uncertainty,
            None,
        ) {
            if matches!(r.judge, Judge::Fixed(_)) {
                r.note = "for a binary label uncertainty (1 − max p), margin (p₁ − p₂) and \
                          entropy are monotone in |p − 0.5| and rank the pool identically: the \
                          three gave the same accuracy on every seed"
                    .into();
            }
            rows.push(r);
        }
        // Convergence: the spread over strategies, per seed, low cell against high cell.
        let spread = |i: usize, b: usize| -> BTreeMap<usize, f64> {
            let mut by_rep: BTreeMap<usize, (f64, f64, usize)> = BTreeMap::new();
            for &s in strategies {
                if let Some(c) = cell(s, i, b) {
                    for (r, v) in c {
                        let e = by_rep
                            .entry(*r)
                            .or_insert((f64::INFINITY, f64::NEG_INFINITY, 0));
                        e.0 = e.0.min(100.0 * v.accuracy);
                        e.1 = e.1.max(100.0 * v.accuracy);
                        e.2 += 1;
                    }
                }
            }
            by_rep
                .into_iter()
                .filter(|(_, (_, _, n))| *n == strategies.len() && *n > 1)
                .map(|(r, (lo, hi, _))| (r, hi - lo))
                .collect()
        };
        let (sl, sh) = (spread(lo_i, lo_b), spread(hi_i, hi_b));
        let (a, b): (Vec<f64>, Vec<f64>) = sl
            .iter()
            .filter_map(|(r, x)| sh.get(r).map(|y| (*x, *y)))
            .unzip();
        if !a.is_empty() && (lo_i, lo_b) != (hi_i, hi_b) {
            let d = diff(&a, &b);
            rows.push(Row {
                claim: "c_convergence",
                statement: "The strategies converge as the label count grows",
                paper: "gaps shrink at larger budgets",
                measure: format!(
                    "spread of held-out accuracy over the strategies ({low}) minus the spread \
                     ({high}), points"
                ),
                s: stats::summary(&d),
                p: Some(stats::wilcoxon(&a, &b)),
                holm: None,
                judge: Judge::Positive(None),
                note: format!(
                    "spread {:.1} points at {low}, {:.1} at {high}",
                    stats::summary(&a).mean,
                    stats::summary(&b).mean
                ),
            });
        }
        if let Some(c) = cell(StrategyName::Entropy, hi_i, hi_b) {
            let v: Vec<f64> = c.values().map(|v| 100.0 * v.rejected).collect();
            let unreachable: Vec<f64> = c.values().map(|v| 100.0 * (1.0 - v.positive)).collect();
            rows.push(Row {
                claim: "d_filtered_share",
                statement: "About 38 % of the candidates are filtered out before IK",
                paper: "38 %",
                measure: format!(
                    "share of held-out candidates with p_reachable ≤ 0.5, entropy ({high}), %"
                ),
                s: stats::summary(&v),
                p: None,
                holm: None,
                judge: Judge::Level(33.0, 43.0),
                note: format!(
                    "{:.1} % of the held-out candidates are unreachable; 'about 38' read as \
                     33–43",
                    stats::summary(&unreachable).mean
                ),
            });
        }
        // Accuracy level: every active strategy's Table 1 cell.
        let mut means = Vec::new();
        let mut per_rep: BTreeMap<usize, (f64, usize)> = BTreeMap::new();
        for ((s, _, _), c) in cells {
            if *s == StrategyName::Random {
                continue;
            }
            let vals: Vec<f64> = c.values().map(|v| 100.0 * v.accuracy).collect();
            means.push(stats::summary(&vals).mean);
            for (r, v) in c {
                let e = per_rep.entry(*r).or_insert((0.0, 0));
                e.0 += 100.0 * v.accuracy;
                e.1 += 1;
            }
        }
        if !means.is_empty() {
            let avg: Vec<f64> = per_rep.values().map(|(s, n)| s / *n as f64).collect();
            rows.push(Row {
                claim: "e_accuracy_level",
                statement: "Active learning reaches accuracies of 91–99 %",
                paper: "91–99 %",
                measure: "held-out accuracy of the active strategies over Table 1's cells, %"
                    .into(),
                s: stats::summary(&avg),
                p: None,
                holm: None,
                judge: Judge::AllWithin(91.0, 99.0, means.clone()),
                note: format!(
                    "cell means {:.1}–{:.1} %",
                    means.iter().copied().fold(f64::INFINITY, f64::min),
                    means.iter().copied().fold(f64::NEG_INFINITY, f64::max)
                ),
            });
        }
        if let Some(c) = cell(StrategyName::Random, lo_i, lo_b) {
            let v: Vec<f64> = c
                .values()
                .map(|v| 100.0 * v.positive.max(1.0 - v.positive))
                .collect();
            rows.push(Row {
                claim: "majority_baseline",
                statement: "Always predicting the majority class",
                paper: "—",
                measure: "held-out accuracy of the majority class, %".into(),
                s: stats::summary(&v),
                p: None,
                holm: None,
                judge: Judge::Fixed("reference"),
                note: "the level every classifier must beat".into(),
            });
        }
    }
    rows.extend(adaptation_rows(adaptation, strategies));
    let ps: Vec<f64> = rows.iter().filter_map(|r| r.p).collect();
    let adj = stats::holm(&ps);
    let mut k = 0;
    for r in rows.iter_mut() {
        if r.p.is_some() {
            r.holm = adj.get(k).copied();
            k += 1;
        }
    }
    let verdict = |r: &Row| -> &'static str {
        let meets = |lo: f64, hi: f64| r.s.ci_hi >= lo && r.s.ci_lo <= hi;
        let holds = match &r.judge {
            Judge::Fixed(v) => return v,
            Judge::Positive(range) => {
                r.holm.is_some_and(|p| p < 0.05)
                    && r.s.mean > 0.0
                    && range.is_none_or(|(lo, hi)| meets(lo, hi))
            }
            Judge::Level(lo, hi) => meets(*lo, *hi),
            Judge::AllWithin(lo, hi, means) => means.iter().all(|m| m >= lo && m <= hi),
        };
        if holds { "holds" } else { "does not hold" }
    };
    for r in rows.iter_mut() {
        let ours = format!("ours {}", fmt_ci(&r.s));
        r.note = if r.note.is_empty() {
            ours
        } else {
            format!("{ours}; {}", r.note)
        };
    }
    vec![
        strs(&rows, |r| r.claim),
        strs(&rows, |r| r.statement),
        strs(&rows, |r| r.paper),
        strs(&rows, |r| r.measure.as_str()),
        f64_opt(&rows, |r| Some(r.s.mean).filter(|v| v.is_finite())),
        f64_opt(&rows, |r| Some(r.s.ci_lo).filter(|v| v.is_finite())),
        f64_opt(&rows, |r| Some(r.s.ci_hi).filter(|v| v.is_finite())),
        u32s(&rows, |r| r.s.n as u32),
        f64_opt(&rows, |r| r.p),
        f64_opt(&rows, |r| r.holm),
        strs(&rows, |r| verdict(r)),
        strs(&rows, |r| r.note.as_str()),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use datafusion::arrow::array::{Array, StringArray};

    fn cells(gap: f64) -> Cells {
        let mut c = Cells::new();
        for (s, shift) in [
            (StrategyName::Random, 0.0),
            (StrategyName::Uncertainty, gap),
            (StrategyName::Margin, gap),
            (StrategyName::Entropy, gap),
            (StrategyName::Qbc, gap / 2.0),
        ] {
            for (i, b, close) in [(10, 50, 1.0), (50, 100, 0.1)] {
                let reps = (0..30)
                    .map(|r| {
                        let noise = ((r * 7919) % 13) as f64 * 0.001;
                        let v = RepValues {
                            accuracy: 0.80 + shift * close + noise,
                            rejected: 0.35 + noise,
                            positive: 0.62,
                        };
                        (r, v)
                    })
                    .collect();
                c.insert((s, i, b), reps);
            }
        }
        c
    }

    fn column(cols: &[ArrayRef], i: usize) -> Vec<String> {
        let a = cols[i].as_any().downcast_ref::<StringArray>().unwrap();
        (0..a.len()).map(|k| a.value(k).to_string()).collect()
    }

    #[test]
    fn verdicts_follow_the_measurements() {
        let all = super::super::active_learning::ActiveLearningConfig::default().strategies;
        // 7 points above random at low labels, converging: (a) holds, (b) vs uncertainty is not
        // testable, (c) holds, (d) 35 % meets 33–43, (e) 80–87 % is below 91–99.
        let cols = table(&cells(0.07), &all, &Adaptation::default());
        let claims = column(&cols, 0);
        let verdicts = column(&cols, 10);
        let v = |c: &str| verdicts[claims.iter().position(|x| x == c).unwrap()].clone();
        assert_eq!(v("a_active_vs_random"), "holds");
        assert_eq!(v("b_entropy_vs_qbc"), "holds");
        assert_eq!(v("b_entropy_vs_uncertainty"), "not testable");
        assert_eq!(v("c_convergence"), "holds");
        assert_eq!(v("d_filtered_share"), "holds");
        assert_eq!(v("e_accuracy_level"), "does not hold");
        assert_eq!(v("majority_baseline"), "reference");
        // 2 points above random: significant, but short of the paper's 6–8.
        let cols = table(&cells(0.02), &all, &Adaptation::default());
        let verdicts = column(&cols, 10);
        assert_eq!(verdicts[0], "does not hold");
        assert!(
            column(&cols, 11)[0].starts_with("ours 2.0"),
            "{:?}",
            column(&cols, 11)
        );
        // Protocol C: warm 5 points above cold for every strategy, entropy 2 above random.
        let mut ad = Adaptation {
            budget: 50,
            ..Adaptation::default()
        };
        for (s, shift) in [(StrategyName::Random, 0.0), (StrategyName::Entropy, 0.02)] {
            for (start, w) in [("warm", 0.05), ("cold", 0.0)] {
                let reps = (0..30)
                    .map(|r| (r, 0.8 + shift + w + ((r * 7919) % 13) as f64 * 0.001))
                    .collect();
                ad.cells.insert((s, start), reps);
            }
        }
        let some = [StrategyName::Random, StrategyName::Entropy];
        let cols = table(&Cells::new(), &some, &ad);
        assert_eq!(column(&cols, 0), vec!["adaptation"; 4]);
        assert_eq!(column(&cols, 10), vec!["holds"; 4]);
        assert!(
            column(&cols, 3)[0].contains("warm − cold start, random"),
            "{:?}",
            column(&cols, 3)
        );
        assert!(
            column(&cols, 11)[0].starts_with("ours 5.0"),
            "{:?}",
            column(&cols, 11)
        );
        // No protocol A: no rows.
        assert_eq!(
            table(&Cells::new(), &all, &Adaptation::default())[0].len(),
            0
        );
    }
}
