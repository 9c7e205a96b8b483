//! The data a forest reads, prepared once and never changed.
//!
//! - [`Ranked`]: a training set ranked once per fit (one task per feature) and shared by every
//!   tree of it: each feature's rows in rank order, and each row's rank among the feature's
//!   distinct `f32` values.
//! - [`Prepared`]: a pool to predict, its rows reordered so that similar rows share groups of
//!   [`GROUP`], stored column-major, each value coded as its 16-bit rank among the pool's values
//!   of that feature (kept in `f32` when a feature has too many distinct values for 16 bits).
//!   A group's 64 values are then two cache lines, and a node's threshold becomes a rank cut
//!   ([`Ranks::cut`]): a rank is below the cut exactly when its value is at most the threshold,
//!   and NaN is above every cut, so rank-coded and `f32` pools give the same predictions.

use rayon::prelude::*;

use super::{Dataset, ForestError};

/// Rows per group in prediction: a node compares a group's 64 values at once (64 rather than
/// 32: about 8 % less time on a 24,000-row pool).
pub(super) const GROUP: usize = 64;

/// One bit per row of a group.
pub(super) type Mask = u64;

/// Rows to predict, ready for [`Forest::predict_proba_prepared`]: build it once for a pool that
/// is scored again and again (every round of active learning), since building costs a few sorts
/// of the pool (a few milliseconds for 24,000 rows). Keep one for the whole pool across
/// rounds and skip the rows already labelled when reading the scores.
///
/// The rows are reordered so that similar rows are neighbours (a k-d ordering on per-feature
/// ranks), stored column-major as 16-bit ranks (or `f32` when a feature has 65,535 distinct
/// values or more), in groups of 64. A tree passes a group down a node with two comparisons of
/// 32 values, and similar rows stay in the same groups deep into the tree, so a pool costs
/// about a seventh of the node visits of row-by-row prediction. Predictions come back in the
/// original row order.
///
/// [`Forest::predict_proba_prepared`]: super::Forest::predict_proba_prepared
#[derive(Debug, Clone, PartialEq)]
pub struct Prepared {
    pub(super) n_rows: usize,
    pub(super) n_features: usize,
    /// Rows padded to a whole number of groups.
    pub(super) stride: usize,
    /// `cols[f * stride + i]`: feature f of the i-th row in the prepared order (NaN padding);
    /// empty when the pool is [`Ranks`]-coded.
    pub(super) cols: Vec<f32>,
    /// The pool coded as ranks, when every feature has few enough distinct values.
    pub(super) ranks: Option<Ranks>,
    /// `order[i]`: the index in the input of the i-th row in the prepared order.
    pub(super) order: Vec<u32>,
}

/// A pool coded as 16-bit ranks: 32 ranks are one 64-byte line, compared with a node's cut in
/// one instruction (half the bytes and half the comparisons of `f32`).
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Ranks {
    /// `cols[f * stride + i]`: the rank of feature f of the i-th row among `levels[f]`
    /// ([`NAN_RANK`] for NaN and padding).
    pub(super) cols: Vec<u16>,
    /// Feature f's distinct values as `f32`, ascending (NaN left out; -0 and 0 are one value).
    pub(super) levels: Vec<Vec<f32>>,
    /// `coarse[f][i]` = `levels[f][COARSE * i]`: a short index into the levels, so that a cut
    /// is found in a few cached steps (one per node of every forest that scores the pool).
    coarse: Vec<Vec<f32>>,
}

/// Levels per step of [`Ranks::coarse`].
const COARSE: usize = 64;

/// The rank of NaN: above every cut, so NaN goes right as in the `f32` comparison.
const NAN_RANK: u16 = u16::MAX;

impl Ranks {
    /// `x` (row-major, `d` per row) in the `order` of a pool of `stride` rows, or `None` when
    /// a feature has more distinct values than ranks below [`NAN_RANK`].
    fn new(x: &[f64], d: usize, order: &[u32], stride: usize) -> Option<Ranks> {
        let per_feature: Vec<Option<(Vec<f32>, Vec<u16>)>> = (0..d)
            .into_par_iter()
            .map(|f| {
                let mut keyed: Vec<(f32, u32)> = order
                    .iter()
                    .enumerate()
                    .map(|(i, &r)| (x[r as usize * d + f] as f32, i as u32))
                    .filter(|(v, _)| !v.is_nan())
                    .collect();
                keyed.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
                let mut levels: Vec<f32> = Vec::new();
                let mut col = vec![NAN_RANK; stride];
                for &(v, i) in &keyed {
                    if levels.last() != Some(&v) {
                        levels.push(v);
                    }
                    col[i as usize] = (levels.len() - 1) as u16;
                }
                (levels.len() < NAN_RANK as usize).then_some((levels, col))
            })
            .collect();
        let mut cols = Vec::with_capacity(stride * d);
        let mut levels = Vec::with_capacity(d);
        for feature in per_feature {
            let (l, c) = feature?;
            levels.push(l);
            cols.extend(c);
        }
        let coarse = levels
            .iter()
            .map(|l| l.iter().step_by(COARSE).copied().collect())
            .collect();
        Some(Ranks {
            cols,
            levels,
            coarse,
        })
    }

    /// The cut of a split `x[feature] <= threshold`: rows go left exactly when their rank is
    /// below it.
    pub(super) fn cut(&self, feature: usize, threshold: f32) -> u16 {
        // Levels [COARSE * (c - 1), COARSE * c) hold the last one at or below the threshold.
        let c = self.coarse[feature].partition_point(|&l| l <= threshold);
        if c == 0 {
            return 0;
        }
        let from = COARSE * (c - 1);
        let levels = &self.levels[feature];
        let block = &levels[from..levels.len().min(from + COARSE)];
        (from + block.partition_point(|&l| l <= threshold)) as u16
    }
}

impl Prepared {
    /// The rows of `x` (row-major, `n_features` per row). Any value is accepted; NaN goes
    /// right at every split.
    pub fn new(x: &[f64], n_features: usize) -> Result<Self, ForestError> {
        if n_features == 0 || !x.len().is_multiple_of(n_features) {
            return Err(ForestError::Predict(format!(
                "{} values is not a whole number of {n_features}-feature rows",
                x.len()
            )));
        }
        let n_rows = x.len() / n_features;
        if n_rows > u32::MAX as usize / 2 {
            return Err(ForestError::Predict(format!(
                "{n_rows} rows; at most {} are supported",
                u32::MAX / 2
            )));
        }
        let order = kd_order(x, n_features, n_rows);
        let stride = n_rows.div_ceil(GROUP) * GROUP;
        let ranks = Ranks::new(x, n_features, &order, stride);
        let mut cols = Vec::new();
        if ranks.is_none() {
            cols = vec![f32::NAN; stride * n_features];
            for (i, &r) in order.iter().enumerate() {
                let row = &x[r as usize * n_features..(r as usize + 1) * n_features];
                for (f, &v) in row.iter().enumerate() {
                    cols[f * stride + i] = v as f32;
                }
            }
        }
        Ok(Prepared {
            n_rows,
            n_features,
            stride,
            cols,
            ranks,
            order,
        })
    }

    /// Number of rows.
    pub fn n_rows(&self) -> usize {
        self.n_rows
    }

    /// Number of features per row.
    pub fn n_features(&self) -> usize {
        self.n_features
    }
}

/// An order of the `n` rows of `x` in which neighbours are similar: split the rows at the median
/// of the feature whose ranks spread widest, recursively, down to groups of [`GROUP`].
fn kd_order(x: &[f64], d: usize, n: usize) -> Vec<u32> {
    // Each feature's ranks, from a sort of (order-preserving bits of the value, row).
    let by_feature: Vec<Vec<u32>> = (0..d)
        .into_par_iter()
        .map(|f| {
            let mut keyed: Vec<(u64, u32)> = (0..n)
                .map(|i| {
                    let bits = x[i * d + f].to_bits();
                    let key = if bits >> 63 == 1 {
                        !bits
                    } else {
                        bits | 1 << 63
                    };
                    (key, i as u32)
                })
                .collect();
            keyed.sort_unstable();
            let mut rank = vec![0u32; n];
            for (r, &(_, i)) in keyed.iter().enumerate() {
                rank[i as usize] = r as u32;
            }
            rank
        })
        .collect();
    let mut rank = vec![0u32; n * d];
    for (f, ranks) in by_feature.iter().enumerate() {
        for (i, &r) in ranks.iter().enumerate() {
            rank[i * d + f] = r;
        }
    }
    let mut order: Vec<u32> = (0..n as u32).collect();
    let mut stack = vec![(0usize, n)];
    while let Some((a, b)) = stack.pop() {
        if b - a <= GROUP {
            continue;
        }
        let part = &mut order[a..b];
        let mut widest = (0usize, 0u32);
        for f in 0..d {
            let (lo, hi) = part.iter().fold((u32::MAX, 0u32), |(lo, hi), &i| {
                let r = rank[i as usize * d + f];
                (lo.min(r), hi.max(r))
            });
            if hi - lo > widest.1 {
                widest = (f, hi - lo);
            }
        }
        // Split at a whole number of groups, so that groups never straddle two cells.
        let half = ((b - a) / 2).div_ceil(GROUP) * GROUP;
        let f = widest.0;
        part.select_nth_unstable_by_key(half, |&i| rank[i as usize * d + f]);
        stack.push((a, a + half));
        stack.push((a + half, b));
    }
    order
}

/// The training set, ranked once per fit and shared by all trees.
pub(super) struct Ranked<'a> {
    pub(super) n: usize,
    pub(super) d: usize,
    pub(super) y: &'a [u32],
    /// `rank[f * n + row]`: the row's position among feature f's distinct values.
    pub(super) rank: Vec<u32>,
    /// Feature f's distinct values, ascending.
    pub(super) values: Vec<Vec<f32>>,
    /// `order[f * n ..][..n]`: the rows sorted by feature f (ties by row).
    pub(super) order: Vec<u32>,
    /// `xv[f * n + row]`: the row's value of feature f as `f32`.
    pub(super) xv: Vec<f32>,
}

impl<'a> Ranked<'a> {
    pub(super) fn new(data: Dataset<'a>) -> Self {
        let (n, d) = (data.y.len(), data.n_features);
        // One feature per task: (ranks by row, rows in order, distinct values).
        let per_feature: Vec<(Vec<u32>, Vec<u32>, Vec<f32>)> = (0..d)
            .into_par_iter()
            .map(|f| {
                let mut col: Vec<(f32, u32)> = (0..n)
                    .map(|i| (data.x[i * d + f] as f32, i as u32))
                    .collect();
                col.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                let mut rank = vec![0u32; n];
                let mut vals: Vec<f32> = Vec::new();
                for &(v, i) in &col {
                    if vals.last() != Some(&v) {
                        vals.push(v);
                    }
                    rank[i as usize] = (vals.len() - 1) as u32;
                }
                (rank, col.into_iter().map(|c| c.1).collect(), vals)
            })
            .collect();
        let mut rank = Vec::with_capacity(n * d);
        let mut order = Vec::with_capacity(n * d);
        let mut values = Vec::with_capacity(d);
        let mut xv = Vec::with_capacity(n * d);
        for (r, o, v) in per_feature {
            xv.extend(r.iter().map(|&r| v[r as usize]));
            rank.extend(r);
            order.extend(o);
            values.push(v);
        }
        Ranked {
            n,
            d,
            y: data.y,
            rank,
            values,
            order,
            xv,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::forest::tests::circle;
    use crate::learn::forest::{Forest, ForestConfig, LEAF};

    #[test]
    fn a_rank_coded_pool_predicts_the_bits_of_an_f32_pool() {
        let (x, y) = circle(500, 21);
        let data = Dataset {
            x: &x,
            n_features: 4,
            y: &y,
        };
        let f = Forest::fit(data, 2, &ForestConfig::default()).unwrap();
        // Ties, both zeros, NaN, infinities and values on the trees' thresholds.
        let (mut pool, _) = circle(3001, 22);
        pool.iter_mut()
            .step_by(3)
            .for_each(|v| *v = (*v * 4.0).round() / 4.0);
        pool[0] = f64::NAN;
        pool[1] = -0.0;
        pool[2] = 0.0;
        pool[5] = f64::INFINITY;
        pool[10] = f64::NEG_INFINITY;
        for (i, nd) in f.trees[0]
            .nodes
            .iter()
            .filter(|n| n.feature != LEAF)
            .enumerate()
        {
            pool[(100 + i) * 4 + nd.feature as usize] = nd.threshold as f64;
        }
        let ranked = Prepared::new(&pool, 4).unwrap();
        assert!(ranked.ranks.is_some() && ranked.cols.is_empty());
        let mut plain = ranked.clone();
        plain.ranks = None;
        plain.cols = vec![f32::NAN; plain.stride * 4];
        for (i, &r) in plain.order.iter().enumerate() {
            for f in 0..4 {
                plain.cols[f * plain.stride + i] = pool[r as usize * 4 + f] as f32;
            }
        }
        assert_eq!(
            f.predict_proba_prepared(&ranked).unwrap(),
            f.predict_proba_prepared(&plain).unwrap()
        );
        // Every cut splits the levels exactly where the threshold does.
        let r = ranked.ranks.as_ref().unwrap();
        for nd in f
            .trees
            .iter()
            .flat_map(|t| &t.nodes)
            .filter(|n| n.feature != LEAF)
        {
            let levels = &r.levels[nd.feature as usize];
            let cut = r.cut(nd.feature as usize, nd.threshold) as usize;
            assert!(levels[..cut].iter().all(|&l| l <= nd.threshold));
            assert!(levels[cut..].iter().all(|&l| l > nd.threshold));
        }
    }

    #[test]
    fn a_pool_with_too_many_distinct_values_is_kept_in_f32() {
        let n = NAN_RANK as usize + 10;
        let pool: Vec<f64> = (0..n).map(|i| i as f64 * 1e-3).collect();
        let p = Prepared::new(&pool, 1).unwrap();
        assert!(p.ranks.is_none() && p.cols.len() == p.stride);
        let x: Vec<f64> = (0..200).map(|i| i as f64 * 0.5).collect();
        let y: Vec<u32> = (0..200).map(|i| (i % 7 < 3) as u32).collect();
        let data = Dataset {
            x: &x,
            n_features: 1,
            y: &y,
        };
        let f = Forest::fit(data, 2, &ForestConfig::default()).unwrap();
        let got = f.predict_proba_prepared(&p).unwrap();
        let want = f.predict_proba_rows(&pool[..64]);
        assert_eq!(&got[..128], &want[..]);
    }
}
