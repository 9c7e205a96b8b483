//! Query strategies over a pool's class probabilities (docs/design.md §7): which candidates to ask the
//! oracle about next.
//!
//! Each strategy scores every pool row (higher = more informative) and [`select`] takes the
//! `batch` best; ties are broken at random with the run's seed (every row gets a random key from
//! the seeded stream, and rows sort by score, then key), so equal scores never favour pool order.
//! For a binary label the three uncertainty scores are monotone in |p − 0.5| and rank the pool
//! identically (a test checks it). Query-by-committee needs a committee of forests and comes with
//! the learning loop.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use rayon::prelude::*;

use super::rng::Rng;

/// Rows per task when scoring in parallel (each score is independent, so the split cannot
/// change a bit).
const SCORE_TASK: usize = 4096;

/// Remembered (p₀, p₁) → score pairs per scoring task (a power of two).
const SCORE_CACHE: usize = 1024;

/// How the next queries are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Strategy {
    /// Uniformly at random.
    Random,
    /// Least confident: 1 − max p.
    Uncertainty,
    /// Smallest margin between the two most probable classes.
    Margin,
    /// Largest entropy −Σ p ln p.
    Entropy,
}

impl Strategy {
    /// The name in tables and pipeline files.
    pub fn name(self) -> &'static str {
        match self {
            Strategy::Random => "random",
            Strategy::Uncertainty => "uncertainty",
            Strategy::Margin => "margin",
            Strategy::Entropy => "entropy",
        }
    }

    /// The informativeness of each row of `proba` (`k` classes per row); all zero for `Random`.
    ///
    /// With two classes every score is computed from one number, the minority probability
    /// u = min(p₀, p₁) rounded to 1e-9: uncertainty u, margin −(1 − 2u), entropy H(u). Without
    /// the rounding, p = 0.7 and p = 0.3 — a tie in exact arithmetic — could differ in the last
    /// bit in one score and not in another, and the three strategies would break ties apart; with
    /// it they rank every pool identically, ties included, as the mathematics says.
    pub fn scores(self, proba: &[f64], k: usize) -> Vec<f64> {
        let k = k.max(1);
        if k == 2 {
            let score = |p: &[f64]| {
                let u = (p[0].min(p[1]).clamp(0.0, 0.5) * 1e9).round() / 1e9;
                match self {
                    Strategy::Random => 0.0,
                    Strategy::Uncertainty => u,
                    Strategy::Margin => -(1.0 - 2.0 * u),
                    Strategy::Entropy if u > 0.0 => -(u * u.ln() + (1.0 - u) * (1.0 - u).ln()),
                    Strategy::Entropy => 0.0,
                }
            };
            // A forest's probabilities take few distinct values (mostly whole votes over the
            // trees), so each task remembers recent ones: the same numbers, without most of
            // the roundings and logarithms.
            return proba
                .par_chunks(2)
                .with_min_len(SCORE_TASK)
                .map_init(
                    // Every slot starts as the right entry for (1, 0).
                    || vec![(1f64.to_bits(), 0f64.to_bits(), score(&[1.0, 0.0])); SCORE_CACHE],
                    |cache, p| {
                        let (a, b) = (p[0].to_bits(), p[1].to_bits());
                        let slot = (a ^ b.rotate_left(29)).wrapping_mul(0x9E37_79B9_7F4A_7C15)
                            >> (64 - SCORE_CACHE.trailing_zeros());
                        let e = &mut cache[slot as usize];
                        if (e.0, e.1) != (a, b) {
                            *e = (a, b, score(p));
                        }
                        e.2
                    },
                )
                .collect();
        }
        proba
            .par_chunks(k)
            .with_min_len(SCORE_TASK)
            .map(|p| match self {
                Strategy::Random => 0.0,
                Strategy::Uncertainty => 1.0 - p.iter().copied().fold(0.0, f64::max),
                Strategy::Margin => {
                    let (mut a, mut b) = (0.0f64, 0.0f64);
                    for &v in p {
                        if v > a {
                            b = a;
                            a = v;
                        } else if v > b {
                            b = v;
                        }
                    }
                    -(a - b)
                }
                Strategy::Entropy => -p
                    .iter()
                    .filter(|&&v| v > 0.0)
                    .map(|&v| v * v.ln())
                    .sum::<f64>(),
            })
            .collect()
    }
}

/// The indices of the `batch` highest `scores`, best first, ties broken by `rng`.
///
/// Every row draws one key from `rng`, in row order, and rows rank by score (NaN lowest), then
/// key. Only rows scoring at least the `batch`-th best score can be picked, so just those are
/// kept with their keys and sorted (the same picks as sorting the whole pool, at a fraction of
/// the cost).
pub fn select(scores: &[f64], batch: usize, rng: &mut Rng) -> Vec<usize> {
    let score = |s: f64| if s.is_nan() { f64::NEG_INFINITY } else { s };
    let batch = batch.min(scores.len());
    // The batch-th highest score (any score when the whole pool is taken), from the `batch`
    // best kept in a min-heap during one pass (most rows fail the first comparison).
    let cut = if batch > 0 && batch < scores.len() {
        let mut top: BinaryHeap<Reverse<u64>> = BinaryHeap::with_capacity(batch + 1);
        for &s in scores {
            let k = order_key(score(s));
            if top.len() < batch {
                top.push(Reverse(k));
            } else if top.peek().is_some_and(|m| k > m.0) {
                top.pop();
                top.push(Reverse(k));
            }
        }
        top.peek()
            .map_or(f64::NEG_INFINITY, |m| from_order_key(m.0))
    } else {
        f64::NEG_INFINITY
    };
    let mut keyed: Vec<(f64, u64, usize)> = Vec::with_capacity(batch);
    for (i, &s) in scores.iter().enumerate() {
        let key = rng.next_u64();
        let s = score(s);
        if s.total_cmp(&cut).is_ge() {
            keyed.push((s, key, i));
        }
    }
    keyed.sort_unstable_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    keyed.into_iter().take(batch).map(|x| x.2).collect()
}

/// The bits of `s` as an integer that orders as [`f64::total_cmp`] does.
fn order_key(s: f64) -> u64 {
    let b = s.to_bits();
    if b >> 63 == 1 { !b } else { b | 1 << 63 }
}

/// The inverse of [`order_key`].
fn from_order_key(k: u64) -> f64 {
    f64::from_bits(if k >> 63 == 1 { k & !(1 << 63) } else { !k })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn binary_uncertainty_scores_rank_the_pool_alike() {
        let mut r = Rng::new(3, 0);
        let proba: Vec<f64> = (0..500)
            .flat_map(|_| {
                let p = r.unit();
                [1.0 - p, p]
            })
            .collect();
        let rank = |s: Strategy| select(&s.scores(&proba, 2), 500, &mut Rng::new(1, 1));
        let u = rank(Strategy::Uncertainty);
        assert_eq!(u, rank(Strategy::Margin));
        assert_eq!(u, rank(Strategy::Entropy));
        // The first pick is the row nearest p = 0.5.
        let nearest = (0..500)
            .min_by(|&a, &b| {
                (proba[2 * a + 1] - 0.5)
                    .abs()
                    .total_cmp(&(proba[2 * b + 1] - 0.5).abs())
            })
            .unwrap();
        assert_eq!(u[0], nearest);
    }

    #[test]
    fn binary_ties_stay_ties_in_every_score() {
        // Vote shares of 100 pure trees, as the forest produces them: 0.7 and 0.3 are the same
        // distance from 0.5, but 70 × 0.01 and 1 − 0.3 differ in the last bit.
        let mut r = Rng::new(4, 0);
        let proba: Vec<f64> = (0..2000)
            .flat_map(|_| {
                let p1 = r.below(101) as f64 * 0.01;
                [1.0 - p1, p1]
            })
            .collect();
        let rank = |s: Strategy| select(&s.scores(&proba, 2), 2000, &mut Rng::new(9, 1));
        let u = rank(Strategy::Uncertainty);
        assert_eq!(u, rank(Strategy::Margin));
        assert_eq!(u, rank(Strategy::Entropy));
    }

    #[test]
    fn remembered_scores_are_the_computed_ones() {
        // Repeated vote shares (hits), many distinct values (collisions), NaN and the slots'
        // starting pair (1, 0), over several tasks.
        let mut r = Rng::new(6, 0);
        let mut proba: Vec<f64> = (0..20_000)
            .flat_map(|i| {
                let p1 = if i % 2 == 0 {
                    r.below(101) as f64 * 0.01
                } else {
                    r.unit()
                };
                [1.0 - p1, p1]
            })
            .collect();
        proba[10] = f64::NAN;
        proba[11] = f64::from_bits(u64::MAX);
        proba[20] = 1.0;
        proba[21] = 0.0;
        for s in [Strategy::Uncertainty, Strategy::Margin, Strategy::Entropy] {
            let got = s.scores(&proba, 2);
            for (i, p) in proba.chunks(2).enumerate() {
                let u = (p[0].min(p[1]).clamp(0.0, 0.5) * 1e9).round() / 1e9;
                let want = match s {
                    Strategy::Uncertainty => u,
                    Strategy::Margin => -(1.0 - 2.0 * u),
                    _ if u > 0.0 => -(u * u.ln() + (1.0 - u) * (1.0 - u).ln()),
                    _ => 0.0,
                };
                assert_eq!(got[i].to_bits(), want.to_bits(), "{} row {i}", s.name());
            }
        }
    }

    #[test]
    fn select_picks_what_sorting_the_whole_pool_picks() {
        // Many ties (101 distinct scores), NaN, and batches around the pool's size.
        let mut r = Rng::new(5, 0);
        let mut scores: Vec<f64> = (0..3000).map(|_| r.below(101) as f64 * 0.01).collect();
        scores[17] = f64::NAN;
        for batch in [0, 1, 50, 2999, 3000, 4000] {
            let mut keys = Rng::new(2, 3);
            let mut all: Vec<(f64, u64, usize)> = scores
                .iter()
                .enumerate()
                .map(|(i, &s)| {
                    (
                        if s.is_nan() { f64::NEG_INFINITY } else { s },
                        keys.next_u64(),
                        i,
                    )
                })
                .collect();
            all.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            let want: Vec<usize> = all.iter().take(batch).map(|x| x.2).collect();
            let mut rng = Rng::new(2, 3);
            assert_eq!(select(&scores, batch, &mut rng), want, "batch {batch}");
            // Every row drew its key, whatever the batch.
            assert_eq!(rng.next_u64(), keys.next_u64());
        }
    }

    #[test]
    fn order_keys_sort_scores_as_total_cmp_does() {
        let v = [
            f64::NEG_INFINITY,
            -3.5,
            -1e-300,
            -0.0,
            0.0,
            1e-300,
            0.25,
            7.0,
            f64::INFINITY,
        ];
        for (i, &a) in v.iter().enumerate() {
            assert_eq!(from_order_key(order_key(a)).to_bits(), a.to_bits());
            for &b in &v[i + 1..] {
                assert!(order_key(a) < order_key(b), "{a} {b}");
            }
        }
    }

    #[test]
    fn ties_are_broken_by_the_seed_not_by_pool_order() {
        let flat = vec![0.3; 100];
        let a = select(&flat, 10, &mut Rng::new(7, 0));
        assert_eq!(a, select(&flat, 10, &mut Rng::new(7, 0)));
        assert_ne!(a, select(&flat, 10, &mut Rng::new(8, 0)));
        assert_ne!(a, (0..10).collect::<Vec<_>>());
        // Random draws distinct rows; a batch larger than the pool takes the whole pool.
        let r = select(
            &Strategy::Random.scores(&[0.5; 40], 2),
            20,
            &mut Rng::new(1, 0),
        );
        let mut d = r.clone();
        d.sort_unstable();
        d.dedup();
        assert_eq!(d.len(), 20);
        assert_eq!(select(&[1.0, 2.0], 5, &mut Rng::new(1, 0)), [1, 0]);
        assert!(select(&[], 3, &mut Rng::new(1, 0)).is_empty());
        // A NaN score is never preferred.
        assert_eq!(select(&[f64::NAN, 0.1], 1, &mut Rng::new(1, 0)), [1]);
    }
}
