//! The pool-based active-learning loop (docs/design.md §7).
//!
//! A round fits the learner (a Random Forest) on the labelled rows, evaluates it on the test rows
//! (and on the held-out rows at checkpoints), scores the pool with the query strategy, takes the
//! `batch` best (ties broken by the repetition's seed) and asks the [`Oracle`] for their labels.
//! The oracle holds the truth and counts every label it reveals — the initial set included — so
//! the loop cannot see a label it did not pay for. The loop stops when the budget is spent or the
//! pool is empty; the last fit is evaluated too, so a budget of q queries gives q / batch + 1
//! curve points.
//!
//! Seeds: the forest of round r is seeded from stream r of the repetition's seed, and ties from
//! their own stream, whatever the strategy — so within a repetition every strategy sees the same
//! forests' randomness and differs only in what it asked.

use std::time::Instant;

use super::committee::{self, CommitteeConfig};
use super::forest::{Dataset, Forest, ForestConfig, ForestError, Prepared};
use super::metrics::{self, Metrics};
use super::rng::Rng;
use super::strategy::{self, Strategy};

/// How a loop chooses its queries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Query {
    /// One of the single-model strategies.
    Single(Strategy),
    /// Query by committee.
    Committee(CommitteeConfig),
}

impl Query {
    /// The name in tables and pipeline files.
    pub fn name(&self) -> &'static str {
        match self {
            Query::Single(s) => s.name(),
            Query::Committee(_) => "qbc",
        }
    }
}

/// The labels' keeper: reveals a row's label on request and counts the requests.
#[derive(Debug)]
pub struct Oracle<'a> {
    truth: &'a [u32],
    calls: usize,
}

impl<'a> Oracle<'a> {
    /// An oracle over the true labels of every row.
    pub fn new(truth: &'a [u32]) -> Self {
        Oracle { truth, calls: 0 }
    }

    /// The label of `row` (one oracle call).
    pub fn reveal(&mut self, row: usize) -> u32 {
        self.calls += 1;
        self.truth[row]
    }

    /// Labels revealed so far.
    pub fn calls(&self) -> usize {
        self.calls
    }
}

/// The rows of one repetition, as indices into the feature matrix.
#[derive(Debug, Clone, Copy)]
pub struct Sets<'a> {
    /// Labelled before the first round.
    pub initial: &'a [usize],
    /// What may be asked.
    pub pool: &'a [usize],
    /// Evaluated after every round.
    pub test: &'a [usize],
    /// Evaluated at checkpoints (may be empty).
    pub heldout: &'a [usize],
}

/// One loop's settings.
#[derive(Debug, Clone)]
pub struct Spec {
    /// The query strategy.
    pub query: Query,
    /// Queries per round (≥ 1).
    pub batch: usize,
    /// Total queries.
    pub budget: usize,
    /// The learner's settings (its seed is replaced per round).
    pub forest: ForestConfig,
    /// The repetition's seed.
    pub seed: u64,
    /// Evaluate the held-out rows after these numbers of queries (and after the last round).
    pub heldout_at: Vec<usize>,
}

/// One point of the learning curve: the learner after `queries` queries.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Point {
    /// The round (0 = the initial fit).
    pub round: usize,
    /// Queries asked so far.
    pub queries: usize,
    /// Labelled rows the learner was fit on.
    pub labelled: usize,
    /// Labels the oracle has revealed (initial set included).
    pub oracle_calls: usize,
    /// Metrics on the test rows.
    pub test: Metrics,
    /// Metrics on the held-out rows, at checkpoints.
    pub heldout: Option<Metrics>,
    /// Seconds spent fitting (learner and committee) this round.
    pub fit_s: f64,
    /// Seconds spent predicting the pool, scoring and selecting this round (0 after the last).
    pub score_s: f64,
}

/// One query: which row was asked in which round, and what the loop knew then.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Asked {
    /// The round whose model chose it.
    pub round: usize,
    /// Its place in the round's batch (0 = most informative).
    pub rank: usize,
    /// The row (index into the feature matrix).
    pub row: usize,
    /// Its informativeness score.
    pub score: f64,
    /// The learner's p(class 1) for it.
    pub p1: f64,
    /// The label the oracle revealed.
    pub label: u32,
}

/// What a loop produced.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// The learning curve.
    pub curve: Vec<Point>,
    /// Every query, in order.
    pub asked: Vec<Asked>,
    /// The final learner.
    pub model: Forest,
}

/// The stream of the tie-breaking keys (rounds' forests use streams 1, 2, …).
const TIE_STREAM: u64 = 0x7_1E5;

/// The rows `rows` of the row-major matrix `x` (`d` values a row), in that order.
pub fn gather(x: &[f64], d: usize, rows: &[usize]) -> Vec<f64> {
    let mut out = Vec::with_capacity(rows.len() * d);
    for &r in rows {
        out.extend_from_slice(&x[r * d..(r + 1) * d]);
    }
    out
}

/// p(class 1) of each row of `proba` (`k` classes a row).
pub fn p_one(proba: &[f64], k: usize) -> Vec<f64> {
    proba
        .chunks(k)
        .map(|p| p.get(1).copied().unwrap_or(0.0))
        .collect()
}

/// Run the loop on the rows of `x` (`d` features a row), revealing labels through `oracle`. Binary
/// labels (0 / 1).
pub fn run(
    x: &[f64],
    d: usize,
    oracle: &mut Oracle<'_>,
    sets: Sets<'_>,
    spec: &Spec,
) -> Result<Outcome, ForestError> {
    const K: usize = 2;
    let batch = spec.batch.max(1);
    let mut lx = gather(x, d, sets.initial);
    let mut ly: Vec<u32> = sets.initial.iter().map(|&r| oracle.reveal(r)).collect();
    // The pool, test and held-out rows are prepared for prediction once; each round predicts the
    // whole prepared pool and reads the scores of the rows still unasked (`live`, in pool order).
    let pool_x = gather(x, d, sets.pool);
    let prepared_pool = Prepared::new(&pool_x, d)?;
    let mut live: Vec<usize> = (0..sets.pool.len()).collect();
    let tx = Prepared::new(&gather(x, d, sets.test), d)?;
    let ty: Vec<u32> = sets.test.iter().map(|&r| oracle.truth[r]).collect();
    let hx = Prepared::new(&gather(x, d, sets.heldout), d)?;
    let hy: Vec<u32> = sets.heldout.iter().map(|&r| oracle.truth[r]).collect();
    let mut ties = Rng::new(spec.seed, TIE_STREAM);
    let mut curve = Vec::new();
    let mut asked = Vec::new();
    let mut queries = 0usize;
    let mut round = 0usize;
    loop {
        let t0 = Instant::now();
        let data = Dataset {
            x: &lx,
            n_features: d,
            y: &ly,
        };
        let mut seeds = Rng::new(spec.seed, 1 + round as u64);
        let fc = ForestConfig {
            seed: seeds.next_u64(),
            ..spec.forest
        };
        let model = Forest::fit(data, K, &fc)?;
        let last = queries >= spec.budget || live.is_empty();
        let members = match spec.query {
            Query::Committee(c) if !last => {
                committee::fit(data, K, &c, &spec.forest, seeds.next_u64())?
            }
            _ => Vec::new(),
        };
        let fit_s = t0.elapsed().as_secs_f64();
        let test = metrics::binary(&p_one(&model.predict_proba_prepared(&tx)?, K), &ty, 0.5);
        let heldout = if hx.n_rows() > 0 && (last || spec.heldout_at.contains(&queries)) {
            Some(metrics::binary(
                &p_one(&model.predict_proba_prepared(&hx)?, K),
                &hy,
                0.5,
            ))
        } else {
            None
        };
        let mut point = Point {
            round,
            queries,
            labelled: ly.len(),
            oracle_calls: oracle.calls(),
            test,
            heldout,
            fit_s,
            score_s: 0.0,
        };
        if last {
            curve.push(point);
            return Ok(Outcome {
                curve,
                asked,
                model,
            });
        }
        let t1 = Instant::now();
        let take = batch.min(spec.budget - queries).min(live.len());
        // Random sampling needs no pool predictions: only the picked rows' p is recorded.
        let random = spec.query == Query::Single(Strategy::Random);
        let (scores, picked, p1) = if random {
            let scores = vec![0.0; live.len()];
            let picked = strategy::select(&scores, take, &mut ties);
            let rows: Vec<usize> = picked.iter().map(|&i| live[i]).collect();
            let p1 = p_one(&model.predict_proba(&gather(&pool_x, d, &rows))?, K);
            (scores, picked, p1)
        } else {
            let all = model.predict_proba_prepared(&prepared_pool)?;
            let proba: Vec<f64> = live
                .iter()
                .flat_map(|&i| [all[i * K], all[i * K + 1]])
                .collect();
            let scores = match spec.query {
                Query::Single(s) => s.scores(&proba, K),
                Query::Committee(c) => {
                    let outs = members
                        .iter()
                        .map(|m| {
                            m.predict_proba_prepared(&prepared_pool).map(|a| {
                                live.iter()
                                    .flat_map(|&i| [a[i * K], a[i * K + 1]])
                                    .collect::<Vec<f64>>()
                            })
                        })
                        .collect::<Result<Vec<_>, _>>()?;
                    committee::scores(&outs, K, c.disagreement)
                }
            };
            let picked = strategy::select(&scores, take, &mut ties);
            let p1 = picked.iter().map(|&i| proba[i * K + 1]).collect();
            (scores, picked, p1)
        };
        point.score_s = t1.elapsed().as_secs_f64();
        curve.push(point);
        for (rank, &i) in picked.iter().enumerate() {
            let row = sets.pool[live[i]];
            let label = oracle.reveal(row);
            lx.extend_from_slice(&x[row * d..(row + 1) * d]);
            ly.push(label);
            asked.push(Asked {
                round,
                rank,
                row,
                score: scores[i],
                p1: p1[rank],
                label,
            });
        }
        // Drop the asked rows from `live`, keeping its order.
        let mut gone = vec![false; live.len()];
        for &i in &picked {
            gone[i] = true;
        }
        let mut k = 0;
        live.retain(|_| {
            k += 1;
            !gone[k - 1]
        });
        queries += picked.len();
        round += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two features; class 1 inside a band, with a few flipped labels.
    fn band(n: usize, seed: u64) -> (Vec<f64>, Vec<u32>) {
        let mut r = Rng::new(seed, 0);
        let mut x = Vec::with_capacity(2 * n);
        let mut y = Vec::with_capacity(n);
        for _ in 0..n {
            let (a, b) = (r.unit(), r.unit());
            x.extend([a, b]);
            let inside = (a - 0.5).abs() < 0.2;
            y.push((inside ^ (r.unit() < 0.03)) as u32);
        }
        (x, y)
    }

    fn spec(query: Query, batch: usize, budget: usize) -> Spec {
        Spec {
            query,
            batch,
            budget,
            forest: ForestConfig {
                n_trees: 20,
                ..ForestConfig::default()
            },
            seed: 5,
            heldout_at: vec![0, 20],
        }
    }

    #[test]
    fn the_oracle_is_asked_once_per_label_and_the_pool_shrinks() {
        let (x, y) = band(600, 1);
        let rows: Vec<usize> = (0..600).collect();
        let sets = Sets {
            initial: &rows[..10],
            pool: &rows[10..400],
            test: &rows[400..500],
            heldout: &rows[500..],
        };
        let mut oracle = Oracle::new(&y);
        let out = run(
            &x,
            2,
            &mut oracle,
            sets,
            &spec(Query::Single(Strategy::Entropy), 3, 40),
        )
        .expect("loop");
        assert_eq!(oracle.calls(), 50);
        assert_eq!(out.asked.len(), 40);
        // 40 queries in batches of 3: 14 rounds (the last asks 1), plus the final fit.
        assert_eq!(out.curve.len(), 15);
        let last = out.curve.last().expect("points");
        assert_eq!(
            (last.queries, last.labelled, last.oracle_calls),
            (40, 50, 50)
        );
        assert!(last.heldout.is_some() && out.curve[0].heldout.is_some());
        assert!(out.curve[1].heldout.is_none());
        let mut seen: Vec<usize> = out.asked.iter().map(|a| a.row).collect();
        seen.sort_unstable();
        seen.dedup();
        assert_eq!(seen.len(), 40, "a row was asked twice");
        assert!(out.asked.iter().all(|a| (10..400).contains(&a.row)));
        assert!(out.asked.iter().all(|a| a.label == y[a.row]));
    }

    #[test]
    fn uncertainty_sampling_beats_random_on_a_band() {
        let (x, y) = band(2000, 2);
        let rows: Vec<usize> = (0..2000).collect();
        let mut gain = 0.0;
        for seed in 0..4u64 {
            let sets = Sets {
                initial: &rows[..20],
                pool: &rows[20..1500],
                test: &rows[1500..],
                heldout: &[],
            };
            let mut s = spec(Query::Single(Strategy::Entropy), 5, 60);
            s.seed = seed;
            let al = run(&x, 2, &mut Oracle::new(&y), sets, &s).expect("loop");
            s.query = Query::Single(Strategy::Random);
            let rnd = run(&x, 2, &mut Oracle::new(&y), sets, &s).expect("loop");
            gain +=
                al.curve.last().unwrap().test.accuracy - rnd.curve.last().unwrap().test.accuracy;
        }
        assert!(gain > 0.0, "entropy did not beat random on average: {gain}");
    }

    #[test]
    fn committee_queries_and_a_budget_larger_than_the_pool() {
        let (x, y) = band(300, 3);
        let rows: Vec<usize> = (0..300).collect();
        let sets = Sets {
            initial: &rows[..10],
            pool: &rows[10..30],
            test: &rows[200..],
            heldout: &[],
        };
        let q = Query::Committee(CommitteeConfig::default());
        let mut oracle = Oracle::new(&y);
        let out = run(&x, 2, &mut oracle, sets, &spec(q, 4, 100)).expect("loop");
        assert_eq!(out.asked.len(), 20, "stops when the pool is empty");
        assert_eq!(oracle.calls(), 30);
        let again = run(&x, 2, &mut Oracle::new(&y), sets, &spec(q, 4, 100)).expect("loop");
        assert_eq!(out.asked, again.asked, "the same seed asks the same rows");
    }

    #[test]
    fn a_one_class_start_still_runs() {
        let (x, _) = band(100, 4);
        let y = vec![0u32; 100];
        let rows: Vec<usize> = (0..100).collect();
        let sets = Sets {
            initial: &rows[..5],
            pool: &rows[5..50],
            test: &rows[50..],
            heldout: &[],
        };
        let out = run(
            &x,
            2,
            &mut Oracle::new(&y),
            sets,
            &spec(Query::Single(Strategy::Margin), 1, 5),
        )
        .expect("loop");
        assert_eq!(out.asked.len(), 5);
        assert_eq!(out.curve.last().unwrap().test.accuracy, 1.0);
    }
}
