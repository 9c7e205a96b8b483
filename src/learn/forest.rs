//! A Random Forest classifier with scikit-learn's default semantics and `predict_proba`
//! (DESIGN.md §7).
//!
//! smartcore 0.7's forest has no class probabilities, which uncertainty sampling needs, so the
//! forest is written here, following `sklearn.ensemble.RandomForestClassifier` with its defaults:
//! 100 trees; each tree grown on a bootstrap sample of n rows drawn with replacement (as
//! scikit-learn does, through per-row weights = draw counts); Gini impurity; unlimited depth,
//! `min_samples_split` 2 and `min_samples_leaf` 1 counted in distinct rows; at each node features
//! are drawn at random without replacement until ⌊√d⌋ non-constant ones have been tried; the best
//! split maximises the weighted impurity decrease (the first best wins), with the threshold at the
//! midpoint of two consecutive distinct values; a leaf holds its weighted class fractions, and
//! `predict_proba` is the mean of the trees' leaf fractions.
//!
//! Like scikit-learn, the forest works on `f32` features: inputs are rounded to `f32` (values that
//! become equal are one value), two values closer than 1e-7 are not split apart, and thresholds
//! are `f32` midpoints, chosen so that a training row goes left exactly when its rank is at most
//! the split's.
//!
//! How it is fast (one round of active learning refits 100 trees on ~800 rows and scores a pool of
//! ~24,000):
//! - Fitting ranks every column once per fit (one task per feature); each tree then keeps, for
//!   every feature, its sampled rows in rank order and splits those lists stably at each node,
//!   so no node ever sorts. Only a child that may still be split gets its lists (two classes
//!   know each child's weights, so a child that is pure or too small to split is skipped), and
//!   each side is written to scratch rather than in place (stores into the list being read
//!   stall its loads). The split search reads prefix weights off the lists (two-class fast
//!   path, no division) with the running best in registers and the threshold computed once per
//!   feature. The tree builder is compiled twice more, for AVX-512 and for AVX2, chosen at run
//!   time: the split search scores 8 positions at a time, and the lists are split 16 rows at a
//!   time by masked compression ([`super::grow_avx512`]) or 8 at a time by a table of
//!   permutations ([`super::grow_avx2`]); every build grows the same trees (tested).
//! - Predicting pushes the whole pool down each tree at once, in groups of 64 rows: a node
//!   compares a group's 32 values (column-major `f32`) with its threshold in one go and passes
//!   each child a bit mask of the rows going there; a leaf adds its value to the rows of its
//!   mask. A [`Prepared`] pool orders its rows so that similar rows share groups, and codes each
//!   value as its 16-bit rank among the pool's values of that feature (a node's threshold
//!   becomes a rank cut once per forest), so that a group's 64 values are two cache lines and two
//!   comparisons; build it once and reuse it every round ([`Forest::predict_proba_prepared`]).
//!   The loop is compiled for AVX-512 (two 32-lane comparisons straight into mask registers,
//!   eight 8-lane masked adds per leaf) or AVX2 (four 16-lane comparisons packed into a byte
//!   mask, sixteen 4-lane adds per leaf), chosen at run time; every build gives the same bits,
//!   and so does a pool with too many distinct values for 16 bits, kept in `f32`.
//!
//! Determinism: tree `i` draws only from the stream (seed, i) of [`super::rng::Rng`], and every
//! row's probabilities are summed the same way by every walk: over four fixed blocks of
//! consecutive trees, each in index order, then the blocks in order (the blocks are the tasks
//! of the pool walk; the row walk sums alike). So the forest and its predictions are the same
//! bit for bit whatever the number of threads (rayon).

use std::path::Path;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::rng::Rng;
#[cfg(target_arch = "x86_64")]
use super::{grow_avx2, grow_avx512};

/// What can go wrong fitting or loading a forest.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ForestError {
    /// The training data is unusable.
    #[error("cannot fit a forest: {0}")]
    Data(String),
    /// Prediction input does not match the model.
    #[error("cannot predict: {0}")]
    Predict(String),
    /// A model file could not be read or written.
    #[error("{path}: {what}")]
    File {
        /// The file.
        path: String,
        /// What went wrong.
        what: String,
    },
}

/// How many features each split considers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum MaxFeatures {
    /// ⌊√d⌋ (at least 1): scikit-learn's default for classifiers.
    Sqrt,
    /// All d features.
    All,
    /// A fixed number (clamped to 1..=d).
    Count(usize),
}

/// Forest settings (defaults: scikit-learn's).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ForestConfig {
    /// Number of trees.
    pub n_trees: usize,
    /// Features tried per split.
    pub max_features: MaxFeatures,
    /// A node with fewer distinct rows is a leaf.
    pub min_samples_split: usize,
    /// Each child keeps at least this many distinct rows.
    pub min_samples_leaf: usize,
    /// Depth limit (`None`: unlimited).
    pub max_depth: Option<usize>,
    /// Grow each tree on a bootstrap sample (else on all rows).
    pub bootstrap: bool,
    /// The seed: tree i draws from stream (seed, i).
    pub seed: u64,
}

impl Default for ForestConfig {
    fn default() -> Self {
        ForestConfig {
            n_trees: 100,
            max_features: MaxFeatures::Sqrt,
            min_samples_split: 2,
            min_samples_leaf: 1,
            max_depth: None,
            bootstrap: true,
            seed: 0,
        }
    }
}

/// Two values closer than this are one value (scikit-learn's `FEATURE_THRESHOLD`).
const FEATURE_THRESHOLD: f64 = 1e-7;

/// `Node::feature` of a leaf.
const LEAF: u32 = u32::MAX;

/// One node, in depth-first order (a split's left child is the node after it).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct Node {
    /// The split's feature, or [`LEAF`].
    feature: u32,
    /// Rows with `x[feature] <= threshold` go left (NaN goes right).
    threshold: f32,
    /// A split's right child; a leaf's index into [`Tree::values`] (in units of `n_classes`).
    next: u32,
}

/// The forest's trees are summed in this many blocks (see [`Forest::tree_block`]): enough for
/// two threads to share four tasks.
const TREE_BLOCKS: usize = 4;

/// At most this many rows are predicted row by row (see [`Forest::predict_proba`]).
const SMALL_BATCH: usize = 64;

/// One fitted tree.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Tree {
    nodes: Vec<Node>,
    /// Leaf class fractions, `n_classes` per leaf.
    values: Vec<f64>,
}

/// A fitted forest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Forest {
    n_features: usize,
    n_classes: usize,
    config: ForestConfig,
    trees: Vec<Tree>,
}

/// Training rows: `x` row-major with `n_features` columns, `y` class indices.
#[derive(Debug, Clone, Copy)]
pub struct Dataset<'a> {
    /// Feature values, row-major.
    pub x: &'a [f64],
    /// Number of columns.
    pub n_features: usize,
    /// Class of each row, 0..n_classes.
    pub y: &'a [u32],
}

/// Rows per group in prediction: a node compares a group's 64 values at once (64 rather than
/// 32: about 8 % less time on a 24,000-row pool, as measured in session 9).
const GROUP: usize = 64;

/// One bit per row of a group.
type Mask = u64;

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
#[derive(Debug, Clone, PartialEq)]
pub struct Prepared {
    n_rows: usize,
    n_features: usize,
    /// Rows padded to a whole number of groups.
    stride: usize,
    /// `cols[f * stride + i]`: feature f of the i-th row in the prepared order (NaN padding);
    /// empty when the pool is [`Ranks`]-coded.
    cols: Vec<f32>,
    /// The pool coded as ranks, when every feature has few enough distinct values.
    ranks: Option<Ranks>,
    /// `order[i]`: the index in the input of the i-th row in the prepared order.
    order: Vec<u32>,
}

/// A pool coded as 16-bit ranks: 32 ranks are one 64-byte line, compared with a node's cut in
/// one instruction (half the bytes and half the comparisons of `f32`).
#[derive(Debug, Clone, PartialEq)]
struct Ranks {
    /// `cols[f * stride + i]`: the rank of feature f of the i-th row among `levels[f]`
    /// ([`NAN_RANK`] for NaN and padding).
    cols: Vec<u16>,
    /// Feature f's distinct values as `f32`, ascending (NaN left out; -0 and 0 are one value).
    levels: Vec<Vec<f32>>,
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
    fn cut(&self, feature: usize, threshold: f32) -> u16 {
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
struct Ranked<'a> {
    n: usize,
    d: usize,
    y: &'a [u32],
    /// `rank[f * n + row]`: the row's position among feature f's distinct values.
    rank: Vec<u32>,
    /// Feature f's distinct values, ascending.
    values: Vec<Vec<f32>>,
    /// `order[f * n ..][..n]`: the rows sorted by feature f (ties by row).
    order: Vec<u32>,
    /// `xv[f * n + row]`: the row's value of feature f as `f32`.
    xv: Vec<f32>,
}

impl<'a> Ranked<'a> {
    fn new(data: Dataset<'a>) -> Self {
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

/// A node still to grow: its rows at `[start, end)` of every feature's list, its depth, and the
/// parent's child slot to patch (parent node, is the right child), and for two classes its
/// (total, class 1) weights, known from the parent's split.
type Pending = (usize, usize, usize, Option<(u32, bool)>, Option<(f64, f64)>);

/// The best split found so far at a node.
#[derive(Clone, Copy)]
struct Best {
    /// Impurity-decrease proxy as a fraction num / den (compared without dividing).
    num: f64,
    den: f64,
    feature: usize,
    /// Rows going left (a prefix of the feature's sorted list).
    left: usize,
    threshold: f32,
    /// For two classes: the (total, class 1) weights going left.
    left_weights: Option<(f64, f64)>,
}

/// Scratch of one tree's growth.
struct Grow<'r, 'a> {
    data: &'r Ranked<'a>,
    n_classes: usize,
    cfg: ForestConfig,
    mtry: usize,
    /// Bootstrap draw count of each row.
    weight: Vec<f64>,
    /// (`weight`, `weight` if the row is class 1 else 0): the binary fast path.
    pairs: Vec<[f64; 2]>,
    /// 2 × `weight` + 1 if the row is class 1: the same, packed for the AVX-512 search.
    wy: Vec<i32>,
    /// Distinct rows in the sample.
    m: usize,
    /// `lists[f * m ..][..m]`: the sampled rows sorted by feature f; a node owns the same range
    /// of every feature's list.
    lists: Vec<u32>,
    /// Whether each row goes left at the node being split (0 or 1; 3 bytes of slack for the
    /// AVX-512 partition's 4-byte gathers).
    goes_left: Vec<u8>,
    scratch: Vec<u32>,
    rng: Rng,
    tree: Tree,
    features: Vec<usize>,
    counts: Vec<f64>,
    left_counts: Vec<f64>,
}

impl Grow<'_, '_> {
    fn counts(&mut self, a: usize, b: usize) {
        self.counts.iter_mut().for_each(|v| *v = 0.0);
        for &i in &self.lists[a..b] {
            self.counts[self.data.y[i as usize] as usize] += self.weight[i as usize];
        }
    }

    fn leaf(&mut self) -> u32 {
        let total: f64 = self.counts.iter().sum();
        let value = (self.tree.values.len() / self.n_classes) as u32;
        self.tree.values.extend(
            self.counts
                .iter()
                .map(|c| if total > 0.0 { c / total } else { 0.0 }),
        );
        self.tree.nodes.push(Node {
            feature: LEAF,
            threshold: 0.0,
            next: value,
        });
        (self.tree.nodes.len() - 1) as u32
    }

    /// The split of `list` (rows sorted by `f`) between positions `p - 1` and `p`, if the two
    /// values are far enough apart: its `f32` threshold.
    fn threshold(&self, f: usize, r_prev: u32, r: u32) -> Option<f32> {
        let vals = &self.data.values[f];
        let (xv, xn) = (vals[r_prev as usize], vals[r as usize]);
        if (xn as f64) <= xv as f64 + FEATURE_THRESHOLD {
            return None;
        }
        let mid = (xv as f64 / 2.0 + xn as f64 / 2.0) as f32;
        Some(if mid >= xn || !mid.is_finite() {
            xv
        } else {
            mid
        })
    }

    /// Scan feature `f`'s list over `[a, b)` for a better split than `best` (two classes).
    ///
    /// The running best is kept in registers and its threshold computed once at the end: a
    /// candidate must still have values far enough apart to count, as in [`Grow::threshold`].
    #[inline(always)]
    fn scan_binary<const KERNELS: u8>(
        &self,
        f: usize,
        a: usize,
        b: usize,
        best: &mut Option<Best>,
    ) {
        let n = self.data.n;
        let list = &self.lists[f * self.m + a..f * self.m + b];
        let rank = &self.data.rank[f * n..(f + 1) * n];
        let vals = &self.data.values[f];
        let pairs = &self.pairs[..];
        let min_leaf = self.cfg.min_samples_leaf.max(1);
        let (pw, p1) = (self.counts[0] + self.counts[1], self.counts[1]);
        let len = list.len();
        #[cfg(target_arch = "x86_64")]
        if KERNELS != PORTABLE && len >= grow_avx512::SHORT && pw <= grow_avx512::EXACT_WEIGHT {
            let incoming = best.map_or((-1.0, 1.0), |bs| (bs.num, bs.den));
            let xv = &self.data.xv[f * n..(f + 1) * n];
            let node = (pw, p1);
            // SAFETY: `KERNELS` is only set by `grow_tree_avx2` and `grow_tree_avx512`, which
            // have the features; the list holds rows of this fit; the node's weight is small
            // enough.
            let found = unsafe {
                if KERNELS == AVX512 {
                    grow_avx512::scan_binary(
                        list,
                        &self.wy,
                        xv,
                        node,
                        min_leaf,
                        FEATURE_THRESHOLD,
                        incoming,
                    )
                } else {
                    grow_avx2::scan_binary(
                        list,
                        &self.wy,
                        xv,
                        node,
                        min_leaf,
                        FEATURE_THRESHOLD,
                        incoming,
                    )
                }
            };
            if let Some(s) = found
                && let Some(threshold) =
                    self.threshold(f, rank[list[s.p - 1] as usize], rank[list[s.p] as usize])
            {
                *best = Some(Best {
                    num: s.num,
                    den: s.den,
                    feature: f,
                    left: s.p,
                    threshold,
                    left_weights: Some((s.lw, s.l1)),
                });
            }
            return;
        }
        // Any candidate beats the sentinel -1 / 1 (its num is >= 0, its den > 0).
        let (mut bnum, mut bden) = best.map_or((-1.0, 1.0), |bs| (bs.num, bs.den));
        // The winner of this scan: its position (0: none), ranks either side, left weights.
        let (mut bp, mut brp, mut br, mut blw, mut bl1) = (0usize, 0u32, 0u32, 0.0, 0.0);
        let (mut lw, mut l1) = (0.0f64, 0.0f64);
        let mut r_prev = rank[list[0] as usize];
        for p in 1..len {
            let [w, w1] = pairs[list[p - 1] as usize];
            lw += w;
            l1 += w1;
            let r = rank[list[p] as usize];
            let rp = r_prev;
            r_prev = r;
            let wr = pw - lw;
            // A split between distinct values, each side at least `min_leaf` rows and some
            // weight (evaluated without branches: ties are frequent and unpredictable).
            let valid =
                (r != rp) & (p >= min_leaf) & (len - p >= min_leaf) & (lw > 0.0) & (wr > 0.0);
            let (l0, r1) = (lw - l1, p1 - l1);
            let r0 = wr - r1;
            // (l0² + l1²) / lw + (r0² + r1²) / wr, as a fraction.
            let num = (l0 * l0 + l1 * l1) * wr + (r0 * r0 + r1 * r1) * lw;
            let den = lw * wr;
            if valid
                && num * bden > bnum * den
                && (vals[r as usize] as f64) > vals[rp as usize] as f64 + FEATURE_THRESHOLD
            {
                (bnum, bden, bp, brp, br, blw, bl1) = (num, den, p, rp, r, lw, l1);
            }
        }
        if bp > 0
            && let Some(threshold) = self.threshold(f, brp, br)
        {
            *best = Some(Best {
                num: bnum,
                den: bden,
                feature: f,
                left: bp,
                threshold,
                left_weights: Some((blw, bl1)),
            });
        }
    }

    /// Scan feature `f`'s list over `[a, b)` for a better split than `best` (any classes).
    #[inline(always)]
    fn scan_general(&mut self, f: usize, a: usize, b: usize, best: &mut Option<Best>) {
        let n = self.data.n;
        let min_leaf = self.cfg.min_samples_leaf.max(1);
        let parent_w: f64 = self.counts.iter().sum();
        let len = b - a;
        self.left_counts.iter_mut().for_each(|v| *v = 0.0);
        let mut lw = 0.0;
        let at = |g: &Self, p: usize| g.lists[f * g.m + a + p] as usize;
        let mut r_prev = self.data.rank[f * n + at(self, 0)];
        for p in 1..len {
            let i = at(self, p - 1);
            let w = self.weight[i];
            self.left_counts[self.data.y[i] as usize] += w;
            lw += w;
            let r = self.data.rank[f * n + at(self, p)];
            if r == r_prev {
                continue;
            }
            let rp = r_prev;
            r_prev = r;
            if p < min_leaf || len - p < min_leaf {
                continue;
            }
            let wr = parent_w - lw;
            if lw <= 0.0 || wr <= 0.0 {
                continue;
            }
            let (mut sl, mut sr) = (0.0, 0.0);
            for (cl, cp) in self.left_counts.iter().zip(&self.counts) {
                sl += cl * cl;
                let cr = cp - cl;
                sr += cr * cr;
            }
            let (num, den) = (sl * wr + sr * lw, lw * wr);
            if best.is_none_or(|bs| num * bs.den > bs.num * den)
                && let Some(threshold) = self.threshold(f, rp, r)
            {
                *best = Some(Best {
                    num,
                    den,
                    feature: f,
                    left: p,
                    threshold,
                    left_weights: None,
                });
            }
        }
    }

    /// The best split of the node at `[a, b)`, or `None`.
    #[inline(always)]
    fn best_split<const KERNELS: u8>(&mut self, a: usize, b: usize) -> Option<Best> {
        let d = self.data.d;
        let n = self.data.n;
        let mut best = None;
        let mut tried = 0usize;
        // Features in a random order (Fisher–Yates as we go), until `mtry` non-constant ones.
        self.features.clear();
        self.features.extend(0..d);
        for drawn in 0..d {
            if tried >= self.mtry {
                break;
            }
            let j = drawn + self.rng.below(d - drawn);
            self.features.swap(drawn, j);
            let f = self.features[drawn];
            let list = &self.lists[f * self.m + a..f * self.m + b];
            let vals = &self.data.values[f];
            let lo = vals[self.data.rank[f * n + list[0] as usize] as usize];
            let hi = vals[self.data.rank[f * n + list[list.len() - 1] as usize] as usize];
            if hi as f64 <= lo as f64 + FEATURE_THRESHOLD {
                continue; // constant here: does not count toward mtry
            }
            tried += 1;
            if self.n_classes == 2 {
                self.scan_binary::<KERNELS>(f, a, b, &mut best);
            } else {
                self.scan_general(f, a, b, &mut best);
            }
        }
        best
    }

    /// Whether a two-class node of `rows` distinct rows at `depth`, with (total, class 1)
    /// weights `known`, may be split: the leaf test of [`Grow::grow`].
    fn may_split(&self, rows: usize, depth: usize, (w, w1): (f64, f64)) -> bool {
        let pure = ((w - w1 > 0.0) as u8 + (w1 > 0.0) as u8) <= 1;
        !(pure
            || self.cfg.max_depth.is_some_and(|m| depth >= m)
            || rows < self.cfg.min_samples_split.max(2)
            || rows < 2 * self.cfg.min_samples_leaf.max(1))
    }

    /// Split every feature's list over `[a, b)` stably: the rows of `best` going left first.
    /// Only the children that may still be split need their lists (`need`: left, right); a
    /// child that will be a leaf never reads them.
    #[inline(always)]
    fn partition<const KERNELS: u8>(
        &mut self,
        a: usize,
        b: usize,
        best: &Best,
        need: (bool, bool),
    ) {
        let m = self.m;
        let f = best.feature;
        if !need.0 && !need.1 {
            return;
        }
        let chosen = &self.lists[f * m + a..f * m + b];
        for (p, &i) in chosen.iter().enumerate() {
            self.goes_left[i as usize] = (p < best.left) as u8;
        }
        let goes_left = &self.goes_left;
        let split = best.left;
        for g in (0..self.data.d).filter(|&g| g != f) {
            let list = &mut self.lists[g * m + a..g * m + b];
            #[cfg(target_arch = "x86_64")]
            if KERNELS != PORTABLE {
                // SAFETY: `KERNELS` is only set by `grow_tree_avx2` and `grow_tree_avx512`,
                // which have the features; `goes_left` has a byte per row and 3 of slack; the
                // scratch is long enough.
                unsafe {
                    if KERNELS == AVX512 {
                        grow_avx512::partition(list, goes_left, &mut self.scratch, split, need)
                    } else {
                        grow_avx2::partition(list, goes_left, &mut self.scratch, split, need)
                    }
                };
                continue;
            }
            match need {
                (true, false) => {
                    // The left rows, kept in order at the front; the rest is never read.
                    let mut l = 0;
                    for p in 0..list.len() {
                        let i = list[p];
                        list[l] = i;
                        l += goes_left[i as usize] as usize;
                    }
                }
                (false, true) => {
                    // The right rows, kept in order at the back (written from the end).
                    // Writes stay at or after the read position, so nothing unread is lost.
                    let mut r = list.len();
                    for p in (0..list.len()).rev() {
                        let i = list[p];
                        list[r - 1] = i;
                        r -= (goes_left[i as usize] ^ 1) as usize;
                        if r == split {
                            break;
                        }
                    }
                }
                _ => {
                    // Both sides into scratch (not in place: stores into the list being read
                    // stall its loads), then back.
                    let (left, right) = self.scratch.split_at_mut(m + 1);
                    let (left, right) = (&mut left[..b - a + 1], &mut right[..b - a + 1]);
                    let (mut l, mut r) = (0, 0);
                    for &i in list.iter() {
                        let go = goes_left[i as usize] as usize;
                        left[l] = i;
                        right[r] = i;
                        l += go;
                        r += 1 - go;
                    }
                    list[..l].copy_from_slice(&left[..l]);
                    list[l..].copy_from_slice(&right[..r]);
                }
            }
        }
    }

    #[inline(always)]
    fn grow<const KERNELS: u8>(&mut self) {
        let mut stack: Vec<Pending> = vec![(0, self.m, 0, None, None)];
        while let Some((a, b, depth, parent, known)) = stack.pop() {
            match known {
                Some((w, w1)) => self.counts.copy_from_slice(&[w - w1, w1]),
                None => self.counts(a, b),
            }
            let n = b - a;
            let pure = self.counts.iter().filter(|&&c| c > 0.0).count() <= 1;
            let deep = self.cfg.max_depth.is_some_and(|m| depth >= m);
            let split = if pure
                || deep
                || n < self.cfg.min_samples_split.max(2)
                || n < 2 * self.cfg.min_samples_leaf.max(1)
            {
                None
            } else {
                self.best_split::<KERNELS>(a, b)
            };
            let node = match split {
                None => self.leaf(),
                Some(best) => {
                    let known_children = best.left_weights.map(|(lw, l1)| {
                        let (pw, p1) = (self.counts[0] + self.counts[1], self.counts[1]);
                        ((lw, l1), (pw - lw, p1 - l1))
                    });
                    // Without known weights (more than two classes) a leaf counts its rows
                    // from the lists, so both children need them.
                    let need = match known_children {
                        Some((l, r)) => (
                            self.may_split(best.left, depth + 1, l),
                            self.may_split(n - best.left, depth + 1, r),
                        ),
                        None => (true, true),
                    };
                    self.partition::<KERNELS>(a, b, &best, need);
                    self.tree.nodes.push(Node {
                        feature: best.feature as u32,
                        threshold: best.threshold,
                        next: 0,
                    });
                    let id = (self.tree.nodes.len() - 1) as u32;
                    // Right pushed first so the left subtree is numbered first.
                    let m = a + best.left;
                    let (right, left) = match best.left_weights {
                        Some((lw, l1)) => {
                            let (pw, p1) = (self.counts[0] + self.counts[1], self.counts[1]);
                            (Some((pw - lw, p1 - l1)), Some((lw, l1)))
                        }
                        None => (None, None),
                    };
                    stack.push((m, b, depth + 1, Some((id, true)), right));
                    stack.push((a, m, depth + 1, Some((id, false)), left));
                    id
                }
            };
            if let Some((p, true)) = parent {
                self.tree.nodes[p as usize].next = node;
            }
        }
    }
}

/// A group's rows at a node: the group and a mask of its rows (bit j: the group's row j).
type Rows = (u32, Mask);

/// Reusable buffers of one prediction task.
#[derive(Default)]
struct Scratch {
    /// The row lists of the nodes pending on `stack`, one after another (a node's children are
    /// written after its list; popping a node drops every list after its own).
    lists: Vec<Rows>,
    /// Pending nodes: (node, start, end) of their lists.
    stack: Vec<(u32, usize, usize)>,
}

/// Which of a group's `values` are `<= threshold` (NaN is not), one bit each.
#[inline(always)]
fn mask_le(values: &[f32; GROUP], threshold: f32) -> Mask {
    let mut m: Mask = 0;
    for (j, &v) in values.iter().enumerate() {
        m |= ((v <= threshold) as Mask) << j;
    }
    m
}

/// The two group-wide steps of prediction: which rows of a group go left, and adding a leaf's value
/// to the rows of a mask. Implementations give the same bits.
trait GroupOps {
    fn mask_le(values: &[f32; GROUP], threshold: f32) -> Mask;
    /// Which of a group's ranks are below `cut`, one bit each.
    fn mask_lt(ranks: &[u16; GROUP], cut: u16) -> Mask;
    fn add_masked(out: &mut [f64; GROUP], m: Mask, v: f64);
    /// One more vote for the rows of `m`.
    fn count_masked(votes: &mut [u16; GROUP], m: Mask);
}

/// Plain Rust, vectorised by the compiler.
struct Portable;

impl GroupOps for Portable {
    #[inline(always)]
    fn mask_le(values: &[f32; GROUP], threshold: f32) -> Mask {
        mask_le(values, threshold)
    }

    #[inline(always)]
    fn mask_lt(ranks: &[u16; GROUP], cut: u16) -> Mask {
        let mut m: Mask = 0;
        for (j, &r) in ranks.iter().enumerate() {
            m |= ((r < cut) as Mask) << j;
        }
        m
    }

    #[inline(always)]
    fn add_masked(out: &mut [f64; GROUP], m: Mask, v: f64) {
        for (j, o) in out.iter_mut().enumerate() {
            *o += if (m >> j) & 1 == 1 { v } else { 0.0 };
        }
    }

    #[inline(always)]
    fn count_masked(votes: &mut [u16; GROUP], m: Mask) {
        for (j, o) in votes.iter_mut().enumerate() {
            *o += ((m >> j) & 1) as u16;
        }
    }
}

/// AVX-512: 16- or 32-lane comparisons into mask registers, 8-lane masked adds. Skipping a
/// row instead of adding 0.0 gives the same bits: sums start at +0.0 and only grow.
#[cfg(target_arch = "x86_64")]
struct Avx512;

#[cfg(target_arch = "x86_64")]
impl GroupOps for Avx512 {
    #[inline(always)]
    fn mask_le(values: &[f32; GROUP], threshold: f32) -> Mask {
        use std::arch::x86_64::*;
        // SAFETY: only called from `add_to_avx512`, which requires AVX-512 F/BW/VL; the loads
        // read 4 × 16 values of a 64-value array.
        unsafe {
            let t = _mm512_set1_ps(threshold);
            let mut m: Mask = 0;
            for c in 0..GROUP / 16 {
                let v = _mm512_loadu_ps(values.as_ptr().add(16 * c));
                m |= (_mm512_cmp_ps_mask::<_CMP_LE_OQ>(v, t) as Mask) << (16 * c);
            }
            m
        }
    }

    #[inline(always)]
    fn mask_lt(ranks: &[u16; GROUP], cut: u16) -> Mask {
        use std::arch::x86_64::*;
        // SAFETY: as above (BW for 16-bit lanes); two loads of 32 ranks of a 64-rank array.
        unsafe {
            let c = _mm512_set1_epi16(cut as i16);
            let a = _mm512_loadu_si512(ranks.as_ptr() as *const __m512i);
            let b = _mm512_loadu_si512(ranks.as_ptr().add(32) as *const __m512i);
            (_mm512_cmplt_epu16_mask(a, c) as Mask) | (_mm512_cmplt_epu16_mask(b, c) as Mask) << 32
        }
    }

    #[inline(always)]
    fn add_masked(out: &mut [f64; GROUP], m: Mask, v: f64) {
        use std::arch::x86_64::*;
        // SAFETY: as above; the loads and stores cover 8 × 8 values of a 64-value array.
        unsafe {
            let v = _mm512_set1_pd(v);
            for c in 0..GROUP / 8 {
                let p = out.as_mut_ptr().add(8 * c);
                let o = _mm512_loadu_pd(p);
                let s = _mm512_mask_add_pd(o, (m >> (8 * c)) as u8, o, v);
                _mm512_storeu_pd(p, s);
            }
        }
    }

    #[inline(always)]
    fn count_masked(votes: &mut [u16; GROUP], m: Mask) {
        use std::arch::x86_64::*;
        // SAFETY: as above (BW for 16-bit lanes); two loads and stores of 32 of the 64 counts.
        unsafe {
            for c in 0..GROUP / 32 {
                let p = votes.as_mut_ptr().add(32 * c) as *mut __m512i;
                let o = _mm512_loadu_si512(p as *const __m512i);
                let k = (m >> (32 * c)) as u32;
                _mm512_storeu_si512(p, _mm512_mask_add_epi16(o, k, o, _mm512_set1_epi16(1)));
            }
        }
    }
}

/// AVX2: 8- or 16-lane comparisons packed into a byte mask, 4-lane adds of the leaf value or
/// 0.0 (the portable loop adds 0.0 too, so the bits are the same). The compiler's own
/// vectorisation of the portable bit loops widens every lane to 64 bits, and was 4× slower.
#[cfg(target_arch = "x86_64")]
struct Avx2;

#[cfg(target_arch = "x86_64")]
impl GroupOps for Avx2 {
    #[inline(always)]
    fn mask_le(values: &[f32; GROUP], threshold: f32) -> Mask {
        use std::arch::x86_64::*;
        // SAFETY: only called from `add_to_avx2`, which requires AVX2; the loads read 8 × 8
        // values of a 64-value array.
        unsafe {
            let t = _mm256_set1_ps(threshold);
            let mut m: Mask = 0;
            for c in 0..GROUP / 8 {
                let v = _mm256_loadu_ps(values.as_ptr().add(8 * c));
                let le = _mm256_cmp_ps::<_CMP_LE_OQ>(v, t);
                m |= (_mm256_movemask_ps(le) as u8 as Mask) << (8 * c);
            }
            m
        }
    }

    #[inline(always)]
    fn mask_lt(ranks: &[u16; GROUP], cut: u16) -> Mask {
        use std::arch::x86_64::*;
        // SAFETY: as above; four loads of 16 ranks of a 64-rank array.
        unsafe {
            // Unsigned order through the signed comparison: flip the top bit of both sides.
            let flip = _mm256_set1_epi16(i16::MIN);
            let c = _mm256_set1_epi16((cut ^ 0x8000) as i16);
            // (A macro, not a closure, so that it is compiled with the caller's features.)
            macro_rules! lt {
                ($k:expr) => {{
                    let r = _mm256_loadu_si256(ranks.as_ptr().add(16 * $k) as *const __m256i);
                    _mm256_cmpgt_epi16(c, _mm256_xor_si256(r, flip))
                }};
            }
            let mut m: Mask = 0;
            for h in 0..2 {
                // Packing interleaves the 128-bit halves; the permutation restores row order.
                let packed = _mm256_packs_epi16(lt!(2 * h), lt!(2 * h + 1));
                let ordered = _mm256_permute4x64_epi64::<0b11_01_10_00>(packed);
                m |= (_mm256_movemask_epi8(ordered) as u32 as Mask) << (32 * h);
            }
            m
        }
    }

    #[inline(always)]
    fn add_masked(out: &mut [f64; GROUP], m: Mask, v: f64) {
        use std::arch::x86_64::*;
        // SAFETY: as above; the loads and stores cover 16 × 4 values of a 64-value array.
        unsafe {
            let v = _mm256_set1_pd(v);
            let bits = _mm256_setr_epi64x(1, 2, 4, 8);
            for c in 0..GROUP / 4 {
                let p = out.as_mut_ptr().add(4 * c);
                let sel = _mm256_and_si256(_mm256_set1_epi64x((m >> (4 * c)) as i64), bits);
                let on = _mm256_castsi256_pd(_mm256_cmpeq_epi64(sel, bits));
                _mm256_storeu_pd(p, _mm256_add_pd(_mm256_loadu_pd(p), _mm256_and_pd(on, v)));
            }
        }
    }

    #[inline(always)]
    fn count_masked(votes: &mut [u16; GROUP], m: Mask) {
        use std::arch::x86_64::*;
        // SAFETY: as above; four loads and stores of 16 of the 64 counts.
        unsafe {
            let bits = _mm256_setr_epi16(
                1,
                2,
                4,
                8,
                16,
                32,
                64,
                128,
                256,
                512,
                1024,
                2048,
                4096,
                8192,
                16384,
                i16::MIN,
            );
            for c in 0..GROUP / 16 {
                let p = votes.as_mut_ptr().add(16 * c) as *mut __m256i;
                let sel = _mm256_and_si256(_mm256_set1_epi16((m >> (16 * c)) as u16 as i16), bits);
                // -1 in the lanes of the mask: subtracting it adds the vote.
                let on = _mm256_cmpeq_epi16(sel, bits);
                _mm256_storeu_si256(p, _mm256_sub_epi16(_mm256_loadu_si256(p), on));
            }
        }
    }
}

/// Pass the groups `rows` down a node whose test is `goes_left` on a group's values of `col`:
/// the groups with rows going left into `left`, those with rows going right into `right`, and
/// how many of each.
#[inline(always)]
fn split_groups<T>(
    col: &[T],
    goes_left: impl Fn(&[T; GROUP]) -> Mask,
    rows: &[Rows],
    (left, right): (&mut [Rows], &mut [Rows]),
) -> (usize, usize) {
    let (groups, _) = col.as_chunks::<GROUP>();
    let n = rows.len();
    assert!(left.len() >= n && right.len() >= n);
    let (mut nl, mut nr) = (0, 0);
    for &(g, m) in rows {
        let go = goes_left(&groups[g as usize]) & m;
        let stay = m & !go;
        // SAFETY: nl and nr count rows seen before this one, so both are below n, which
        // neither side's length is below (asserted).
        unsafe {
            *left.get_unchecked_mut(nl) = (g, go);
            *right.get_unchecked_mut(nr) = (g, stay);
        }
        nl += (go != 0) as usize;
        nr += (stay != 0) as usize;
    }
    (nl, nr)
}

impl Tree {
    /// The [`Ranks::cut`] of each node of this tree for `pool` (empty unless it is rank-coded).
    fn cuts(&self, pool: &Prepared) -> Vec<u16> {
        match &pool.ranks {
            Some(r) => self
                .nodes
                .iter()
                .map(|nd| {
                    if nd.feature == LEAF {
                        0
                    } else {
                        r.cut(nd.feature as usize, nd.threshold)
                    }
                })
                .collect(),
            None => Vec::new(),
        }
    }

    /// [`Tree::add_to_any`], compiled for AVX2 where the CPU has it (the same code and the same
    /// results; the group-wide comparisons and masked sums become a few vector instructions).
    fn add_to(
        &self,
        pool: &Prepared,
        cuts: &[u16],
        groups: (usize, usize),
        k: usize,
        (acc, votes): (&mut Vec<f64>, &mut [u16]),
        s: &mut Scratch,
    ) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vl")
        {
            // SAFETY: `add_to_avx512` only requires these features, which the CPU has reported.
            return unsafe { self.add_to_avx512(pool, cuts, groups, k, (acc, votes), s) };
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: `add_to_avx2` only requires AVX2, which the CPU has just reported.
            return unsafe { self.add_to_avx2(pool, cuts, groups, k, (acc, votes), s) };
        }
        self.add_to_any::<Portable>(pool, cuts, groups, k, (acc, votes), s)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512bw,avx512vl")]
    fn add_to_avx512(
        &self,
        pool: &Prepared,
        cuts: &[u16],
        groups: (usize, usize),
        k: usize,
        (acc, votes): (&mut Vec<f64>, &mut [u16]),
        s: &mut Scratch,
    ) {
        self.add_to_any::<Avx512>(pool, cuts, groups, k, (acc, votes), s)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn add_to_avx2(
        &self,
        pool: &Prepared,
        cuts: &[u16],
        groups: (usize, usize),
        k: usize,
        (acc, votes): (&mut Vec<f64>, &mut [u16]),
        s: &mut Scratch,
    ) {
        self.add_to_any::<Avx2>(pool, cuts, groups, k, (acc, votes), s)
    }

    /// Add this tree's leaf fractions to `acc` for groups `[g0, g1)` of `pool`: row-major, local
    /// to the first group, `k` per row, or for two classes p(class 1) only, one per row.
    /// `cuts`: each node's [`Ranks::cut`] when the pool is rank-coded (else unused).
    #[inline(always)]
    fn add_to_any<O: GroupOps>(
        &self,
        pool: &Prepared,
        cuts: &[u16],
        (g0, g1): (usize, usize),
        k: usize,
        (acc, votes): (&mut Vec<f64>, &mut [u16]),
        s: &mut Scratch,
    ) {
        let stride = pool.stride;
        s.lists.clear();
        s.lists.extend((g0..g1).map(|g| {
            let real = pool.n_rows.saturating_sub(g * GROUP).min(GROUP);
            (g as u32, (u64::MAX >> (64 - real.max(1))) as Mask)
        }));
        s.stack.clear();
        s.stack.push((0, 0, s.lists.len()));
        while let Some((at, a, b)) = s.stack.pop() {
            let nd = self.nodes[at as usize];
            if nd.feature == LEAF {
                let leaf = nd.next as usize;
                let v = if k == 2 {
                    self.values[2 * leaf + 1]
                } else {
                    0.0
                };
                // Two classes: nothing to add for a leaf of class 0 only; a vote for one of
                // class 1 only (nearly every leaf of a full-depth tree is pure).
                if k == 2 && v == 0.0 {
                    continue;
                }
                let vote = k == 2 && v == 1.0 && !votes.is_empty();
                for &(g, m) in &s.lists[a..b] {
                    let base = (g as usize - g0) * GROUP;
                    if vote {
                        let out: &mut [u16; GROUP] = (&mut votes[base..base + GROUP])
                            .try_into()
                            .expect("whole groups");
                        O::count_masked(out, m);
                    } else if k == 2 {
                        if acc.is_empty() {
                            // Allocated at the first leaf that is not pure (often never).
                            acc.resize((g1 - g0) * GROUP, 0.0);
                        }
                        let out: &mut [f64; GROUP] = (&mut acc[base..base + GROUP])
                            .try_into()
                            .expect("whole groups");
                        O::add_masked(out, m, v);
                    } else {
                        let v = &self.values[leaf * k..(leaf + 1) * k];
                        let mut m = m;
                        while m != 0 {
                            let j = m.trailing_zeros() as usize;
                            m &= m - 1;
                            let o = &mut acc[(base + j) * k..(base + j + 1) * k];
                            o.iter_mut().zip(v).for_each(|(o, v)| *o += v);
                        }
                    }
                }
                continue;
            }
            let f = nd.feature as usize;
            let n = b - a;
            if s.lists.len() < b + 2 * n {
                s.lists.resize(2 * (b + 2 * n), (0, 0));
            }
            // The right child's list at [b, b + nr), the left one's at [b + n, b + n + nl):
            // no copy to close the gap, since the left subtree (popped first) is done before
            // the right child's children overwrite it.
            let (head, tail) = s.lists.split_at_mut(b);
            let (right, left) = tail[..2 * n].split_at_mut(n);
            let (nl, nr) = match &pool.ranks {
                Some(ranks) => {
                    let cut = cuts[at as usize];
                    split_groups(
                        &ranks.cols[f * stride..(f + 1) * stride],
                        |v| O::mask_lt(v, cut),
                        &head[a..b],
                        (left, right),
                    )
                }
                None => split_groups(
                    &pool.cols[f * stride..(f + 1) * stride],
                    |v| O::mask_le(v, nd.threshold),
                    &head[a..b],
                    (left, right),
                ),
            };
            if nr > 0 {
                s.stack.push((nd.next, b, b + nr));
            }
            if nl > 0 {
                s.stack.push((at + 1, b + n, b + n + nl));
            }
        }
    }
}

impl Forest {
    /// Fit on `data` with `n_classes` classes (rows' classes must be below it).
    pub fn fit(
        data: Dataset<'_>,
        n_classes: usize,
        cfg: &ForestConfig,
    ) -> Result<Self, ForestError> {
        let n = data.y.len();
        let d = data.n_features;
        let bad = |m: String| Err(ForestError::Data(m));
        if n == 0 || d == 0 {
            return bad(format!(
                "{n} rows × {d} features; at least one of each is needed"
            ));
        }
        if data.x.len() != n * d {
            return bad(format!(
                "{} feature values for {n} rows × {d} features",
                data.x.len()
            ));
        }
        if n > u32::MAX as usize {
            return bad(format!("{n} rows; at most {} are supported", u32::MAX));
        }
        if let Some(p) = data.x.iter().position(|v| !v.is_finite()) {
            return bad(format!(
                "row {}, feature {} is {} (features must be finite)",
                p / d,
                p % d,
                data.x[p]
            ));
        }
        if n_classes < 1 || data.y.iter().any(|&c| c as usize >= n_classes) {
            return bad(format!("classes must be below {n_classes}"));
        }
        if cfg.n_trees == 0 {
            return bad("n_trees must be at least 1".into());
        }
        let mtry = match cfg.max_features {
            MaxFeatures::Sqrt => ((d as f64).sqrt() as usize).max(1),
            MaxFeatures::All => d,
            MaxFeatures::Count(c) => c.clamp(1, d),
        };
        let ranked = Ranked::new(data);
        let trees = (0..cfg.n_trees)
            .into_par_iter()
            .map(|t| grow_tree(&ranked, n_classes, cfg, mtry, t))
            .collect();
        Ok(Forest {
            n_features: d,
            n_classes,
            config: *cfg,
            trees,
        })
    }

    /// Number of features the forest was fitted on.
    pub fn n_features(&self) -> usize {
        self.n_features
    }

    /// Number of classes.
    pub fn n_classes(&self) -> usize {
        self.n_classes
    }

    /// Class probabilities of every row of `x` (row-major), `n_classes` per row.
    pub fn predict_proba(&self, x: &[f64]) -> Result<Vec<f64>, ForestError> {
        if !x.len().is_multiple_of(self.n_features) {
            return Err(ForestError::Predict(format!(
                "{} values is not a whole number of {}-feature rows",
                x.len(),
                self.n_features
            )));
        }
        let n = x.len() / self.n_features;
        if n <= SMALL_BATCH {
            return Ok(self.predict_proba_rows(x));
        }
        self.predict_proba_prepared(&Prepared::new(x, self.n_features)?)
    }

    /// A few rows (a frame's candidates): walked one row and one node at a time, which is
    /// cheaper than preparing them for the group-wise walk. The sums run over the trees in index
    /// order exactly as in [`Forest::predict_proba_prepared`], so the bits are the same (tested).
    fn predict_proba_rows(&self, x: &[f64]) -> Vec<f64> {
        let (d, k) = (self.n_features, self.n_classes);
        let scale = 1.0 / self.trees.len() as f64;
        let mut out = vec![0.0; x.len() / d * k];
        let mut acc = vec![0.0; k];
        let mut block = vec![0.0; k];
        let counted = self.votes_counted();
        for (row, o) in x.chunks(d).zip(out.chunks_mut(k)) {
            acc.iter_mut().for_each(|a| *a = 0.0);
            let mut votes = 0u32;
            let tree_block = self.tree_block();
            for (i, t) in self.trees.iter().enumerate() {
                if i > 0 && i % tree_block == 0 {
                    acc.iter_mut()
                        .zip(&mut block)
                        .for_each(|(a, b)| *a += std::mem::take(b));
                }
                let acc = &mut block;
                let mut at = 0usize;
                loop {
                    let nd = t.nodes[at];
                    if nd.feature == LEAF {
                        let leaf = nd.next as usize;
                        if k == 2 {
                            let v = t.values[2 * leaf + 1];
                            if counted && v == 1.0 {
                                votes += 1;
                            } else if v != 0.0 {
                                acc[1] += v;
                            }
                        } else {
                            acc.iter_mut()
                                .zip(&t.values[leaf * k..(leaf + 1) * k])
                                .for_each(|(a, v)| *a += v);
                        }
                        break;
                    }
                    // NaN goes right (it is not ≤ the threshold), as in the group walk.
                    at = if (row[nd.feature as usize] as f32) <= nd.threshold {
                        at + 1
                    } else {
                        nd.next as usize
                    };
                }
            }
            acc.iter_mut()
                .zip(&mut block)
                .for_each(|(a, b)| *a += std::mem::take(b));
            if k == 2 {
                let p1 = (acc[1] + votes as f64) * scale;
                o[0] = 1.0 - p1;
                o[1] = p1;
            } else {
                o.iter_mut().zip(&acc).for_each(|(o, a)| *o = a * scale);
            }
        }
        out
    }

    /// Whether p(class 1) of two classes is summed as whole votes of the pure class-1 leaves
    /// (counted in 16 bits, so at most 65,535 trees) plus the other leaves' fractions in tree
    /// order. Both walks sum that way, so they give the same bits.
    /// Trees per block of the sums: p(class 1) is the sum over blocks of [`TREE_BLOCKS`]
    /// consecutive parts of the forest, each summed in tree order, whatever the walk and the
    /// number of threads.
    fn tree_block(&self) -> usize {
        self.trees.len().div_ceil(TREE_BLOCKS).max(1)
    }

    fn votes_counted(&self) -> bool {
        self.n_classes == 2 && self.trees.len() <= u16::MAX as usize
    }

    /// Class probabilities of every row of `pool`, `n_classes` per row: the same numbers as
    /// [`Forest::predict_proba`] on the rows `pool` was built from.
    pub fn predict_proba_prepared(&self, pool: &Prepared) -> Result<Vec<f64>, ForestError> {
        if pool.n_features != self.n_features {
            return Err(ForestError::Predict(format!(
                "the pool has {} features, the forest {}",
                pool.n_features, self.n_features
            )));
        }
        let k = self.n_classes;
        // Two classes: sum p(class 1) only, p(class 0) is its complement.
        let per_row = if k == 2 { 1 } else { k };
        let groups = pool.stride / GROUP;
        let counted = self.votes_counted();
        // One task per block of trees, each over the whole pool (a node is visited once per
        // tree, not once per part of the pool); the blocks' sums are added in block order.
        let partials: Vec<(Vec<f64>, Vec<u16>)> = self
            .trees
            .par_chunks(self.tree_block())
            .map(|trees| {
                // Two classes: fractions only from leaves that are not pure, so allocated
                // when one is met (see `add_to_any`).
                let mut acc = if k == 2 {
                    Vec::new()
                } else {
                    vec![0.0; pool.stride * per_row]
                };
                // Whole votes per row (unused, and passed empty, unless `counted`).
                let mut votes = vec![0u16; if counted { pool.stride } else { 0 }];
                let mut scratch = Scratch::default();
                for t in trees {
                    let cuts = t.cuts(pool);
                    t.add_to(
                        pool,
                        &cuts,
                        (0, groups),
                        k,
                        (&mut acc, &mut votes),
                        &mut scratch,
                    );
                }
                (acc, votes)
            })
            .collect();
        // Blocks in order; an empty block adds zeros, which changes no sum (all are ≥ +0).
        let mut acc: Vec<f64> = Vec::new();
        let mut votes = vec![0u16; pool.stride];
        for (a, v) in partials {
            if !a.is_empty() {
                if acc.is_empty() {
                    acc = vec![0.0; pool.stride * per_row];
                }
                acc.iter_mut().zip(&a).for_each(|(s, a)| *s += a);
            }
            votes.iter_mut().zip(&v).for_each(|(s, v)| *s += v);
        }
        let scale = 1.0 / self.trees.len() as f64;
        let mut out = vec![0.0; pool.n_rows * k];
        for (i, &r) in pool.order.iter().enumerate() {
            let o = &mut out[r as usize * k..(r as usize + 1) * k];
            if k == 2 {
                let p1 = (acc.get(i).copied().unwrap_or(0.0) + votes[i] as f64) * scale;
                o[0] = 1.0 - p1;
                o[1] = p1;
            } else {
                o.iter_mut()
                    .zip(&acc[i * k..(i + 1) * k])
                    .for_each(|(o, a)| *o = a * scale);
            }
        }
        Ok(out)
    }

    /// The most probable class of each row (ties: the lower class).
    pub fn predict(&self, x: &[f64]) -> Result<Vec<u32>, ForestError> {
        let k = self.n_classes;
        Ok(self
            .predict_proba(x)?
            .chunks(k)
            .map(|p| {
                let mut best = 0;
                for c in 1..k {
                    if p[c] > p[best] {
                        best = c;
                    }
                }
                best as u32
            })
            .collect())
    }

    /// Write the model as JSON.
    pub fn save(&self, path: &Path) -> Result<(), ForestError> {
        let err = |what: String| ForestError::File {
            path: path.display().to_string(),
            what,
        };
        let text = serde_json::to_string(self).map_err(|e| err(e.to_string()))?;
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, text).map_err(|e| err(e.to_string()))?;
        std::fs::rename(&tmp, path).map_err(|e| err(e.to_string()))
    }

    /// Read a model written by [`Forest::save`], checking that its trees are well formed.
    pub fn load(path: &Path) -> Result<Self, ForestError> {
        let err = |what: String| ForestError::File {
            path: path.display().to_string(),
            what,
        };
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        let f: Forest = serde_json::from_str(&text)
            .map_err(|e| err(format!("not a reachflow forest model: {e}")))?;
        if f.trees.is_empty() || f.n_classes == 0 || f.n_features == 0 {
            return Err(err("the model has no trees, classes or features".into()));
        }
        for (ti, t) in f.trees.iter().enumerate() {
            if !t.well_formed(f.n_features, f.n_classes) {
                return Err(err(format!("tree {ti} is malformed")));
            }
            // Leaves hold class fractions: each in [0, 1], adding up to 1.
            if let Some(leaf) = t.values.chunks(f.n_classes).position(|v| {
                let sum: f64 = v.iter().sum();
                v.iter().any(|&x| !(0.0..=1.0).contains(&x)) || (sum - 1.0).abs() > 1e-3
            }) {
                return Err(err(format!(
                    "tree {ti}, leaf {leaf}: its values are not class fractions (each in [0, 1], \
                     adding up to 1)"
                )));
            }
        }
        Ok(f)
    }
}

impl Tree {
    /// Whether prediction can walk this tree without going out of bounds or looping: every
    /// split's children come after it, every leaf's values exist.
    fn well_formed(&self, n_features: usize, n_classes: usize) -> bool {
        let len = self.nodes.len();
        let leaves = self.values.len() / n_classes;
        len > 0
            && len <= u32::MAX as usize
            && self.values.len().is_multiple_of(n_classes)
            && self.nodes.iter().enumerate().all(|(i, n)| {
                if n.feature == LEAF {
                    (n.next as usize) < leaves
                } else {
                    (n.feature as usize) < n_features
                        && i + 1 < len
                        && (n.next as usize) > i + 1
                        && (n.next as usize) < len
                }
            })
    }
}

/// Which kernels [`grow_tree_any`] is built with: the portable loops, or those of
/// [`grow_avx2`] or [`grow_avx512`] (each only from the wrapper compiled for its features).
const PORTABLE: u8 = 0;
const AVX2: u8 = 1;
const AVX512: u8 = 2;

/// Grow tree `t` of the forest: [`grow_tree_any`], compiled for AVX-512 or AVX2 where the CPU
/// has them (the same trees).
fn grow_tree(
    ranked: &Ranked<'_>,
    n_classes: usize,
    cfg: &ForestConfig,
    mtry: usize,
    t: usize,
) -> Tree {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512dq")
        && std::arch::is_x86_feature_detected!("avx512vl")
        && std::arch::is_x86_feature_detected!("popcnt")
    {
        // SAFETY: `grow_tree_avx512` only requires these features, which the CPU has reported.
        return unsafe { grow_tree_avx512(ranked, n_classes, cfg, mtry, t) };
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("popcnt")
    {
        // SAFETY: `grow_tree_avx2` only requires these features, which the CPU has reported.
        return unsafe { grow_tree_avx2(ranked, n_classes, cfg, mtry, t) };
    }
    grow_tree_any::<PORTABLE>(ranked, n_classes, cfg, mtry, t)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt")]
fn grow_tree_avx2(
    ranked: &Ranked<'_>,
    n_classes: usize,
    cfg: &ForestConfig,
    mtry: usize,
    t: usize,
) -> Tree {
    grow_tree_any::<AVX2>(ranked, n_classes, cfg, mtry, t)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,popcnt")]
fn grow_tree_avx512(
    ranked: &Ranked<'_>,
    n_classes: usize,
    cfg: &ForestConfig,
    mtry: usize,
    t: usize,
) -> Tree {
    grow_tree_any::<AVX512>(ranked, n_classes, cfg, mtry, t)
}

/// `KERNELS`: [`PORTABLE`], or the vector kernels of [`AVX2`] or [`AVX512`] (only from
/// [`grow_tree_avx2`] and [`grow_tree_avx512`]).
#[inline(always)]
fn grow_tree_any<const KERNELS: u8>(
    ranked: &Ranked<'_>,
    n_classes: usize,
    cfg: &ForestConfig,
    mtry: usize,
    t: usize,
) -> Tree {
    let (n, d) = (ranked.n, ranked.d);
    let mut rng = Rng::new(cfg.seed, t as u64);
    let mut weight = vec![0.0; n];
    if cfg.bootstrap {
        for _ in 0..n {
            weight[rng.below(n)] += 1.0;
        }
    } else {
        weight.iter_mut().for_each(|w| *w = 1.0);
    }
    let pairs: Vec<[f64; 2]> = weight
        .iter()
        .zip(ranked.y)
        .map(|(&w, &c)| [w, if c == 1 { w } else { 0.0 }])
        .collect();
    let wy: Vec<i32> = weight
        .iter()
        .zip(ranked.y)
        .map(|(&w, &c)| 2 * w as i32 + (c == 1) as i32)
        .collect();
    let m = weight.iter().filter(|&&w| w > 0.0).count();
    // Each feature's order restricted to the sample, compacted without branches (16 slots of
    // slack for the last writes: one in the scalar loop, a full vector in the vector ones).
    let mut lists = vec![0u32; d * m + 16];
    #[cfg(target_arch = "x86_64")]
    if KERNELS != PORTABLE {
        let mut keep: Vec<u8> = weight.iter().map(|&w| (w > 0.0) as u8).collect();
        keep.extend([0; 3]);
        for f in 0..d {
            let (src, dst) = (&ranked.order[f * n..(f + 1) * n], &mut lists[f * m..]);
            // SAFETY: `KERNELS` is only set by `grow_tree_avx2` and `grow_tree_avx512`, which
            // have the features; the order holds rows below n, `keep` has 3 bytes of slack and
            // `lists` 16 slots.
            let k = unsafe {
                if KERNELS == AVX512 {
                    grow_avx512::compact(src, &keep, dst)
                } else {
                    grow_avx2::compact(src, &keep, dst)
                }
            };
            debug_assert_eq!(k, m);
        }
    }
    for f in (0..d).filter(|_| KERNELS == PORTABLE) {
        let out = &mut lists[f * m..f * m + m + 1];
        let mut k = 0;
        for &i in &ranked.order[f * n..(f + 1) * n] {
            out[k] = i;
            k += (weight[i as usize] > 0.0) as usize;
        }
    }
    lists.truncate(d * m);
    let mut g = Grow {
        data: ranked,
        n_classes,
        cfg: *cfg,
        mtry,
        weight,
        pairs,
        wy,
        m,
        lists,
        goes_left: vec![0; n + 3],
        scratch: vec![0; 2 * (m + 1) + 16],
        rng,
        tree: Tree {
            nodes: Vec::new(),
            values: Vec::new(),
        },
        features: Vec::with_capacity(d),
        counts: vec![0.0; n_classes],
        left_counts: vec![0.0; n_classes],
    };
    g.grow::<KERNELS>();
    g.tree
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two noisy classes: inside or outside a circle in the first two of four features.
    fn circle(n: usize, seed: u64) -> (Vec<f64>, Vec<u32>) {
        let mut r = Rng::new(seed, 99);
        let mut x = Vec::with_capacity(n * 4);
        let mut y = Vec::with_capacity(n);
        for _ in 0..n {
            let a = r.unit() * 2.0 - 1.0;
            let b = r.unit() * 2.0 - 1.0;
            x.extend([a, b, r.unit(), r.unit()]);
            let inside = a * a + b * b < 0.5;
            let flip = r.unit() < 0.03;
            y.push((inside ^ flip) as u32);
        }
        (x, y)
    }

    fn accuracy(f: &Forest, x: &[f64], y: &[u32]) -> f64 {
        let p = f.predict(x).unwrap();
        p.iter().zip(y).filter(|(a, b)| a == b).count() as f64 / y.len() as f64
    }

    /// The textbook prediction, one row and one node at a time, in `f64` sums over the trees.
    fn row_by_row(f: &Forest, x: &[f64]) -> Vec<f64> {
        let (d, k) = (f.n_features, f.n_classes);
        let mut out = vec![0.0; x.len() / d * k];
        for (row, o) in x.chunks(d).zip(out.chunks_mut(k)) {
            for t in &f.trees {
                let mut at = 0;
                while t.nodes[at].feature != LEAF {
                    let nd = t.nodes[at];
                    at = if (row[nd.feature as usize] as f32) <= nd.threshold {
                        at + 1
                    } else {
                        nd.next as usize
                    };
                }
                let leaf = t.nodes[at].next as usize;
                for (c, o) in o.iter_mut().enumerate() {
                    *o += t.values[leaf * k + c];
                }
            }
            o.iter_mut().for_each(|p| *p /= f.trees.len() as f64);
        }
        out
    }

    #[test]
    fn learns_a_noisy_circle_and_probabilities_sum_to_one() {
        let (x, y) = circle(800, 1);
        let (xt, yt) = circle(2000, 2);
        let data = Dataset {
            x: &x,
            n_features: 4,
            y: &y,
        };
        let f = Forest::fit(data, 2, &ForestConfig::default()).unwrap();
        let acc = accuracy(&f, &xt, &yt);
        assert!(acc > 0.88, "test accuracy {acc}");
        // Fully grown trees on bootstrap samples fit the training rows almost perfectly.
        assert!(accuracy(&f, &x, &y) > 0.97);
        let p = f.predict_proba(&xt).unwrap();
        assert_eq!(p.len(), 2 * 2000);
        for pr in p.chunks(2) {
            assert!(
                (pr[0] + pr[1] - 1.0).abs() < 1e-9 && pr.iter().all(|v| (0.0..=1.0).contains(v))
            );
        }
        // Uncertain rows exist (near the circle), so the probabilities are not just 0/1.
        assert!(p.chunks(2).any(|pr| pr[1] > 0.2 && pr[1] < 0.8));
    }

    #[test]
    fn small_batches_walked_row_by_row_give_the_pool_walks_bits() {
        for k in [2u32, 3] {
            let (x, y) = circle(400, 11);
            let y: Vec<u32> = y
                .iter()
                .zip(x.chunks(4))
                .map(|(&c, r)| if k == 3 && r[0] > 0.5 { 2 } else { c })
                .collect();
            let data = Dataset {
                x: &x,
                n_features: 4,
                y: &y,
            };
            let f = Forest::fit(data, k as usize, &ForestConfig::default()).unwrap();
            let (mut rows, _) = circle(SMALL_BATCH, 12);
            rows[3] = f64::NAN;
            rows[9] = f64::INFINITY;
            let small = f.predict_proba(&rows).unwrap();
            let pooled = f
                .predict_proba_prepared(&Prepared::new(&rows, 4).unwrap())
                .unwrap();
            assert_eq!(small, pooled, "{k} classes");
            // One row, and an empty batch.
            assert_eq!(f.predict_proba(&rows[..4]).unwrap(), pooled[..k as usize]);
            assert!(f.predict_proba(&[]).unwrap().is_empty());
        }
    }

    #[test]
    fn pool_predictions_match_a_row_by_row_walk_of_the_trees() {
        let (x, y) = circle(500, 5);
        // An odd pool size (not whole groups), NaN and infinities included.
        let (mut pool, _) = circle(1001, 6);
        pool[0] = f64::NAN;
        pool[5] = f64::INFINITY;
        pool[10] = f64::NEG_INFINITY;
        let data = Dataset {
            x: &x,
            n_features: 4,
            y: &y,
        };
        let f = Forest::fit(data, 2, &ForestConfig::default()).unwrap();
        let want = row_by_row(&f, &pool);
        let got = f.predict_proba(&pool).unwrap();
        let prepared = Prepared::new(&pool, 4).unwrap();
        assert_eq!((prepared.n_rows(), prepared.n_features()), (1001, 4));
        assert_eq!(f.predict_proba_prepared(&prepared).unwrap(), got);
        for (i, (g, w)) in got.chunks(2).zip(want.chunks(2)).enumerate() {
            assert!((g[1] - w[1]).abs() < 1e-12, "row {i}: {g:?} vs {w:?}");
        }
        // The portable build of the pool walk gives the same bits as the dispatched one.
        // (In blocks of trees, each summed in tree order, as the forest sums them.)
        let mut acc = vec![0.0; prepared.stride];
        let mut votes = vec![0u16; prepared.stride];
        let mut s = Scratch::default();
        let groups = (0, prepared.stride / GROUP);
        for block in f.trees.chunks(f.tree_block()) {
            let mut part = vec![0.0; prepared.stride];
            for t in block {
                let cuts = t.cuts(&prepared);
                t.add_to_any::<Portable>(
                    &prepared,
                    &cuts,
                    groups,
                    2,
                    (&mut part, &mut votes),
                    &mut s,
                );
            }
            acc.iter_mut().zip(&part).for_each(|(a, p)| *a += p);
        }
        let scale = 1.0 / f.trees.len() as f64;
        let portable: Vec<f64> = (0..1001)
            .map(|i| (acc[i] + votes[i] as f64) * scale)
            .collect();
        // Nearly every leaf is pure: most of the sum is whole votes.
        assert!(votes.iter().map(|&v| v as usize).sum::<usize>() > 1001 * 10);
        let dispatched: Vec<f64> = prepared
            .order
            .iter()
            .map(|&r| got[2 * r as usize + 1])
            .collect();
        assert_eq!(portable, dispatched);
    }

    #[test]
    fn the_vector_group_steps_give_the_portable_bits() {
        // Every vector build of the four group steps against the portable one, on values with
        // ties at the threshold, NaN, ±0.0 and ranks at both ends of the 16-bit range.
        let mut r = Rng::new(31, 0);
        for round in 0..300 {
            let values: [f32; GROUP] = std::array::from_fn(|j| match (round + j) % 13 {
                0 => f32::NAN,
                1 => 0.5,
                2 => -0.0,
                _ => r.unit() as f32,
            });
            let ranks: [u16; GROUP] = std::array::from_fn(|j| match (round + j) % 11 {
                0 => 0,
                1 => u16::MAX,
                2 => 0x8000,
                _ => r.below(65_536) as u16,
            });
            let cut = [0, 1, 0x7FFF, 0x8000, 0x8001, u16::MAX][round % 6];
            let m = (r.unit() * u64::MAX as f64) as Mask ^ (round as Mask).rotate_left(37);
            let threshold = [0.5, -0.0, 0.0, 0.25, f32::NAN][round % 5];
            let v = [0.25, 1.0 / 3.0, 0.0][round % 3];
            let start: [f64; GROUP] = std::array::from_fn(|j| (j % 4) as f64 * 0.125);
            let votes0: [u16; GROUP] = std::array::from_fn(|j| (j * 7) as u16);
            let portable = (
                Portable::mask_le(&values, threshold),
                Portable::mask_lt(&ranks, cut),
                {
                    let mut o = start;
                    Portable::add_masked(&mut o, m, v);
                    o.map(f64::to_bits)
                },
                {
                    let mut o = votes0;
                    Portable::count_masked(&mut o, m);
                    o
                },
            );
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                fn avx2(
                    (values, threshold, ranks, cut, m, v): (
                        &[f32; GROUP],
                        f32,
                        &[u16; GROUP],
                        u16,
                        Mask,
                        f64,
                    ),
                    (mut o, mut votes): ([f64; GROUP], [u16; GROUP]),
                ) -> (Mask, Mask, [u64; GROUP], [u16; GROUP]) {
                    Avx2::add_masked(&mut o, m, v);
                    Avx2::count_masked(&mut votes, m);
                    (
                        Avx2::mask_le(values, threshold),
                        Avx2::mask_lt(ranks, cut),
                        o.map(f64::to_bits),
                        votes,
                    )
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    let args = (&values, threshold, &ranks, cut, m, v);
                    // SAFETY: the CPU has reported AVX2.
                    let got = unsafe { avx2(args, (start, votes0)) };
                    assert_eq!(portable, got, "AVX2, round {round}");
                }
            }
        }
    }

    #[test]
    fn the_portable_tree_builder_grows_the_dispatched_ones_trees() {
        // Continuous features; many ties (values on a coarse grid); and a root heavier than
        // the AVX-512 search's exact range, so that both searches run within one tree.
        let (x, y) = circle(600, 11);
        let ties: Vec<f64> = x.iter().map(|v| (v * 8.0).round() / 8.0).collect();
        let (big, big_y) = circle(2600, 12);
        for (x, y) in [(&x, &y), (&ties, &y), (&big, &big_y)] {
            same_trees_both_ways(x, y.clone());
        }
    }

    fn same_trees_both_ways(x: &[f64], mut y: Vec<u32>) {
        for k in [2, 3] {
            if k == 3 {
                y.iter_mut().step_by(4).for_each(|c| *c = 2);
            }
            let data = Dataset {
                x,
                n_features: 4,
                y: &y,
            };
            let ranked = Ranked::new(data);
            for cfg in [
                ForestConfig::default(),
                ForestConfig {
                    min_samples_leaf: 3,
                    max_depth: Some(6),
                    ..ForestConfig::default()
                },
                ForestConfig {
                    bootstrap: false,
                    ..ForestConfig::default()
                },
            ] {
                for t in 0..5 {
                    let portable = grow_tree_any::<PORTABLE>(&ranked, k, &cfg, 2, t);
                    assert_eq!(
                        portable,
                        grow_tree(&ranked, k, &cfg, 2, t),
                        "{k} classes, tree {t}"
                    );
                    // Each vector build on its own, where this CPU has it (the dispatch above
                    // takes only the widest).
                    #[cfg(target_arch = "x86_64")]
                    {
                        if std::arch::is_x86_feature_detected!("avx2")
                            && std::arch::is_x86_feature_detected!("popcnt")
                        {
                            // SAFETY: the CPU has reported the features.
                            let t2 = unsafe { grow_tree_avx2(&ranked, k, &cfg, 2, t) };
                            assert_eq!(portable, t2, "AVX2: {k} classes, tree {t}");
                        }
                        if std::arch::is_x86_feature_detected!("avx512f")
                            && std::arch::is_x86_feature_detected!("avx512dq")
                            && std::arch::is_x86_feature_detected!("avx512vl")
                            && std::arch::is_x86_feature_detected!("popcnt")
                        {
                            // SAFETY: the CPU has reported the features.
                            let t5 = unsafe { grow_tree_avx512(&ranked, k, &cfg, 2, t) };
                            assert_eq!(portable, t5, "AVX-512: {k} classes, tree {t}");
                        }
                    }
                }
            }
        }
    }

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

    #[test]
    fn three_classes_get_probabilities_per_class() {
        // Class = which third of the circle the angle of (a, b) falls in.
        let make = |n: usize, seed: u64| {
            let mut r = Rng::new(seed, 7);
            let mut x = Vec::new();
            let mut y = Vec::new();
            for _ in 0..n {
                let (a, b) = (r.unit() * 2.0 - 1.0, r.unit() * 2.0 - 1.0);
                x.extend([a, b, r.unit()]);
                let angle = b.atan2(a) + std::f64::consts::PI;
                y.push(((angle / (2.0 * std::f64::consts::PI / 3.0)) as u32).min(2));
            }
            (x, y)
        };
        let (x, y) = make(600, 1);
        let (xt, yt) = make(1000, 2);
        let data = Dataset {
            x: &x,
            n_features: 3,
            y: &y,
        };
        let f = Forest::fit(data, 3, &ForestConfig::default()).unwrap();
        assert_eq!((f.n_features(), f.n_classes()), (3, 3));
        assert!(accuracy(&f, &xt, &yt) > 0.9);
        let p = f.predict_proba(&xt).unwrap();
        let want = row_by_row(&f, &xt);
        for (g, w) in p.chunks(3).zip(want.chunks(3)) {
            assert!((g.iter().sum::<f64>() - 1.0).abs() < 1e-9);
            assert!(g.iter().zip(w).all(|(a, b)| (a - b).abs() < 1e-12));
        }
    }

    #[test]
    fn the_same_seed_gives_the_same_forest_on_any_number_of_threads() {
        let (x, y) = circle(300, 3);
        let (pool, _) = circle(5000, 4);
        let data = Dataset {
            x: &x,
            n_features: 4,
            y: &y,
        };
        let cfg = ForestConfig {
            n_trees: 20,
            seed: 42,
            ..ForestConfig::default()
        };
        let fit_on = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| {
                    let f = Forest::fit(data, 2, &cfg).unwrap();
                    let p = f.predict_proba(&pool).unwrap();
                    (f, p)
                })
        };
        let one = fit_on(1);
        for threads in [2, 3] {
            let other = fit_on(threads);
            assert!(one.0 == other.0, "{threads} threads: another forest");
            assert!(one.1 == other.1, "{threads} threads: other probabilities");
        }
        let other = Forest::fit(data, 2, &ForestConfig { seed: 43, ..cfg }).unwrap();
        assert_ne!(one.0, other);
    }

    #[test]
    fn a_saved_model_loads_and_predicts_the_same() {
        let (x, y) = circle(200, 4);
        let data = Dataset {
            x: &x,
            n_features: 4,
            y: &y,
        };
        let f = Forest::fit(
            data,
            2,
            &ForestConfig {
                n_trees: 10,
                ..Default::default()
            },
        )
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("forest.json");
        f.save(&path).unwrap();
        let g = Forest::load(&path).unwrap();
        assert_eq!(f, g);
        assert_eq!(f.predict_proba(&x).unwrap(), g.predict_proba(&x).unwrap());
    }

    #[test]
    fn a_corrupt_model_file_is_an_error_not_a_panic() {
        let (x, y) = circle(200, 4);
        let data = Dataset {
            x: &x,
            n_features: 4,
            y: &y,
        };
        let cfg = ForestConfig {
            n_trees: 3,
            ..Default::default()
        };
        let f = Forest::fit(data, 2, &cfg).unwrap();
        assert_ne!(f.trees[0].nodes[0].feature, LEAF);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("forest.json");
        let load_err = |text: String| {
            std::fs::write(&path, text).unwrap();
            Forest::load(&path).unwrap_err().to_string()
        };
        let e = load_err("{\"n_features\": 4".into());
        assert!(
            e.contains("forest.json: not a reachflow forest model"),
            "{e}"
        );
        let e = Forest::load(&dir.path().join("missing.json")).unwrap_err();
        assert!(e.to_string().contains("missing.json"), "{e}");
        let broken: [fn(&mut Forest); 5] = [
            |f| f.trees[0].nodes[0].next = 0, // a loop back to the root
            |f| f.trees[0].nodes[0].next = u32::MAX - 1, // past the end
            |f| f.trees[0].nodes[0].feature = 4, // no such feature
            |f| f.trees[1].values.truncate(3), // leaves without values
            |f| {
                let last = f.trees[2].nodes.len() - 1;
                f.trees[2].nodes[last].next = 10_000 // a leaf without values
            },
        ];
        for (i, breaks) in broken.iter().enumerate() {
            let mut bad = f.clone();
            breaks(&mut bad);
            let e = load_err(serde_json::to_string(&bad).unwrap());
            assert!(e.contains("is malformed"), "case {i}: {e}");
        }
        let mut empty = f.clone();
        empty.trees.clear();
        let e = load_err(serde_json::to_string(&empty).unwrap());
        assert!(e.contains("no trees"), "{e}");
        // Leaf values that are not class fractions would give p_reachable outside [0, 1].
        for v in [-1e28, 1e38, 0.7] {
            let mut bad = f.clone();
            bad.trees[1].values[0] = v;
            let e = load_err(serde_json::to_string(&bad).unwrap());
            assert!(
                e.contains("tree 1, leaf 0") && e.contains("class fractions"),
                "{v}: {e}"
            );
        }
    }

    #[test]
    fn bad_training_data_is_an_error_not_a_panic() {
        let x = [0.0, 1.0, f64::NAN, 2.0];
        let y = [0, 1];
        let e = Forest::fit(
            Dataset {
                x: &x,
                n_features: 2,
                y: &y,
            },
            2,
            &ForestConfig::default(),
        )
        .unwrap_err();
        assert_eq!(
            e,
            ForestError::Data("row 1, feature 0 is NaN (features must be finite)".into())
        );
        let fit = |x: &[f64], d: usize, y: &[u32], k: usize| {
            Forest::fit(
                Dataset {
                    x,
                    n_features: d,
                    y,
                },
                k,
                &ForestConfig::default(),
            )
        };
        assert!(fit(&[], 2, &[], 2).is_err());
        let e = fit(&[0.0, 1.0, 2.0], 2, &[0, 1], 2).unwrap_err();
        assert!(e.to_string().contains("3 feature values for 2 rows"), "{e}");
        let e = fit(&[0.0, 1.0], 1, &[0, 2], 2).unwrap_err();
        assert!(e.to_string().contains("classes must be below 2"), "{e}");
        let e = Forest::fit(
            Dataset {
                x: &[0.0],
                n_features: 1,
                y: &[0],
            },
            2,
            &ForestConfig {
                n_trees: 0,
                ..Default::default()
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("n_trees"), "{e}");
        // One class only: every leaf says that class.
        let f = fit(&[0.0, 1.0, 2.0, 3.0], 1, &[1, 1, 1, 1], 2).unwrap();
        assert_eq!(f.predict(&[5.0, -1.0]).unwrap(), [1, 1]);
        // Constant features: a single leaf per tree, the class fractions of the sample.
        let f = fit(&[0.5; 6], 2, &[0, 1, 1], 2).unwrap();
        assert!(f.trees.iter().all(|t| t.nodes.len() == 1));
        // Rows of the wrong width are refused.
        let f2 = fit(&[0.0, 1.0, 2.0, 3.0], 2, &[0, 1], 2).unwrap();
        let e = f2.predict_proba(&[1.0, 2.0, 3.0]).unwrap_err().to_string();
        assert!(e.contains("not a whole number of 2-feature rows"), "{e}");
        let p = Prepared::new(&[1.0, 2.0, 3.0], 3).unwrap();
        let e = f2.predict_proba_prepared(&p).unwrap_err().to_string();
        assert!(e.contains("the pool has 3 features, the forest 2"), "{e}");
        assert!(Prepared::new(&[1.0], 0).is_err());
        // An empty pool has no probabilities.
        assert!(f2.predict_proba(&[]).unwrap().is_empty());
    }

    #[test]
    fn values_closer_than_the_feature_threshold_are_not_split_apart() {
        // Two classes that differ only by 1e-8 in their one feature: scikit-learn makes no
        // split there, so every tree is a single leaf.
        let x = [1.0, 1.0 + 1e-8, 1.0, 1.0 + 1e-8];
        let f = Forest::fit(
            Dataset {
                x: &x,
                n_features: 1,
                y: &[0, 1, 0, 1],
            },
            2,
            &ForestConfig::default(),
        )
        .unwrap();
        assert!(f.trees.iter().all(|t| t.nodes.len() == 1));
    }
}
