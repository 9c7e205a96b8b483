//! Query by committee (docs/design.md §7): a committee of forests, each grown on its own bootstrap
//! resample of the labelled set, and how much its members disagree about each pool row.
//!
//! - Vote entropy (the default): every member votes its most probable class; the score is the
//!   entropy of the vote shares, −Σ_c (v_c / M) ln(v_c / M).
//! - KL max-disagreement (option): the largest Kullback–Leibler divergence of a member's class
//!   probabilities from the committee's mean, as modAL's `max_disagreement_sampling`.
//!
//! Members are smaller forests than the learner by default (5 × 20 trees, the cost of one 100-tree
//! forest); the learner whose accuracy is reported stays the same 100-tree forest for every
//! strategy, so the committee only decides what to ask.

use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::forest::{Dataset, Forest, ForestConfig, ForestError};
use super::rng::Rng;

/// How committee disagreement is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Disagreement {
    /// Entropy of the members' hard votes.
    VoteEntropy,
    /// The largest KL divergence of a member from the consensus.
    KlMax,
}

/// The committee's shape.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct CommitteeConfig {
    /// Number of member forests.
    #[schemars(range(min = 2, max = 50))]
    pub members: usize,
    /// Trees per member forest.
    #[schemars(range(min = 1, max = 1000))]
    pub trees: usize,
    /// The disagreement measure.
    pub disagreement: Disagreement,
}

impl Default for CommitteeConfig {
    fn default() -> Self {
        CommitteeConfig {
            members: 5,
            trees: 20,
            disagreement: Disagreement::VoteEntropy,
        }
    }
}

/// Grow the committee on `data`: member m is a forest of `cfg.trees` trees (otherwise `base`'s
/// settings) on a bootstrap resample of the rows drawn from stream (seed, m).
pub fn fit(
    data: Dataset<'_>,
    n_classes: usize,
    cfg: &CommitteeConfig,
    base: &ForestConfig,
    seed: u64,
) -> Result<Vec<Forest>, ForestError> {
    let n = data.y.len();
    let d = data.n_features;
    (0..cfg.members.max(1))
        .into_par_iter()
        .map(|m| {
            let mut rng = Rng::new(seed, m as u64);
            let mut x = Vec::with_capacity(n * d);
            let mut y = Vec::with_capacity(n);
            for _ in 0..n {
                let r = rng.below(n.max(1));
                x.extend_from_slice(&data.x[r * d..(r + 1) * d]);
                y.push(data.y[r]);
            }
            let fc = ForestConfig {
                n_trees: cfg.trees.max(1),
                seed: rng.next_u64(),
                ..*base
            };
            Forest::fit(
                Dataset {
                    x: &x,
                    n_features: d,
                    y: &y,
                },
                n_classes,
                &fc,
            )
        })
        .collect()
}

/// The disagreement of each row given every member's class probabilities (`k` per row, the
/// members' outputs for the same rows).
pub fn scores(members: &[Vec<f64>], k: usize, how: Disagreement) -> Vec<f64> {
    let k = k.max(1);
    let m = members.len();
    let Some(first) = members.first() else {
        return Vec::new();
    };
    let rows = first.len() / k;
    let mut out = Vec::with_capacity(rows);
    let mut votes = vec![0usize; k];
    let mut mean = vec![0.0; k];
    for r in 0..rows {
        let at = |j: usize| &members[j][r * k..(r + 1) * k];
        match how {
            Disagreement::VoteEntropy => {
                votes.iter_mut().for_each(|v| *v = 0);
                for j in 0..m {
                    let p = at(j);
                    let mut best = 0;
                    for c in 1..k {
                        if p[c] > p[best] {
                            best = c;
                        }
                    }
                    votes[best] += 1;
                }
                out.push(
                    -votes
                        .iter()
                        .filter(|&&v| v > 0)
                        .map(|&v| {
                            let s = v as f64 / m as f64;
                            s * s.ln()
                        })
                        .sum::<f64>(),
                );
            }
            Disagreement::KlMax => {
                mean.iter_mut().for_each(|v| *v = 0.0);
                for j in 0..m {
                    for (a, b) in mean.iter_mut().zip(at(j)) {
                        *a += b / m as f64;
                    }
                }
                let mut worst = 0.0f64;
                for j in 0..m {
                    let kl: f64 = at(j)
                        .iter()
                        .zip(&mean)
                        .filter(|(p, q)| **p > 0.0 && **q > 0.0)
                        .map(|(p, q)| p * (p / q).ln())
                        .sum();
                    worst = worst.max(kl);
                }
                out.push(worst);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unanimous_rows_score_zero_and_split_votes_score_highest() {
        // Three members, two rows: all say class 1 on row 0; 2 vs 1 on row 1.
        let members = vec![
            vec![0.1, 0.9, 0.2, 0.8],
            vec![0.3, 0.7, 0.6, 0.4],
            vec![0.2, 0.8, 0.9, 0.1],
        ];
        let ve = scores(&members, 2, Disagreement::VoteEntropy);
        assert_eq!(ve[0], 0.0);
        let expected = -(2.0f64 / 3.0 * (2.0f64 / 3.0).ln() + 1.0 / 3.0 * (1.0f64 / 3.0).ln());
        assert!((ve[1] - expected).abs() < 1e-12);
        let kl = scores(&members, 2, Disagreement::KlMax);
        assert!(kl[1] > kl[0] && kl[0] > 0.0);
    }

    #[test]
    fn members_differ_and_are_reproducible() {
        let mut r = Rng::new(3, 0);
        let x: Vec<f64> = (0..200).map(|_| r.unit()).collect();
        let y: Vec<u32> = x.chunks(2).map(|p| (p[0] + p[1] > 1.0) as u32).collect();
        let data = Dataset {
            x: &x,
            n_features: 2,
            y: &y,
        };
        let cfg = CommitteeConfig::default();
        let a = fit(data, 2, &cfg, &ForestConfig::default(), 9).expect("fit");
        let b = fit(data, 2, &cfg, &ForestConfig::default(), 9).expect("fit");
        assert_eq!(a.len(), 5);
        let probe = [0.5, 0.49, 0.9, 0.9];
        let pa: Vec<Vec<f64>> = a.iter().map(|f| f.predict_proba(&probe).unwrap()).collect();
        let pb: Vec<Vec<f64>> = b.iter().map(|f| f.predict_proba(&probe).unwrap()).collect();
        assert_eq!(pa, pb);
        assert!(pa.windows(2).any(|w| w[0] != w[1]), "members are all alike");
    }
}
